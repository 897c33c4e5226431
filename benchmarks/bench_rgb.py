"""RGB detector benchmark: fps with track-guided crops vs the full frame (the baseline, same run),
and the correct rate on a held-out simulated recording (a seed never used for training).

    .venv/bin/python benchmarks/bench_rgb.py [--recording FILE.mcap] [--seed 900] [--duration 8]
                                             [--every-n 4] [--weights PT]

Without ``--recording`` it simulates one (default scenario, ``--seed``, ``--duration``) into a
temporary folder. Correct rate = share of lit frames (ISO < 6400) with the drone visible in the
recording's ``/truth/iphone/boxes`` (and its box not blown out white) whose best accepted box
(score >= 0.8) has IoU >= 0.5 with the truth box. Writes ``benchmarks/results/rgb.json``.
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

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_replay.app.labels import LabelParams, iter_recording_labels  # noqa: E402
from uav_replay.app.weights import load_detector  # noqa: E402
from uav_replay.pipeline.rgb import RgbDetector, RgbParams, blown_out  # noqa: E402
from uav_replay.pipeline.rgb_train import TrainSample, evaluate_detector  # noqa: E402


def simulate(path: Path, *, seed: int, duration_s: float, scenario: str = "default") -> None:
    exe = Path(sys.executable).with_name("uav-replay")
    subprocess.run([str(exe), "simulate", "-o", str(path), "--seed", str(seed), "--duration", str(duration_s),
                    "--scenario", scenario, "--force"], check=True, stdout=subprocess.DEVNULL)


def eval_samples(path: Path, *, every_n: int, dark_iso: float = 6400.0) -> tuple[list[TrainSample], list[TrainSample]]:
    """(lit frames with the drone visible in the truth, dark or drone-less frames as negatives);
    frames whose drone box is blown out white (``blown_out``) are in neither."""
    pos, neg = [], []
    for fr in iter_recording_labels(path, params=LabelParams(every_n=every_n, dark_iso=None)):
        dark = fr.iso is not None and fr.iso >= dark_iso
        if fr.truth_xyxy_px is not None and blown_out(cv2.imdecode(np.frombuffer(fr.image, np.uint8),
                                                                   cv2.IMREAD_COLOR), fr.truth_xyxy_px):
            continue
        if fr.truth_xyxy_px is not None and not dark:
            pos.append(TrainSample(fr.image, fr.truth_xyxy_px[None], False, fr.source))
        elif fr.truth_xyxy_px is None or dark:
            neg.append(TrainSample(fr.image, np.zeros((0, 4)), dark, fr.source))
    return pos, neg


def fps(detector: RgbDetector, samples: list[TrainSample], *, crop: bool) -> float:
    images = [s.decode() for s in samples]
    rois = [np.asarray(s.boxes_xyxy_px[0]) + np.array([6, -4, 6, -4]) if crop else None for s in samples]
    detector.detect(images[0], roi_xyxy=rois[0])  # warm-up
    t = time.perf_counter()
    for img, roi in zip(images, rois):
        detector.detect(img, roi_xyxy=roi)
    return len(images) / (time.perf_counter() - t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path)
    ap.add_argument("--seed", type=int, default=900)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--every-n", type=int, default=4)
    ap.add_argument("--weights", type=Path)
    ap.add_argument("--fps-frames", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "rgb.json")
    args = ap.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        rec = args.recording
        if rec is None:
            rec = Path(tmp) / f"heldout_s{args.seed}.mcap"
            simulate(rec, seed=args.seed, duration_s=args.duration)
        pos, neg = eval_samples(rec, every_n=args.every_n)
        det = load_detector(args.weights)
        full_half = RgbDetector.from_state(det.arch, det.state, params=RgbParams(full_frame_scale=0.5))
        rng = np.random.default_rng(0)
        e_full = evaluate_detector(det, pos + neg)
        e_crop = evaluate_detector(det, pos + neg, crop=True, rng=rng, jitter_px=10.0)
        e_half = evaluate_detector(full_half, pos + neg)
        n = min(args.fps_frames, len(pos))
        fps_full = fps(det, pos[:n], crop=False)
        fps_crop = fps(det, pos[:n], crop=True)
        fps_half = fps(full_half, pos[:n], crop=False)
    res = {
        "recording": str(args.recording) if args.recording else f"simulate --seed {args.seed} --duration {args.duration}",
        "weights": str(args.weights or "shipped"), "weights_info": {k: det.info.get(k) for k in
                                                                    ("seed", "steps_done", "inputs", "train_s")},
        "frames": {"lit_with_drone": len(pos), "negatives": len(neg), "every_n": args.every_n},
        "correct_rate": {"full_frame": e_full.correct_rate, "crop_tracked": e_crop.correct_rate,
                         "full_frame_half_scale": e_half.correct_rate},
        "false_positives_per_1000_frames": {
            "full_frame": 1000 * e_full.false_positives / max(1, len(pos) + len(neg)),
            "crop_tracked": 1000 * e_crop.false_positives / max(1, len(pos) + len(neg))},
        "mean_score_correct": e_full.mean_score,
        "fps_1080p": {"full_frame": fps_full, "crop_320": fps_crop, "full_frame_half_scale": fps_half},
        "ratio_crop_vs_full": fps_crop / fps_full,
        "goal_fps_crop": 20.0,
        "loadavg_before": load0, "loadavg_after": os.getloadavg(), "cpu_count": os.cpu_count(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
