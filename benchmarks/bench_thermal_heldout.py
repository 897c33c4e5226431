"""Thermal detection on real clips held out of tuning, and the detector's throughput.

Real data: the Svanström thermal clips (320 x 256, outdoors, moving camera) of
``../shared/data/svanstrom-train`` split by clip (:mod:`uav_replay.app.clips`): figures on
``Split.HELD_OUT`` first (never tuned on), then ``Split.TRAIN`` (what the clip configuration was
tuned on). Each clip runs through :class:`ThermalTracker` frame by frame (search window around the
track, whole frame on a miss, background model, warm-fixture cue), as ``run`` does
(:func:`uav_replay.app.clip_eval.score_clip`); a labelled frame is a hit when
the confirmed track's box has IoU >= 0.3 with the label. On the negative clips (bird, airplane,
helicopter) the figure is the share of frames with a box. Two configurations, same loop: the
paper's global Yen threshold (``ThermalParams()``, the rig's default) and :func:`clip_params`.

Throughput: detector calls per second, full frame and in a track window, on 640 x 512 frames
(the rig's; the clip frames upscaled 2x) and on the 320 x 256 clip frames; best of 5 passes.

Simulator families (``--sim DIR``): the default hall and ``recordings/warm_fixtures.toml`` (a lamp
hotter than the drone, motors as separate hot spots), seeds none of the detector was tuned on,
through ``run``'s thermal path (:func:`sim_families`).

Usage: ``nice -n 10 python benchmarks/bench_thermal_heldout.py [--data DIR] [--train-every N]
[--sim DIR --sim-seeds 21,22 --sim-duration 12]``;
writes ``benchmarks/results/thermal_heldout.json``. Goals (issue 18): held-out drone clips >= 85 %
of labelled frames at IoU >= 0.3; negatives <= 5 % of frames boxed; detector >= 300 fps.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import cv2
import numpy as np

from uav_replay.app.clip_eval import score_clip
from uav_replay.app.clips import Split, iter_clip, list_clips
from uav_replay.app.weights import load_verifier
from uav_replay.pipeline.thermal import ThermalParams, clip_params, detect_thermal, roi_around_box

from bench_thermal import _fps  # noqa: E402  (run as a script: benchmarks/ is on sys.path)

IOU_HIT = 0.3


def score_split(clips, params: ThermalParams, verifier=None) -> dict:
    """Hit rate over the drone clips' labelled frames, boxed rate over the negatives' frames, per clip."""
    per = [score_clip(c, params, iou_hit=IOU_HIT, verifier=verifier) for c in clips]
    drones = [p for p in per if not p.negative]
    negs = [p for p in per if p.negative]
    lab = sum(p.labelled for p in drones)
    nf = sum(p.frames for p in negs)
    return {"drone_clips": len(drones), "labelled_frames": lab,
            "hit_rate_iou_0_3": round(sum(p.hits for p in drones) / lab, 4) if lab else None,
            "negative_clips": len(negs), "negative_frames": nf,
            "negative_boxed_rate": round(sum(p.boxed for p in negs) / nf, 4) if nf else None,
            "per_clip": {p.clip: round(p.boxed / max(p.frames, 1), 3) if p.negative else
                         round(p.hits / max(p.labelled, 1), 3) for p in per}}


def throughput(clip, params: ThermalParams) -> dict:
    """Detector calls per second on the clip's first labelled frames, at 320 x 256 and upscaled to 640 x 512."""
    frames, boxes = [], []
    for f in iter_clip(clip, labelled_only=True):
        frames.append(np.ascontiguousarray(f.image[..., 0]))
        boxes.append(f.drone_boxes_xyxy_px[0])
        if len(frames) == 60:
            break
    out = {}
    for scale in (1, 2):
        fr = [cv2.resize(f, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR) if scale > 1 else f for f in frames]
        rois = [roi_around_box(b * scale, f.shape) for b, f in zip(boxes, fr)]
        key = f"{fr[0].shape[1]}x{fr[0].shape[0]}"
        out[f"fps_full_frame_{key}"] = round(_fps(lambda f: detect_thermal(f, params=params), fr, 5), 1)
        it = iter(range(10 ** 9))
        out[f"fps_track_roi_{key}"] = round(_fps(lambda f: detect_thermal(
            f, params=params, roi_xyxy=rois[next(it) % len(rois)]), fr, 5), 1)
    return out


def verifier_rate(verifier) -> float:
    """Patches scored per second, one detection at a time (as a track step asks), best of 5 x 200."""
    img = np.random.default_rng(0).integers(0, 255, (256, 320), dtype=np.uint8)
    box = np.array([[150.0, 120.0, 168.0, 133.0]])
    best = 0.0
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(200):
            verifier.probabilities(img, box)
        best = max(best, 200 / (time.perf_counter() - t0))
    return round(best, 1)


