"""Benchmark ``uav-replay batch``: recordings per minute with 1 and 2 Ray workers on this machine.

Writes ``benchmarks/results/batch.json``. The baseline, measured in the same run, is the same
recordings replayed one after another in this process with ``run_recording`` (no Ray). Each
batch starts its own local Ray runtime (127.0.0.1 only); its wall time includes ``ray.init`` and
worker start-up, which is reported separately (``ray_init_s``) so the per-job throughput can be
read too. Recordings are simulated under a temporary folder and deleted afterwards.

    .venv/bin/python benchmarks/bench_batch.py [--recordings 4] [--duration 2.0] [--cameras thermal]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_replay.app.batch import run_batch  # noqa: E402
from uav_replay.app.report import ReportData, write_report  # noqa: E402
from uav_replay.app.runner import RunParams  # noqa: E402
from uav_replay.app.simulate import load_scenario, simulate_to_file  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=4)
    ap.add_argument("--duration", type=float, default=2.0, help="seconds per simulated recording")
    ap.add_argument("--cameras", default="thermal", help="rgb,thermal or thermal (RGB needs torch: slower)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "batch.json"))
    args = ap.parse_args()
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    cameras = tuple(c for c in args.cameras.split(",") if c)
    params = RunParams(cameras=cameras)
    work = Path(tempfile.mkdtemp(prefix="uav_bench_batch_"))
    os.environ["HOME"] = str(work / "home")  # Ray writes ~/.ray, matplotlib its cache
    (work / "home").mkdir()
    try:
        scn = load_scenario("default", None)
        if "rgb" not in cameras:  # RGB frames are not processed: simulate them small
            scn = replace(scn, rgb=replace(scn.rgb, width_px=320, height_px=180, motion_blur=False))
        recs = [simulate_to_file(work / f"flight{i}.mcap", scn, seed=100 + i, duration_s=args.duration).path
                for i in range(args.recordings)]

        from uav_replay.app.session import RunOutputs, run_recording

        t0 = time.perf_counter()
        for i, r in enumerate(recs):  # what one job does, without Ray
            d = work / "baseline" / str(i)
            d.mkdir(parents=True)
            res = run_recording(r, params=params, progress=False,
                                outputs=RunOutputs(rrd=d / "run.rrd", report_dir=None, images=False))
            write_report(ReportData(summary=res.summary), d, plots=False)
        base_s = time.perf_counter() - t0

        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
                 object_store_memory=128 * 1024 * 1024)
        ray.shutdown()
        init_s = time.perf_counter() - t0

        runs = {}
        for w in (1, 2):
            t0 = time.perf_counter()
            res = run_batch(recs, work / f"batch{w}", base=params, workers=w, images=False, progress=False)
            wall = time.perf_counter() - t0
            assert res.finished == len(recs) and not res.failed, res.summary_text()
            runs[w] = {"wall_s": round(wall, 2), "recordings_per_min": round(60 * len(recs) / wall, 2),
                       "recordings_per_min_without_init": round(60 * len(recs) / max(wall - init_s, 1e-9), 2)}
        base_rpm = 60 * len(recs) / base_s
        out = {
            "recordings": len(recs),
            "recording_s": args.duration,
            "cameras": list(cameras),
            "images": False,
            "baseline": "run_recording over the same recordings, one after another, in one process (no Ray)",
            "baseline_wall_s": round(base_s, 2),
            "baseline_recordings_per_min": round(base_rpm, 2),
            "ray_init_s": round(init_s, 2),
            "workers_1": runs[1],
            "workers_2": runs[2],
            "ratio_workers_1_vs_baseline": round(runs[1]["recordings_per_min"] / base_rpm, 3),
            "ratio_workers_2_vs_baseline": round(runs[2]["recordings_per_min"] / base_rpm, 3),
            "ratio_workers_2_vs_1": round(runs[2]["recordings_per_min"] / runs[1]["recordings_per_min"], 3),
            "loadavg": list(os.getloadavg()),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "ray": ray.__version__,
        }
        Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
        print(json.dumps(out, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
