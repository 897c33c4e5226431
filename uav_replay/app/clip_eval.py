"""Thermal detection scored on labelled clips of real video (the Svanström layout, :mod:`clips`).

Each clip runs frame by frame through :class:`ThermalTracker` (the runner's detect-track-learn
loop); a labelled frame is a hit when the confirmed track's box has IoU >= ``iou_hit`` with a
``DRONE`` label; on a negative clip (bird, airplane, helicopter) what counts is how many frames
carry a box at all.
"""

from __future__ import annotations

from dataclasses import dataclass

from uav_replay.app.clips import CLIP_DT_S, Clip, iter_clip
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal import ThermalParams
from uav_replay.pipeline.thermal_track import ThermalTracker
from uav_replay.pipeline.verify import CropVerifier



@dataclass(frozen=True, slots=True)
class ClipScore:
    """:param labelled: frames with a drone label; :param hits: of those, at IoU >= the threshold;
    :param boxed: frames (of all) with a confirmed track's box."""

    clip: str
    negative: bool
    frames: int
    labelled: int
    hits: int
    boxed: int


def score_clip(clip: Clip, params: ThermalParams, *, iou_hit: float = 0.3, dt_s: float = CLIP_DT_S,
               verifier: CropVerifier | None = None) -> ClipScore:
    """One clip through a fresh :class:`ThermalTracker` with ``params`` (and ``verifier``: the
    reported box is then the verified track's only).

    :raises ReplayError: the clip's video or labels cannot be read.
    """
    tracker = ThermalTracker(params=params, verifier=verifier)
    frames = labelled = hits = boxed = 0
    for f in iter_clip(clip):
        box = tracker.step(f.image, dt_s=dt_s).box_xyxy_px
        frames += 1
        boxed += box is not None
        truth = f.drone_boxes_xyxy_px
        if len(truth):
            labelled += 1
            hits += box is not None and float(box_iou_xyxy(box, truth).max()) >= iou_hit
    return ClipScore(clip.name, clip.negative, frames, labelled, hits, boxed)