SIM_FAMILIES = {"default": None, "warm_fixtures": "recordings/warm_fixtures.toml"}


def sim_families(out_dir: Path, *, seeds: tuple[int, ...], duration_s: float, verifier: str | None = None) -> dict:
    """Simulated recordings per family and seed, through ``run``'s thermal path with each method.

    A frame is correct when the confirmed track's box has IoU >= 0.5 with the thermal truth box
    (the paper's criterion, as ``report.json``'s correct rate); frames without a truth box are not
    counted. The recordings are written once into ``out_dir`` and reused.
    """
    from uav_replay.app.runner import Runner, RunParams
    from uav_replay.app.simulate import load_scenario, simulate_to_file
    from uav_replay.geometry import box_iou_xyxy
    from uav_replay.replay.source import open_source

    root = Path(__file__).resolve().parents[1]
    res: dict = {}
    for fam, cfg in SIM_FAMILIES.items():
        for seed in seeds:
            path = out_dir / f"{fam}_{seed}_{duration_s:g}s.mcap"
            if not path.exists():
                simulate_to_file(path, load_scenario("default", root / cfg if cfg else None), seed=seed,
                                 duration_s=duration_s)
            for name, method, ver in (("yen_paper", "yen", None), ("local", "local", None),
                                      ("yen_verified", "yen", verifier or "shipped")):
                runner = Runner(open_source(path), params=RunParams(cameras=("thermal",), thermal_verifier=ver,
                                                                    thermal=ThermalParams(method=method)))
                n = ok = 0
                for fr in runner.frames_iter():
                    if fr.camera != "thermal" or fr.truth_xyxy_px is None:
                        continue
                    n += 1
                    box = fr.track.box_xyxy_px if fr.track is not None else None
                    box = None if fr.verified is False else box
                    ok += box is not None and float(box_iou_xyxy(box, fr.truth_xyxy_px)[0, 0]) >= 0.5
                res.setdefault(fam, {}).setdefault(name, {})[str(seed)] = {
                    "truth_frames": n, "correct": ok, "correct_rate": round(ok / n, 4) if n else None}
                print(fam, seed, name, res[fam][name][str(seed)], flush=True)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"
                                          / "svanstrom-train"), help="the clips (default: ../shared/data/svanstrom-train)")
    ap.add_argument("--train-every", type=int, default=1, help="score every N-th training clip (1: all)")
    ap.add_argument("--sim", type=Path, default=None, metavar="DIR",
                    help="also the simulator families (recordings written to / reused from DIR)")
    ap.add_argument("--sim-seeds", default="21", help="comma-separated seeds (none was tuned on)")
    ap.add_argument("--verifier", type=Path, default=None, help="verifier weights (default: the shipped thermal one)")
    ap.add_argument("--parts", default="held_out,train", help="comma list of held_out, train")
    ap.add_argument("--sim-duration", type=float, default=12.0, help="seconds per simulated recording")
    args = ap.parse_args()
    configs = {"yen_paper": (ThermalParams(), None), "clip_local": (clip_params(), None),
               "clip_local_verified": (clip_params(), load_verifier(args.verifier, modality="thermal"))}
    held = list_clips(args.data, "thermal", split=Split.HELD_OUT)
    train = list_clips(args.data, "thermal", split=Split.TRAIN)[::args.train_every]
    t0 = time.perf_counter()
    res: dict = {"data": args.data, "iou_hit": IOU_HIT, "held_out": {}, "train": {}}
    parts = set(args.parts.split(","))
    for part, clips in (("held_out", held), ("train", train)):
        for name, (p, v) in configs.items():
            if part in parts:
                res[part][name] = score_split(clips, p, v)
                print(name, part, {k: x for k, x in res[part][name].items() if k != "per_clip"}, flush=True)
    probe = next(c for c in held if not c.negative)
    res["throughput"] = {name: throughput(probe, p) for name, (p, v) in configs.items() if v is None}
    res["throughput"]["verifier_patches_per_s"] = verifier_rate(configs["clip_local_verified"][1])
    if args.sim is not None:
        args.sim.mkdir(parents=True, exist_ok=True)
        res["sim_families"] = sim_families(args.sim, seeds=tuple(int(v) for v in args.sim_seeds.split(",")),
                                           duration_s=args.sim_duration,
                                           verifier=str(args.verifier) if args.verifier else None)
    res["goals"] = {"held_out_hit_rate": 0.85, "negative_boxed_rate_max": 0.05, "fps": 300}
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    res.update({"loadavg": list(os.getloadavg()), "cpu_count": os.cpu_count(), "python": platform.python_version(),
                "cv2": cv2.__version__})
    out = Path(__file__).resolve().parent / "results" / "thermal_heldout.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res["throughput"], indent=2))


if __name__ == "__main__":
    main()
