"""Patches for the crop verifier (:mod:`uav_replay.pipeline.verify`), mined from labelled clips.

A verifier must learn what the first stage *boxes*, not only what the labels box: so every clip
runs through the same first stage ``run`` uses on it (thermal: :class:`ThermalTracker` with
:func:`clip_params`, its detections and its track's box each frame; RGB: the detector on the whole
frame, its candidates at or above ``rgb_floor``), and each box is labelled by its IoU with the
clip's ``DRONE`` labels: a drone at IoU >= ``pos_iou``, not a drone under ``neg_iou`` (between
the two: left out, neither). Every ``label_every``-th frame the labels themselves are added too (the
drones, and on a bird / airplane / helicopter clip the labelled object, the hardest negative there
is). Only :attr:`Split.TRAIN` clips are mined for training (:mod:`uav_replay.app.clips`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from uav_replay.app.clips import CLIP_DT_S, Clip, iter_clip
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal import clip_params
from uav_replay.pipeline.thermal_track import ThermalTracker
from uav_replay.pipeline.verify import PATCH_PX, PatchGeometry, extract_patches, luma



@dataclass(frozen=True, slots=True)
class MineParams:
    """:param every: frames of a clip run through the first stage (thermal: every frame, as the
    tracker needs; RGB: every ``every``-th). :param label_every: add the labels' own boxes every
    this many frames. :param rgb_floor: RGB candidates at or above this score are boxes."""

    pos_iou: float = 0.3
    neg_iou: float = 0.05
    label_every: int = 3
    rgb_every: int = 3
    rgb_floor: float = 0.3
    rgb_max_candidates: int = 5


@dataclass(frozen=True, slots=True)
class ClipPatches:
    """One clip's patches: ``patches`` ``(N, P, P)`` uint8, ``labels`` ``(N,)`` uint8 (1 = drone)."""

    clip: str
    negative: bool
    patches: np.ndarray
    labels: np.ndarray


def _label(boxes: np.ndarray, truth: np.ndarray, p: MineParams) -> np.ndarray:
    """``(N,)`` int8: 1 drone, 0 not a drone, -1 in between (left out)."""
    if not len(boxes):
        return np.zeros(0, np.int8)
    iou = box_iou_xyxy(boxes, truth).max(axis=1) if len(truth) else np.zeros(len(boxes))
    return np.where(iou >= p.pos_iou, 1, np.where(iou < p.neg_iou, 0, -1)).astype(np.int8)


def mine_clip(clip: Clip, *, detector=None, params: MineParams = MineParams(),
              geometry: PatchGeometry = PatchGeometry()) -> ClipPatches:
    """Patches of one clip (module docstring). ``detector``: the RGB detector (visible clips only).

    :raises ReplayError: the clip's video or labels cannot be read.
    """
    p = params
    tracker = ThermalTracker(params=clip_params()) if clip.modality == "thermal" else None
    if tracker is None and detector is None:
        raise ValueError("expected an RGB detector to mine a visible clip, found None")
    patches, labels = [], []
    for f in iter_clip(clip):
        if tracker is None and f.index % p.rgb_every:
            continue
        gray = luma(f.image)
        if tracker is not None:
            st = tracker.step(gray, dt_s=CLIP_DT_S)
            found = [st.detection.boxes_xyxy_px.reshape(-1, 4)]
            if st.track.box_xyxy_px is not None:
                found.append(np.asarray(st.track.box_xyxy_px, np.float64).reshape(1, 4))
        else:
            r = detector.detect(f.image)
            keep = r.candidate_scores >= p.rgb_floor
            found = [r.candidates_xyxy_px[keep][:p.rgb_max_candidates].astype(np.float64)]
        if f.index % p.label_every == 0:
            found.append(f.drone_boxes_xyxy_px if not clip.negative else f.boxes_xyxy_px)
        _add(patches, labels, gray, found, f.drone_boxes_xyxy_px, p, geometry, negative=clip.negative)
    return _collect(clip.name, clip.negative, patches, labels)


def _add(patches: list, labels: list, gray: np.ndarray, found: list[np.ndarray], truth: np.ndarray,
         p: MineParams, geometry: PatchGeometry, *, negative: bool = False) -> None:
    """Label one frame's boxes against ``truth`` and append their patches (not the in-between ones)."""
    boxes = np.concatenate([np.asarray(b, np.float64).reshape(-1, 4) for b in found])
    lab = _label(boxes, truth, p)
    if negative:
        lab[:] = 0  # nothing in a bird / airplane / helicopter clip is a drone
    keep = lab >= 0
    if keep.any():
        patches.append(extract_patches(gray, boxes[keep], geometry=geometry))
        labels.append(lab[keep].astype(np.uint8))


def _collect(name: str, negative: bool, patches: list, labels: list) -> ClipPatches:
    return ClipPatches(name, negative,
                       np.concatenate(patches) if patches else np.zeros((0, PATCH_PX, PATCH_PX), np.uint8),
                       np.concatenate(labels) if labels else np.zeros(0, np.uint8))


def mine_clips(clips: Iterable[Clip], **kw) -> Iterator[ClipPatches]:
    """:func:`mine_clip` for each clip, in order."""
    for clip in clips:
        yield mine_clip(clip, **kw)


def mine_recording(path, *, camera: str = "thermal", params: MineParams = MineParams(),
                   geometry: PatchGeometry = PatchGeometry(), name: str | None = None) -> ClipPatches:
    """Patches of one camera of a recording with truth (a simulated one: its truth boxes, or
    VICON projected through the recorded calibration), through ``run``'s own path for that
    camera: thermal, the detections and the track's box of every frame; RGB, the detector's
    candidates at or above ``rgb_floor`` (top ``rgb_max_candidates``, on the frames it ran on) and
    the track's box; each labelled by IoU with the truth box, and the truth box itself every
    ``label_every``-th frame. A frame without a truth box adds nothing (what it holds is unknown:
    the drone may be there, unlabelled).

    :raises UavReplayError: the recording cannot be read (as ``run``).
    """
    from pathlib import Path

    from uav_replay.app.runner import Runner, RunParams
    from uav_replay.replay.source import open_source

    if camera not in ("thermal", "rgb"):
        raise ValueError(f"expected camera thermal or rgb, found {camera!r}")
    runner = Runner(open_source(path), params=RunParams(cameras=(camera,), rgb_verifier=None, thermal_verifier=None))
    patches, labels = [], []
    for fr in runner.frames_iter():
        ran = fr.thermal if camera == "thermal" else fr.rgb
        if fr.camera != camera or ran is None or fr.truth_xyxy_px is None:
            continue
        gray = luma(runner._decode(fr.bundle))
        truth = np.asarray(fr.truth_xyxy_px, np.float64).reshape(-1, 4)
        if camera == "thermal":
            found = [ran.boxes_xyxy_px.reshape(-1, 4)]
        else:
            keep = np.asarray(ran.candidate_scores) >= params.rgb_floor
            found = [np.asarray(ran.candidates_xyxy_px, np.float64)[keep][:params.rgb_max_candidates]]
        if fr.track is not None and fr.track.box_xyxy_px is not None:
            found.append(np.asarray(fr.track.box_xyxy_px, np.float64).reshape(1, 4))
        if fr.index % params.label_every == 0:
            found.append(truth)
        _add(patches, labels, gray, found, truth, params, geometry)
    return _collect(name or Path(path).stem, False, patches, labels)
