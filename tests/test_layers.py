"""The layering of STYLE.md, enforced: pure packages stay pure, heavy imports stay lazy."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "uav_replay"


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
