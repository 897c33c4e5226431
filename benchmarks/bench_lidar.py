"""Lidar segmentation throughput (scans/s) on 721-beam scans with a drone cluster.

Baseline measured in the same run: the foreground test alone (``r < bg - margin``, vectorised).
Writes ``benchmarks/results/lidar.json``. Goal: >= 5000 scans/s.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from uav_replay.pipeline.lidar import LidarBackground, LidarParams, segment_scan


def main() -> None:
    rng = np.random.default_rng(0)
    angles = np.deg2rad(np.linspace(-90, 90, 721))
    wall = 4.0 + 6.0 * np.abs(np.sin(angles))
    p = LidarParams()
    bg = LidarBackground(721, p)
    for _ in range(p.learn_scans):
        bg.observe(wall + rng.normal(0, 0.04, 721))
    scans = []
    for k in range(200):
        r = wall + rng.normal(0, 0.04, 721)
        r[250 + k:270 + k] = 4.0 + rng.normal(0, 0.04, 20)
        r[rng.integers(0, 721, 5)] = np.nan
        scans.append(r)
    n_rep = 25

    def run(fn) -> float:
        t0 = time.perf_counter()
        for _ in range(n_rep):
            for s in scans:
                fn(s)
        return n_rep * len(scans) / (time.perf_counter() - t0)

    bgr = bg.ranges_m
    base = run(lambda s: np.isfinite(s) & (s < bgr - 0.25))
    seg = run(lambda s: segment_scan(s, angles, background=bg, params=p))

    def seg_update(s):
        res = segment_scan(s, angles, background=bg, params=p)
        bg.observe(s, res.foreground_mask)

    seg_upd = run(seg_update)
    res = {"beams": 721, "scans": n_rep * len(scans), "scans_per_s_segment": round(seg, 1),
           "scans_per_s_segment_and_background_update": round(seg_upd, 1),
           "scans_per_s_baseline_foreground_test": round(base, 1),
           "ratio_segment_vs_baseline": round(seg / base, 4), "goal_scans_per_s": 5000,
           "meets_goal": seg_upd >= 5000, "loadavg": list(os.getloadavg()), "cpu_count": os.cpu_count(),
           "python": platform.python_version(), "numpy": np.__version__}
    out = Path(__file__).resolve().parent / "results" / "lidar.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
