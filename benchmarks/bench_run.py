#!/usr/bin/env python3
"""``run`` performance (issue #6): real-time factor per mode, per-stage breakdown, passthrough vs
``rerun mcap convert`` (the Rust converter, same run), the sink's share of wall time, .rrd size vs
image bytes, and peak RSS against recording length.

    .venv/bin/python benchmarks/bench_run.py [--duration 60] [--rss-durations 10,60,300] [--weights FILE] [--repeats 3]

``realtime_factor`` is recording seconds / wall seconds of the whole ``run`` process (start-up,
check, clock fit, replay, .rrd, report and its PNG plots), what a user waits for;
``realtime_factor_replay`` leaves out the process start-up and the report (``report.json``'s own
figure). Every run is cold (``UAV_REPLAY_CACHE=off``: the check reads every stamp of the
recording, as on its first run); ``passthrough_warm`` is a later run of the same recording, its
stamps from the cache. ``peak_rss_mb`` of each mode is that process's own peak (``wait4``). The RGB mode needs
detector weights: ``--weights`` (default: the shipped file, else the RGB mode is skipped).

Writes ``benchmarks/results/run.json``. Recordings are simulated under ``/tmp`` on first use
(and reused when already there). Every figure of one JSON comes from one invocation, so ratios are
measured against baselines taken in the same run; ``loadavg`` records how busy the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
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
    """Wall time, CPU time and peak RSS (MB) of one child process (its own ``wait4`` figures)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=err, text=True)
        hwm_kb = 0
        while True:  # VmHWM of the child's own address space (wait4's maxrss includes pre-exec pages)
            hwm_kb = max(hwm_kb, _vm_hwm_kb(proc.pid))
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            time.sleep(0.02)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_mb": (hwm_kb or ru.ru_maxrss) / 1024.0,
            "stdout": stdout[-3000:]}


