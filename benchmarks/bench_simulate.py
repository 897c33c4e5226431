"""Simulation speed: seconds of recording written per second of wall time, CPU ms per message of
each stream, against a naive renderer measured in the same run (fresh full-frame noise and a
full-frame gamma conversion per RGB frame, the approach DESIGN.md rules out).

    .venv/bin/python benchmarks/bench_simulate.py [--duration 60] [--seed 0] [--scenario default] [--workers 2]

The full run (``--workers`` render threads) gives wall time and throughput; per-stream CPU ms
come from a second, single-threaded pass over the first ``--profile-s`` seconds. Writes ``benchmarks/results/simulate.json``; the recording goes to a temporary folder.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from uav_replay.replay.writer import RecordingWriter  # noqa: E402
from uav_replay.schemas.contract import TRUTH_METADATA_NAME  # noqa: E402
from uav_replay.sim import simulate_messages  # noqa: E402
from uav_replay.sim.rgb import GAMMA  # noqa: E402
from uav_replay.sim.scenario import scenario_preset  # noqa: E402


def naive_rgb_ms(run, frames: int = 6) -> float:
    """CPU ms per RGB frame of the naive approach: full-frame gamma of the radiance map, fresh
    Gaussian noise per frame, then the same JPEG encode."""
    bg = run.scene.rgb.background.radiance_on
    rng = np.random.default_rng(0)
    start = time.process_time()
    for _ in range(frames):
        img = 255.0 * np.power(np.clip(bg * 1.0, 0, 1), GAMMA) + rng.normal(0, 1.2, bg.shape)
        cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return (time.process_time() - start) / frames * 1e3


def per_stream_cpu(scenario: str, seed: int, duration_s: float) -> tuple[dict, dict]:
    """CPU ms per message by stream, single-threaded: (generation, writer)."""
    run = simulate_messages(scenario_preset(scenario), seed=seed, duration_s=duration_s, workers=1)
    gen: dict[str, float] = defaultdict(float)
    wrt: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    with tempfile.TemporaryDirectory() as tmp:
        writer = RecordingWriter(Path(tmp) / "profile.mcap")
        it = iter(run)
        while True:
            c = time.thread_time()
            try:
                m = next(it)
            except StopIteration:
                break
            c2 = time.thread_time()
            writer.write(m.role, m.record, log_time_ns=m.log_time_ns)
            c3 = time.thread_time()
            gen[m.role.value] += (c2 - c) * 1e3
            wrt[m.role.value] += (c3 - c2) * 1e3
            count[m.role.value] += 1
        writer.close()
    return ({k: round(v / count[k], 3) for k, v in sorted(gen.items())},
            {k: round(v / count[k], 3) for k, v in sorted(wrt.items())})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--profile-s", type=float, default=6.0, help="seconds profiled per stream, single-threaded")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "simulate.json"))
    args = ap.parse_args()
    load_before = os.getloadavg()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    run = simulate_messages(scenario_preset(args.scenario), seed=args.seed, duration_s=args.duration,
                            workers=args.workers)
    setup_wall_s = time.perf_counter() - wall0
    count = 0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        writer = RecordingWriter(path)
        for m in run:
            writer.write(m.role, m.record, log_time_ns=m.log_time_ns)
            count += 1
        writer.add_json_metadata(TRUTH_METADATA_NAME, run.truth())
        writer.close()
        size = path.stat().st_size
    wall_s = time.perf_counter() - wall0
    cpu_s = time.process_time() - cpu0
    load_after = os.getloadavg()
    gen_ms, write_ms = per_stream_cpu(args.scenario, args.seed, min(args.profile_s, args.duration))
    naive = naive_rgb_ms(run)
    ours_rgb = gen_ms["rgb_image"]
    result = {
        "duration_s": args.duration, "scenario": args.scenario, "seed": args.seed, "workers": args.workers,
        "wall_s": round(wall_s, 2), "cpu_s": round(cpu_s, 2), "setup_wall_s": round(setup_wall_s, 2),
        "recording_s_per_wall_s": round(args.duration / wall_s, 3),
        "recording_s_per_cpu_s": round(args.duration / cpu_s, 3),
        "limit_wall_s_for_60s": 180.0, "meets_limit": bool(wall_s * 60.0 / args.duration < 180.0),
        "messages": count, "size_mb": round(size / 1e6, 1),
        "profile_s": min(args.profile_s, args.duration),
        "cpu_ms_per_message": gen_ms, "writer_cpu_ms_per_message": write_ms,
        "baseline": {"naive_rgb_cpu_ms_per_frame": round(naive, 2), "rgb_cpu_ms_per_frame": round(ours_rgb, 2),
                     "speedup_vs_naive": round(naive / max(ours_rgb, 1e-9), 2)},
        "loadavg_before": [round(v, 2) for v in load_before], "loadavg_after": [round(v, 2) for v in load_after],
        "cpus": os.cpu_count(),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
