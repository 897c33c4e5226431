"""RGB detector on what it was not trained on: the real visible clips held out of training and the
simulator's appearance families held out of training (issue #17's headline figures).

    .venv/bin/python benchmarks/bench_rgb_heldout.py [--weights PT] [--every 5] [--parts real,sim]
                                                     [--clips ../shared/data/svanstrom-train]
                                                     [--sim-frames 200] [--out NAME.json]

* ``real``: every ``--every``-th frame of the :attr:`Split.HELD_OUT` visible clips of
  ``app/clips.py`` (drone clips ``n % 4 == 3``, negatives with an even number; never trained or
  tuned on). Correct rate: labelled drone frames whose best accepted box (score >= the
  detector's threshold, 0.8) has IoU >= 0.3 with the label, on the whole 640x512 frame (no track:
  re-acquisition, the hardest case). Negatives: % of the bird / airplane / helicopter frames
  with any accepted box.
* ``sim``: ``--sim-frames`` frames of each held-out appearance family of
  :mod:`uav_replay.sim.appearance` (halls and drones never drawn for training), same scoring at
  IoU >= 0.3 and >= 0.5, plus the share of its drone-less frames with a box.

Writes ``benchmarks/results/rgb_heldout.json`` (or ``--out``) and prints it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_replay.app.clips import Split, iter_clip, list_clips  # noqa: E402
from uav_replay.app.weights import default_weights_path, load_detector  # noqa: E402
from uav_replay.pipeline.rgb import RgbDetector  # noqa: E402
from uav_replay.pipeline.rgb_train import evaluate_detector  # noqa: E402

def _default_clips() -> Path:
    """``$UAV_REPLAY_SHARED_DATA/svanstrom-train``, else ``../shared/data/svanstrom-train`` beside the
    checkout (or beside its parent: a git worktree under ``wt/``)."""
    import os

    if os.environ.get("UAV_REPLAY_SHARED_DATA"):
        return Path(os.environ["UAV_REPLAY_SHARED_DATA"]) / "svanstrom-train"
    for up in (ROOT.parent, ROOT.parent.parent):
        if (up / "shared" / "data" / "svanstrom-train").is_dir():
            return up / "shared" / "data" / "svanstrom-train"
    return ROOT.parent / "shared" / "data" / "svanstrom-train"


DEFAULT_CLIPS = _default_clips()


def real_clips(detector: RgbDetector, root: Path, *, every: int) -> dict:
    """Per-clip and pooled figures on the held-out visible clips."""
    per_clip, hits, n_pos, boxed, n_neg, t0 = {}, 0, 0, 0, 0, time.monotonic()
    for clip in list_clips(root, "visible", split=Split.HELD_OUT):
        samples = [fr.to_sample() for fr in iter_clip(clip, every=every)]
        if not clip.negative:
            samples = [s for s in samples if len(s.boxes_xyxy_px)]
        r = evaluate_detector(detector, samples, iou_min=0.3)
        if clip.negative:
            per_clip[clip.name] = {"frames": r.n_negative, "with_box": r.negatives_with_box}
            boxed, n_neg = boxed + r.negatives_with_box, n_neg + r.n_negative
        else:
            ok = int(np.sum(r.ious >= 0.3))
            per_clip[clip.name] = {"frames": r.n_positive, "correct": ok,
                                   "median_iou": round(float(np.median(r.ious)), 3) if len(r.ious) else None}
            hits, n_pos = hits + ok, n_pos + r.n_positive
        print(clip.name, per_clip[clip.name], flush=True)
    return {"clips": per_clip, "drone_frames": n_pos, "correct_iou03": hits,
            "correct_rate_iou03": round(hits / max(n_pos, 1), 4), "negative_frames": n_neg,
            "negative_frames_with_box": boxed, "negative_box_rate": round(boxed / max(n_neg, 1), 4),
            "seconds": round(time.monotonic() - t0, 1)}


def sim_families(detector: RgbDetector, *, frames: int) -> dict:
    """Figures on each held-out appearance family of the simulator."""
    from uav_replay.sim.appearance import HELD_OUT_FAMILIES, render_family_samples

    out, t0 = {}, time.monotonic()
    for fam in HELD_OUT_FAMILIES:
        samples = render_family_samples(fam, n=frames, seed=7_000)
        pos = [s for s in samples if len(s.boxes_xyxy_px)]
        neg = [s for s in samples if not len(s.boxes_xyxy_px)]
        r = evaluate_detector(detector, pos, iou_min=0.3)
        rn = evaluate_detector(detector, neg, iou_min=0.3)
        out[fam.name] = {"drone_frames": r.n_positive, "correct_rate_iou03": round(float(np.mean(r.ious >= 0.3)), 4),
                         "correct_rate_iou05": round(float(np.mean(r.ious >= 0.5)), 4),
                         "negative_frames": rn.n_negative,
                         "negative_box_rate": round(rn.negatives_with_box / max(rn.n_negative, 1), 4)}
        print(fam.name, out[fam.name], flush=True)
    total = sum(v["drone_frames"] for v in out.values())
    pooled = sum(v["correct_rate_iou03"] * v["drone_frames"] for v in out.values()) / max(total, 1)
    return {"families": out, "correct_rate_iou03": round(pooled, 4), "seconds": round(time.monotonic() - t0, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped ones)")
    ap.add_argument("--clips", type=Path, default=DEFAULT_CLIPS)
    ap.add_argument("--every", type=int, default=5, help="every n-th clip frame (default 5)")
    ap.add_argument("--parts", default="real,sim", help="comma list of real, sim")
    ap.add_argument("--sim-frames", type=int, default=200, help="frames per held-out family (default 200)")
    ap.add_argument("--verifier", type=Path, default=None, metavar="PT",
                    help="also gate each accepted box with this visible crop verifier (p >= --min-p)")
    ap.add_argument("--min-p", type=float, default=0.5, help="the verifier's probability a box needs (default 0.5)")
    ap.add_argument("--score-threshold", type=float, default=None,
                    help="the detector's own acceptance score (default RgbParams': 0.8)")
    ap.add_argument("--out", default="rgb_heldout.json")
    args = ap.parse_args()
    from uav_replay.pipeline.rgb import RgbParams

    rgb_params = RgbParams() if args.score_threshold is None else RgbParams(score_threshold=args.score_threshold)
    detector = load_detector(args.weights, params=rgb_params)
    if args.verifier is not None:
        from uav_replay.app.weights import load_verifier
        from uav_replay.pipeline.verify import VerifiedDetector

        detector = VerifiedDetector(detector, load_verifier(args.verifier, modality="visible"), min_p=args.min_p)
    res: dict = {"weights": str(args.weights or default_weights_path().name),
                 "verifier": None if args.verifier is None else {"file": str(args.verifier), "min_p": args.min_p},
                 "score_threshold": rgb_params.score_threshold,
                 "weights_info": {
        k: detector.info.get(k) for k in ("steps_done", "inputs", "init", "train_s") if k in detector.info}}
    parts = set(args.parts.split(","))
    if "real" in parts:
        res["real_visible_heldout"] = {"every": args.every, **real_clips(detector, args.clips, every=args.every)}
    if "sim" in parts:
        res["sim_heldout_families"] = {"frames_per_family": args.sim_frames,
                                       **sim_families(detector, frames=args.sim_frames)}
    out = Path(__file__).resolve().parent / "results" / args.out
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps({k: v for k, v in res.items()}, indent=1)[:3000])


if __name__ == "__main__":
    main()