def _vm_hwm_kb(pid: int) -> int:
    """Peak RSS (kB) of a running child after it exec'd (0 while it is still the forked image)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f, open(f"/proc/{os.getpid()}/cmdline", "rb") as me:
            if f.read() == me.read():  # not exec'd yet: its pages are this process's
                return 0
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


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
    ap.add_argument("--repeats", type=int, default=3, help="passthrough / convert pairs (median ratio)")
    ap.add_argument("--skip-rgb", action="store_true", help="skip the RGB-mode run (slowest)")
    ap.add_argument("--weights", help="RGB detector weights (default: the shipped file)")
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "run.json"))
    a = ap.parse_args()
    work = Path(a.workdir)
    work.mkdir(parents=True, exist_ok=True)
    # Every row reads the recording cold (no stamp cache: each run pays the check's pass), as the
    # first run of a recording does; the passthrough pairs also time a second, warm run.
    env = dict(os.environ, HOME=tempfile.mkdtemp(), MPLBACKEND="Agg", UAV_REPLAY_CACHE="off")
    warm_env = dict(env, UAV_REPLAY_CACHE=tempfile.mkdtemp(prefix="uav_replay_bench_cache_"))
    os.environ["UAV_REPLAY_CACHE"] = "off"  # the in-process runs below (sink share), too
    rec = work / f"default_{int(a.duration)}s.mcap"
    simulate(rec, a.duration, seed=60, small=False)
    size = rec.stat().st_size
    img_bytes = image_bytes(rec)
    result: dict = {"recording": str(rec), "duration_s": a.duration, "size_mb": size / 1e6,
                    "image_mb": img_bytes / 1e6, "loadavg_start": os.getloadavg(), "cpus": os.cpu_count(), "modes": {}}

    def run_mode(name: str, extra: list[str], run_env: dict[str, str] = env) -> dict:
        out = work / f"{name}.rrd"
        out.unlink(missing_ok=True)  # every timed command writes a new file (replacing one costs its flush)
        t = timed(CLI + ["run", str(rec), "-o", str(out), "--force", "--no-progress",
                         "--report", str(work / f"{name}_report")] + extra, run_env)
        rep = json.loads((work / f"{name}_report" / "report.json").read_text())
        stages = rep.get("stages", {})
        d = {"wall_s": t["wall_s"], "cpu_s": t["cpu_s"], "realtime_factor": a.duration / t["wall_s"],
             "realtime_factor_replay": rep.get("realtime_factor"), "replay_wall_s": rep.get("wall_s"),
             "peak_rss_mb": t["peak_rss_mb"], "rrd_mb": out.stat().st_size / 1e6 if out.exists() else None,
             "stages_ms": {k: v.get("mean_ms") for k, v in stages.items()},
             "stage_calls": {k: v.get("calls") for k, v in stages.items()},
             # seconds per stage over the run; "other" = sync, decoding of the other streams, logging,
             # the sink, the check pass (everything the runner does not time itself)
             "stage_total_s": {k: (v.get("mean_ms") or 0) * (v.get("calls") or 0) / 1000 for k, v in stages.items()}}
        if rep.get("wall_s"):
            d["stage_total_s"]["other"] = rep["wall_s"] - sum(d["stage_total_s"].values())
        if "frames" in rep:
            d["frames"] = rep["frames"]
        result["modes"][name] = d
        print(f"{name:18s} wall {t['wall_s']:7.1f} s  RTF {d['realtime_factor']:.2f} (replay "
              f"{d['realtime_factor_replay'] or float('nan'):.2f})  RSS {t['peak_rss_mb']:.0f} MB  "
              f"rrd {d['rrd_mb']} MB",
              flush=True)
        print("    " + "  ".join(f"{k} {v:.1f}s" for k, v in d["stage_total_s"].items()), flush=True)
        return d

    run_mode("thermal", ["--cameras", "thermal"])
    run_mode("thermal_no_images", ["--cameras", "thermal", "--no-images"])
    pt = run_mode("passthrough", ["--passthrough"])
    weights = a.weights
    if weights is None:
        shipped = REPO / "uav_replay" / "pipeline" / "weights" / "rgb_detector.pt"
        weights = str(shipped) if shipped.is_file() else None
    if not a.skip_rgb and weights is not None:
        rgb = run_mode("rgb_thermal", ["--weights", weights])
        run_mode("rgb_thermal_detect_every_2", ["--weights", weights, "--rgb-detect-every", "2"])
        result["rgb_weights"] = weights
        result["rrd_over_image_bytes"] = (rgb["rrd_mb"] * 1e6) / img_bytes
    elif not a.skip_rgb:
        result["rgb_skipped"] = "no detector weights (pass --weights)"
        print("RGB mode skipped: no detector weights (pass --weights)", flush=True)
    # The sink's cost: the same thermal run in this process, with and without the Rerun sink.
    from uav_replay.app.runner import RunParams
    from uav_replay.app.session import RunOutputs, run_recording

    # Thermal-only (the sink's worst case: raw thermal images, the cheapest pipeline) and the
    # default RGB + thermal run (JPEG logged as-is beside the detector).
    sink_modes = {"sink": RunParams(cameras=("thermal",))}
    if not a.skip_rgb and weights is not None:
        sink_modes["sink_default"] = RunParams(weights=weights)
    for key, params in sink_modes.items():
        walls = {}
        # replay wall time of each (RunResult.wall_s: after the imports, which the first run pays)
        for name, outputs in (("without_sink", RunOutputs(rrd=None, report_dir=None)),
                              ("with_sink", RunOutputs(rrd=work / "sink.rrd", report_dir=None))):
            walls[name] = run_recording(rec, params=params, outputs=outputs, progress=False).wall_s
        result[key] = {**walls, "share_of_wall": 1 - walls["without_sink"] / walls["with_sink"],
                       "cameras": list(params.cameras)}
        print(f"{key}: sink share of wall time ({'+'.join(params.cameras)}): "
              f"{result[key]['share_of_wall']:.3f}", flush=True)
    # The Rust converter on the same file, same run, alternating with passthrough (the machine is
    # shared: each triple runs seconds apart, and the ratios reported are the medians). Cold: the
    # recording's first run (the check reads every stamp); warm: a later one (the stamps come from
    # the cache, replay/stamp_index.py). The warm cache is filled once, untimed.
    rerun = str(Path(PY).parent / "rerun")
    run_mode("passthrough_warm", ["--passthrough"], warm_env)
    pairs = []
    for _ in range(a.repeats):
        pt = run_mode("passthrough", ["--passthrough"])
        (work / "convert.rrd").unlink(missing_ok=True)
        t = timed([rerun, "mcap", "convert", str(rec), "-o", str(work / "convert.rrd")], env)
        warm = run_mode("passthrough_warm", ["--passthrough"], warm_env)
        pairs.append({"passthrough_wall_s": pt["wall_s"], "convert_wall_s": t["wall_s"],
                      "passthrough_warm_wall_s": warm["wall_s"],
                      "passthrough_cpu_s": pt["cpu_s"], "convert_cpu_s": t["cpu_s"], "passthrough_warm_cpu_s": warm["cpu_s"],
                      "ratio": pt["wall_s"] / t["wall_s"], "ratio_warm": warm["wall_s"] / t["wall_s"]})
        print(f"rerun mcap convert wall {t['wall_s']:.1f} s  -> passthrough / convert = {pairs[-1]['ratio']:.2f} "
              f"cold, {pairs[-1]['ratio_warm']:.2f} warm", flush=True)
    ratios = sorted(p["ratio"] for p in pairs)
    warm_ratios = sorted(p["ratio_warm"] for p in pairs)
    result["passthrough_vs_convert"] = pairs
    result["rerun_mcap_convert_wall_s"] = sorted(p["convert_wall_s"] for p in pairs)[len(pairs) // 2]
    result["rerun_mcap_convert_rrd_mb"] = (work / "convert.rrd").stat().st_size / 1e6
    result["passthrough_over_convert"] = ratios[len(ratios) // 2]
    result["passthrough_warm_over_convert"] = warm_ratios[len(warm_ratios) // 2]
    print(f"passthrough / convert: median {result['passthrough_over_convert']:.2f} cold "
          f"({', '.join(f'{r:.2f}' for r in ratios)}), {result['passthrough_warm_over_convert']:.2f} warm "
          f"({', '.join(f'{r:.2f}' for r in warm_ratios)}) of {len(pairs)} runs each", flush=True)
    # Peak RSS against recording length (small frames so 300 s is affordable to simulate).
    rss = {}
    for d in [float(x) for x in a.rss_durations.split(",") if x]:
        r = work / f"small_{int(d)}s.mcap"
        simulate(r, d, seed=61, small=True)
        rss[str(int(d))] = timed(CLI + ["run", str(r), "-o", str(work / f"small_{int(d)}.rrd"), "--force",
                                        "--no-progress", "--cameras", "thermal", "--report",
                                        str(work / f"small_{int(d)}_report")], env)["peak_rss_mb"]
        print(f"RSS run {int(d)} s: {rss[str(int(d))]:.0f} MB", flush=True)
    result["peak_rss_mb"] = rss
    keys = sorted(rss, key=float)
    if len(keys) >= 2:
        result["rss_longest_over_shortest"] = rss[keys[-1]] / rss[keys[0]]
    result["loadavg_end"] = os.getloadavg()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, indent=1))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
