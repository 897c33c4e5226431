#!/usr/bin/env python3
"""Evaluation that holds on real recordings (issue #18, items 3 and 5), on one simulated flight.

    .venv/bin/python benchmarks/bench_evaluation.py [--duration 12] [--seed 62] [--cameras rgb,thermal]

One default-scenario flight, replayed four ways through the same pipeline (``Runner``, both cameras):

* ``own``: as simulated (its truth boxes and its lidar);
* ``vicon``: its ``/truth/*/boxes`` dropped, so the detection figures are judged against the
  drone's VICON pose projected through the recorded calibration - compared with ``own``'s;
* ``office``: its LaserScans replaced by a UTM-30LX's scans of an office with people walking
  (``tests/foreign_scans.py``: 1081 beams over 270 deg, 0.001 m error codes; the drone not in
  them) - the depth error must not exceed ``camera``'s and stay <= 300 mm;
* ``camera``: no lidar stream at all (range from the box size only).

Held out: seed 62 was used for nothing else. The association was looked at on seed 61 (12 s)
and the tests' seed 3 (2.5 s): there the office scans' people still gave 20 of 580 RGB ranges
(within 3 % of the range from size) until clusters that came from off the camera's ray were
refused (``ClusterHistory``); its uncertainties come from the sensors' and the airframe's figures. Writes ``benchmarks/results/evaluation.json``; the
recordings are simulated under ``/tmp`` on first use and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.foreign_scans import replace_scans  # noqa: E402
from tests.helpers import copy_without  # noqa: E402
from uav_replay.app.runner import Runner, RunParams  # noqa: E402
from uav_replay.app.simulate import load_scenario, simulate_to_file  # noqa: E402
from uav_replay.replay.source import open_source  # noqa: E402


def _run(path: Path, cameras: tuple[str, ...], detector) -> dict:
    with open_source(path) as src:
        r = Runner(src, params=RunParams(cameras=cameras), detector=detector)
        for _ in r.frames_iter():
            pass
        s = r.summary(recording=str(path))
    return {"detection": {c: {k: s["detection"][c][k] for k in ("correct_rate", "visible_frames",
                                                                  "false_positives_per_1000_frames")} for c in cameras},
            "position_mae_mm": {c: s["position_mae_mm"][c] for c in cameras},
            "truth": {c: s["truth"][c]["source"] for c in cameras},
            "range_source": s["range_source"], "evaluation_not_made": s["evaluation_not_made"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--seed", type=int, default=62)
    ap.add_argument("--cameras", default="rgb,thermal")
    args = ap.parse_args()
    cameras = tuple(args.cameras.split(","))
    folder = Path(tempfile.gettempdir()) / "uav-replay-bench-evaluation"
    folder.mkdir(exist_ok=True)
    own = folder / f"default_{args.seed}_{args.duration:g}s.mcap"
    if not own.exists():
        simulate_to_file(own, load_scenario("default", None), seed=args.seed, duration_s=args.duration)
    variants = {"own": own,
                "vicon": copy_without(own, own.with_name(own.stem + "_vicon.mcap"),
                                      drop_topics=["/truth/iphone/boxes", "/truth/flir/boxes"]),
                "office": replace_scans(own, own.with_name(own.stem + "_office.mcap"), seed=args.seed),
                "camera": copy_without(own, own.with_name(own.stem + "_camera.mcap"), drop_topics=["/hokuyo/scan"])}
    detector = None
    if "rgb" in cameras:
        from uav_replay.app.weights import load_detector
        from uav_replay.pipeline.rgb import RgbParams

        detector = load_detector(None, params=RgbParams(num_threads=1))
    runs, wall = {}, {}
    for name, path in variants.items():
        t0 = time.perf_counter()
        runs[name] = _run(path, cameras, detector)
        wall[name] = round(time.perf_counter() - t0, 1)
    res = {"recording": {"scenario": "default", "seed": args.seed, "duration_s": args.duration},
           "runs": runs, "wall_s": wall,
           "correct_rate_vicon_minus_truth_boxes": {
               c: runs["vicon"]["detection"][c]["correct_rate"] - runs["own"]["detection"][c]["correct_rate"]
               for c in cameras},
           "depth_mae_mm": {c: {k: runs[k]["position_mae_mm"][c]["z"] for k in ("own", "office", "camera")}
                            for c in cameras},
           "goal_office_depth": "<= camera-only and <= 300 mm",
           "meets_goal": all(runs["office"]["position_mae_mm"][c]["z"] <= runs["camera"]["position_mae_mm"][c]["z"]
                             + 1.0 and runs["office"]["position_mae_mm"][c]["z"] <= 300.0 for c in cameras),
           "loadavg": list(os.getloadavg()), "cpu_count": os.cpu_count(), "python": platform.python_version()}
    out = REPO / "benchmarks" / "results" / "evaluation.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: res[k] for k in ("correct_rate_vicon_minus_truth_boxes", "depth_mae_mm", "meets_goal")},
                     indent=1))


if __name__ == "__main__":
    main()
