"""Streaming accuracy accumulators: the paper's Tables III and IV, plus APE and velocity error.

Nothing is kept per frame: sums, counts and extents only, so memory stays flat for hours of
recording. The caller interpolates the truth at each estimate's time and passes both. Segments
(e.g. ``"lit"``, ``"dark"``, ``"in_plane"``, ``"out_of_plane"``) get their own accumulators.

Position errors are reported per axis as MAE in mm and as a percentage of the truth
trajectory's extent on that axis (max - min), in world axes (x, y, z) and camera axes
(lateral = optical x, vertical = optical y, depth = optical z).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uav_replay.geometry import box_iou_xyxy

WORLD_AXES = ("x", "y", "z")
CAMERA_AXES = ("lateral", "vertical", "depth")


class _AxisStats:
    """Per-axis |error| sums and the truth's extent on each axis."""

    __slots__ = ("n", "abs_sum", "sq_sum", "lo", "hi")

    def __init__(self) -> None:
        self.n = 0
        self.abs_sum = np.zeros(3)
        self.sq_sum = 0.0
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)

    def add(self, err: np.ndarray, truth: np.ndarray) -> None:
        self.n += 1
        self.abs_sum += np.abs(err)
        self.sq_sum += float(err @ err)
        self.lo = np.minimum(self.lo, truth)
        self.hi = np.maximum(self.hi, truth)

    def to_dict(self, axes: tuple[str, ...]) -> dict[str, Any]:
        if self.n == 0:
            return {"n": 0}
        mae_mm = self.abs_sum / self.n * 1000.0
        extent = self.hi - self.lo
        pct = np.where(extent > 0, mae_mm / np.where(extent > 0, extent * 1000.0, 1.0) * 100.0, np.nan)
        return {"n": self.n, "mae_mm": dict(zip(axes, mae_mm.tolist())),
                "extent_m": dict(zip(axes, extent.tolist())),
                "mae_pct_of_extent": dict(zip(axes, [None if np.isnan(v) else v for v in pct.tolist()])),
                "rmse_mm": float(np.sqrt(self.sq_sum / self.n) * 1000.0)}


class _SegmentStats:
    __slots__ = ("world", "camera", "vel_n", "vel_abs", "vel_sq", "frames", "visible", "correct",
                 "false_pos", "detections", "score_sum", "iou_sum")

    def __init__(self) -> None:
        self.world, self.camera = _AxisStats(), _AxisStats()
        self.vel_n, self.vel_abs, self.vel_sq = 0, np.zeros(3), 0.0
        self.frames = self.visible = self.correct = self.false_pos = self.detections = 0
        self.score_sum = self.iou_sum = 0.0

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"position_world": self.world.to_dict(WORLD_AXES),
                             "position_camera": self.camera.to_dict(CAMERA_AXES)}
        if self.world.n:
            d["ape_rmse_mm"] = d["position_world"]["rmse_mm"]
        if self.vel_n:
            d["velocity"] = {"n": self.vel_n, "mae_m_s": dict(zip(WORLD_AXES, (self.vel_abs / self.vel_n).tolist())),
                             "rmse_m_s": float(np.sqrt(self.vel_sq / self.vel_n))}
        if self.frames:
            d["detection"] = {
                "frames": self.frames, "visible_frames": self.visible, "correct": self.correct,
                "correct_rate": self.correct / self.visible if self.visible else None,
                "detections": self.detections,
                "average_score": self.score_sum / self.detections if self.detections else None,
                "mean_iou_correct": self.iou_sum / self.correct if self.correct else None,
                "false_positives": self.false_pos,
                "false_positives_per_1000_frames": 1000.0 * self.false_pos / self.frames}
        return d


@dataclass(slots=True)
class Evaluator:
    """Accumulates one method's errors (e.g. ``"thermal/geometric"``). Segments are free strings.

    :param iou_correct: IoU with the truth box for a detection to count as correct (paper: 0.5).
    """

    iou_correct: float = 0.5
    _all: _SegmentStats = field(default_factory=_SegmentStats)
    _segments: dict[str, _SegmentStats] = field(default_factory=dict)
    _stage_s: dict[str, list[float]] = field(default_factory=dict)

    def _targets(self, segments: tuple[str, ...]) -> list[_SegmentStats]:
        return [self._all] + [self._segments.setdefault(s, _SegmentStats()) for s in segments]

    def add_position(self, estimate_world_m: np.ndarray, truth_world_m: np.ndarray, *,
                     R_cam_world: np.ndarray | None = None, segments: tuple[str, ...] = ()) -> None:
        """One position estimate against the truth at its time (both ``(3,)`` world, m).

        :param R_cam_world: ``(3, 3)`` rotation world -> camera optical axes, for the camera-axis
            errors; None skips them.
        """
        e = np.asarray(estimate_world_m, np.float64).reshape(3)
        t = np.asarray(truth_world_m, np.float64).reshape(3)
        for s in self._targets(segments):
            s.world.add(e - t, t)
            if R_cam_world is not None:
                R = np.asarray(R_cam_world, np.float64)
                s.camera.add(R @ (e - t), R @ t)

    def add_velocity(self, estimate_m_s: np.ndarray, truth_m_s: np.ndarray, *, segments: tuple[str, ...] = ()) -> None:
        """One velocity estimate against the truth (``(3,)`` world, m/s)."""
        d = np.asarray(estimate_m_s, np.float64).reshape(3) - np.asarray(truth_m_s, np.float64).reshape(3)
        for s in self._targets(segments):
            s.vel_n += 1
            s.vel_abs += np.abs(d)
            s.vel_sq += float(d @ d)

    def add_detection(self, box_xyxy_px: np.ndarray | None, score: float, truth_xyxy_px: np.ndarray | None, *,
                      segments: tuple[str, ...] = ()) -> bool:
        """One frame's detection (None = no box) against the truth box (None = drone not visible).

        A box is correct when IoU >= ``iou_correct``; a box that is not correct is a false positive.
        :returns: whether the frame counts as correct.
        """
        iou = 0.0
        if box_xyxy_px is not None and truth_xyxy_px is not None:
            iou = float(box_iou_xyxy(box_xyxy_px, truth_xyxy_px)[0, 0])
        correct = iou >= self.iou_correct and box_xyxy_px is not None and truth_xyxy_px is not None
        for s in self._targets(segments):
            s.frames += 1
            s.visible += truth_xyxy_px is not None
            if box_xyxy_px is not None:
                s.detections += 1
                s.score_sum += float(score)
                if correct:
                    s.correct += 1
                    s.iou_sum += iou
                else:
                    s.false_pos += 1
        return correct

    def add_stage_time(self, stage: str, seconds: float) -> None:
        """Processing time of one call of a stage (measured by the caller), for fps per stage."""
        st = self._stage_s.setdefault(stage, [0.0, 0.0])
        st[0] += 1
        st[1] += float(seconds)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict for ``report.json``."""
        d = self._all.to_dict()
        d["segments"] = {k: v.to_dict() for k, v in sorted(self._segments.items())}
        d["stages"] = {k: {"calls": int(n), "mean_ms": 1000.0 * t / n, "fps": n / t if t > 0 else None}
                       for k, (n, t) in sorted(self._stage_s.items())}
        return d
