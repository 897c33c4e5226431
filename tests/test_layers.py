"""The layering of STYLE.md, enforced: imports point down, pure packages stay pure, heavy imports stay lazy."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "uav_replay"

# Each package's rank: a module may import its own package and packages of a lower rank, never a
# sibling of the same rank (viz, replay and sim know nothing of each other) nor one above.
# The root's modules (errors, geometry, the package itself) sit at the bottom.
RANKS = {"cli": 6, "app": 5, "viz": 4, "replay": 4, "sim": 4, "pipeline": 3, "schemas": 2}
ROOT_RANK = 1


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(module, at_top_level) for every import in a file."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.append((node.module, id(node) in top))
    return out


def _files(sub: str) -> list[Path]:
    return sorted((PKG / sub).rglob("*.py"))


@pytest.mark.parametrize("sub", ["pipeline", "sim"])
def test_pure_packages_do_no_io(sub: str) -> None:
    forbidden = ("rerun", "mcap", "mcap_ros2", "tqdm", "uav_replay.replay", "uav_replay.viz", "uav_replay.cli",
                 "uav_replay.app",
                 "time", "matplotlib")
    for f in _files(sub):
        for mod, _ in _imports(f):
            assert not any(mod == b or mod.startswith(b + ".") for b in forbidden), f"{f.name} imports {mod}"
        src = f.read_text().replace("cv2.", "").replace("# open(", "")
        for call in ("open(", "torch.load(", "torch.save(", ".is_file(", ".read_bytes(", ".read_text(", ".write_"):
            assert call not in src, f"{f.name} does file I/O ({call})"


def test_pipeline_does_not_import_sim() -> None:
    for f in _files("pipeline"):
        for mod, _ in _imports(f):
            assert not mod.startswith("uav_replay.sim"), f"{f.name} imports {mod}"


def test_torch_only_lazily() -> None:
    for f in PKG.rglob("*.py"):
        for mod, top in _imports(f):
            if mod.split(".")[0] in ("torch", "torchvision"):
                assert not top, f"{f.relative_to(PKG)} imports {mod} at module level"


def test_rerun_only_in_viz_and_cli() -> None:
    for f in PKG.rglob("*.py"):
        rel = f.relative_to(PKG).parts
        if rel[0] in ("viz", "cli"):
            continue
        for mod, _ in _imports(f):
            assert mod.split(".")[0] != "rerun", f"{'/'.join(rel)} imports rerun"


def test_light_commands_start_without_torch_or_rerun() -> None:
    code = ("import sys; import uav_replay.cli.main as m; m.build_parser('info'); "
            "import uav_replay.replay.source, uav_replay.replay.check; "
            "print(sorted(k for k in ('torch', 'rerun') if k in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _package_of(module: str) -> str | None:
    """``uav_replay.replay.clock`` -> ``replay``; a root module (``uav_replay.errors``) -> ``""``;
    not ours -> None."""
    parts = module.split(".")
    if parts[0] != "uav_replay":
        return None
    if len(parts) > 1 and parts[1] in RANKS:
        return parts[1]
    return ""


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_every_package_has_a_rank() -> None:
    subs = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert subs == set(RANKS), f"packages without a rank, or ranks without a package: {subs ^ set(RANKS)}"


def test_imports_point_down() -> None:
    """Every import, lazy ones and type-only ones included, names its own package or a lower one."""
    bad = []
    for f in PKG.rglob("*.py"):
        own = _package_of(_module_name(f))
        if own == "":
            continue  # errors, geometry, __init__: import nothing of ours but the root's own
        for mod, _ in _imports(f):
            pkg = _package_of(mod)
            if pkg is None or pkg == own:
                continue
            rank = ROOT_RANK if pkg == "" else RANKS[pkg]
            if rank >= RANKS[own]:
                bad.append(f"{f.relative_to(PKG)} imports {mod} ({pkg} is not below {own})")
    assert not bad, "\n".join(bad)


def test_root_modules_import_nothing_of_ours() -> None:
    """The root's modules import no package of ours; ``outputs`` (atomic output files) may raise
    the typed errors of ``errors``, which imports nothing of ours."""
    for f in PKG.glob("*.py"):
        for mod, _ in _imports(f):
            allowed = f.name == "outputs.py" and mod in ("uav_replay.errors", "uav_replay")
            assert _package_of(mod) is None or allowed, f"{f.name} imports {mod}"


def test_no_import_cycles() -> None:
    """No two modules reach each other through imports (lazy ones included: a cycle broken only by
    importing inside a function is still a cycle in the design)."""
    graph: dict[str, set[str]] = {}
    names = {_module_name(f) for f in PKG.rglob("*.py")}
    for f in PKG.rglob("*.py"):
        deps = set()
        for mod, _ in _imports(f):
            while mod and mod not in names:  # ``from uav_replay.viz import paths`` names a package
                mod = mod.rpartition(".")[0]
            if mod and mod != _module_name(f) and mod.count(".") > 0:
                deps.add(mod)
        graph[_module_name(f)] = deps
    for f in PKG.rglob("*.py"):  # ``from uav_replay.viz import paths``: the module, not the package
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    if sub in names:
                        graph[_module_name(f)].add(sub)
    for deps in graph.values():  # a package __init__ is reached by every import below it: not an edge
        deps -= {m for m in deps if (PKG.parent / m.replace(".", "/") / "__init__.py").is_file()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
