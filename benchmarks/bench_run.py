#!/usr/bin/env python3
"""``run`` performance (issue #6): real-time factor per mode, per-stage breakdown, passthrough vs
``rerun mcap convert`` (the Rust converter, same run), the sink's share of wall time, .rrd size vs
image bytes, and peak RSS against recording length.

    .venv/bin/python benchmarks/bench_run.py [--duration 60] [--rss-durations 10,60,300]

Writes ``benchmarks/results/run.json``. Recordings are simulated under ``/tmp`` on first use
(``--keep`` reuses them). Every figure of one JSON comes from one invocation, so ratios are
measured against baselines taken in the same run; ``loadavg`` records how busy the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
PY = sys.executable
CLI = [PY, "-m", "uav_replay.cli.main"]


def simulate(path: Path, duration: float, *, seed: int, small: bool) -> None:
    if path.exists():
        return
    cmd = CLI + ["simulate", "-o", str(path), "--duration", str(duration), "--seed", str(seed), "--no-progress"]
    if small:  # memory-vs-length runs: small frames keep a 300 s recording affordable to simulate
        cfg = path.with_suffix(".toml")
        cfg.write_text("[rgb]\nwidth_px = 320\nheight_px = 180\n[thermal]\nwidth_px = 160\nheight_px = 128\n")
        cmd += ["--config", str(cfg)]
    subprocess.run(cmd, check=True)


def timed(cmd: list[str], env: dict[str, str]) -> dict[str, float]:
    """Wall time and peak RSS (MB) of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(["/usr/bin/env"] + cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode not in (0,):
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
            "stdout": proc.stdout[-3000:]}


def rss_of(cmd: list[str], env: dict[str, str]) -> float:
    """Peak RSS (MB) of a child, via /usr/bin/time-like wait4 accounting."""
    pid = os.fork()
    if pid == 0:
        os.execvpe(cmd[0], cmd, env)
    _, status, ru = os.wait4(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {os.waitstatus_to_exitcode(status)}")
    return ru.ru_maxrss / 1024.0


def image_bytes(path: Path) -> int:
    from uav_replay.replay.source import open_source

    total = 0
    with open_source(path) as src:
        for raw in src.iter_raw(["/iphone/image/compressed", "/flir/image"]):
            total += len(raw.data)
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rss-durations", default="10,60,300")
    ap.add_argument("--workdir", default="/tmp/uav_replay_bench_run")
    ap.add_argument("--skip-rgb", action="store_true", help="skip the RGB-mode run (slowest)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "run.json"))
    a = ap.parse_args()
    work = Path(a.workdir)
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, HOME=tempfile.mkdtemp(), MPLBACKEND="Agg")
    rec = work / f"default_{int(a.duration)}s.mcap"
    simulate(rec, a.duration, seed=60, small=False)
    size = rec.stat().st_size
    img_bytes = image_bytes(rec)
    result: dict = {"recording": str(rec), "duration_s": a.duration, "size_mb": size / 1e6,
                    "image_mb": img_bytes / 1e6, "loadavg_start": os.getloadavg(), "cpus": os.cpu_count(), "modes": {}}

    def run_mode(name: str, extra: list[str]) -> dict:
        out = work / f"{name}.rrd"
        t = timed(CLI + ["run", str(rec), "-o", str(out), "--force", "--no-progress",
                         "--report", str(work / f"{name}_report")] + extra, env)
        rep = json.loads((work / f"{name}_report" / "report.json").read_text())
        d = {"wall_s": t["wall_s"], "cpu_s": t["cpu_s"], "realtime_factor": a.duration / t["wall_s"],
             "rrd_mb": out.stat().st_size / 1e6 if out.exists() else None,
             "stages_ms": {k: v.get("mean_ms") for k, v in rep.get("stages", {}).items()},
             "stage_calls": {k: v.get("calls") for k, v in rep.get("stages", {}).items()}}
        result["modes"][name] = d
        print(f"{name:14s} wall {t['wall_s']:7.1f} s  RTF {d['realtime_factor']:.2f}  rrd {d['rrd_mb']} MB", flush=True)
        return d

    run_mode("thermal", ["--cameras", "thermal"])
    run_mode("thermal_no_images", ["--cameras", "thermal", "--no-images"])
    pt = run_mode("passthrough", ["--passthrough"])
    if not a.skip_rgb:
        rgb = run_mode("rgb_thermal", [])
        result["rrd_over_image_bytes"] = (rgb["rrd_mb"] * 1e6) / img_bytes
    # The sink's cost: the same thermal run in this process, with and without the Rerun sink.
    from uav_replay.replay.runner import RunParams
    from uav_replay.viz.session import RunOutputs, run_recording

    params = RunParams(cameras=("thermal",))
    walls = {}
    for name, outputs in (("without_sink", RunOutputs(rrd=None, report_dir=None)),
                          ("with_sink", RunOutputs(rrd=work / "sink.rrd", report_dir=None))):
        t0 = time.perf_counter()
        run_recording(rec, params=params, outputs=outputs, progress=False)
        walls[name] = time.perf_counter() - t0
    result["sink"] = {**walls, "share_of_wall": 1 - walls["without_sink"] / walls["with_sink"]}
    print(f"sink share of wall time: {result['sink']['share_of_wall']:.3f}", flush=True)
    # The Rust converter on the same file, same run.
    rerun = str(Path(PY).parent / "rerun")
    t = timed([rerun, "mcap", "convert", str(rec), "-o", str(work / "convert.rrd")], env)
    result["rerun_mcap_convert_wall_s"] = t["wall_s"]
    result["passthrough_over_convert"] = pt["wall_s"] / t["wall_s"]
    print(f"rerun mcap convert wall {t['wall_s']:.1f} s  -> passthrough / convert = "
          f"{result['passthrough_over_convert']:.2f}", flush=True)
    # Peak RSS against recording length (small frames so 300 s is affordable to simulate).
    rss = {}
    for d in [float(x) for x in a.rss_durations.split(",") if x]:
        r = work / f"small_{int(d)}s.mcap"
        simulate(r, d, seed=61, small=True)
        rss[str(int(d))] = rss_of(CLI + ["run", str(r), "-o", str(work / f"small_{int(d)}.rrd"), "--force",
                                         "--no-progress", "--cameras", "thermal", "--report",
                                         str(work / f"small_{int(d)}_report")], env)
        print(f"RSS run {int(d)} s: {rss[str(int(d))]:.0f} MB", flush=True)
    result["peak_rss_mb"] = rss
    keys = sorted(rss, key=float)
    if len(keys) >= 2:
        result["rss_longest_over_shortest"] = rss[keys[-1]] / rss[keys[0]]
    result["loadavg_end"] = os.getloadavg()
    Path(a.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
