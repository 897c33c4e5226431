"""Where two pipeline settings disagree on one frame: the unit of an A/B review.

Two :class:`~uav_replay.pipeline.frame.FrameResult` of the same camera frame, one per setting,
disagree in what matters to a reviewer when:

- ``detection``: one setting chose a detection and the other none;
- ``box``: both chose one, overlapping less than ``min_iou`` (IoU of ``[x1, y1, x2, y2]`` px boxes);
- ``modality``: the ISO switch put a different camera in charge;
- ``position``: one localized the drone and the other not, or both did, farther apart than
  ``max_position_m`` (world frame, m);
- ``track``: one holds a confirmed track and the other not (one of them lost it).

A frame the detector did not run on (RGB in the dark, frames the track coasts over) has no
detection in either and so no ``detection`` / ``box`` disagreement: the two agree that nothing was
looked at. Each kind is a stable string (report keys, log lines).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.frame import FrameResult

KINDS = ("detection", "box", "modality", "position", "track")


@dataclass(frozen=True, slots=True)
class DisagreeParams:
    """:param min_iou: boxes of the two settings overlapping less than this differ.
    :param max_position_m: estimates farther apart than this differ, m (about twice the default
        flight's depth MAE: smaller moves are the estimate's own noise, not a changed outcome)."""

    min_iou: float = 0.5
    max_position_m: float = 0.25

    def __post_init__(self) -> None:
        if not 0.0 < self.min_iou <= 1.0:
            raise ValueError(f"expected 0 < min_iou <= 1, found {self.min_iou}")
        if self.max_position_m <= 0:
            raise ValueError(f"expected max_position_m > 0, found {self.max_position_m}")


@dataclass(frozen=True, slots=True)
class Disagreement:
    """One frame on which A and B differ.

    :param kinds: the kinds that differ (subset of :data:`KINDS`, in that order).
    :param details: one short phrase per kind, same order (``"B only: score 0.93"``).
    """

    camera: str
    index: int
    t_ns: int
    kinds: tuple[str, ...]
    details: tuple[str, ...]

    def text(self) -> str:
        """One line for the log: the kinds first (a narrow log view shows the start)."""
        return f"A/B differ ({', '.join(self.kinds)}): {self.camera} frame {self.index}: " + "; ".join(self.details)


def _has_track(fr: FrameResult) -> bool:
    return fr.track is not None and fr.track.box_xyxy_px is not None


def disagreement(a: FrameResult, b: FrameResult, *, params: DisagreeParams = DisagreeParams()) -> Disagreement | None:
    """How A's and B's results for one frame differ, or None when they agree.

    :raises ValueError: ``a`` and ``b`` are not the same frame.
    """
    if (a.camera, a.index) != (b.camera, b.index):
        raise ValueError(f"expected the same frame, found {a.camera} {a.index} and {b.camera} {b.index}")
    kinds: list[str] = []
    details: list[str] = []
    da, db = a.detection_xyxy_px, b.detection_xyxy_px
    if (da is None) != (db is None):
        kinds.append("detection")
        details.append(f"A only: score {a.detection_score:.2f}" if db is None else f"B only: score {b.detection_score:.2f}")
    elif da is not None and db is not None:
        iou = float(box_iou_xyxy(da, db)[0, 0])
        if iou < params.min_iou:
            kinds.append("box")
            details.append(f"boxes IoU {iou:.2f}")
    ma = a.modality.modality if a.modality is not None else None
    mb = b.modality.modality if b.modality is not None else None
    if ma != mb:
        kinds.append("modality")
        details.append(f"modality A {ma}, B {mb}")
    pa, pb = a.position_m, b.position_m
    if (pa is None) != (pb is None):
        kinds.append("position")
        details.append("localized by A only" if pb is None else "localized by B only")
    elif pa is not None and pb is not None:
        gap = float(np.linalg.norm(np.asarray(pa) - np.asarray(pb)))
        if gap > params.max_position_m:
            kinds.append("position")
            details.append(f"positions {gap:.2f} m apart")
    ta, tb = _has_track(a), _has_track(b)
    if ta != tb:
        kinds.append("track")
        details.append("track held by A only" if ta else "track held by B only")
    if not kinds:
        return None
    return Disagreement(a.camera, a.index, a.t_ns, tuple(kinds), tuple(details))
