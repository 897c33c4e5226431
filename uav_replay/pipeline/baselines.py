"""Baseline detectors for the same tables: MOG2 background subtraction and the paper's KCF.

Both return :class:`BaselineResult` (a box or None, with a score), the shape every detector's
output takes in :class:`uav_replay.pipeline.evaluate.Evaluator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uav_replay.errors import PipelineError


@dataclass(frozen=True, slots=True)
class BaselineResult:
    """:param box_xyxy_px: ``(4,)`` ``[x1, y1, x2, y2]`` px or None. :param score: in [0, 1]."""

    box_xyxy_px: np.ndarray | None
    score: float


@dataclass(frozen=True, slots=True)
class Mog2Params:
    """:param history / var_threshold: cv2 MOG2 settings. :param min_area_px: smallest blob kept.
    :param opening_px: opening kernel against speckle (0 = none)."""

    history: int = 200
    var_threshold: float = 16.0
    min_area_px: int = 12
    opening_px: int = 3


class Mog2Detector:
    """Background subtraction (cv2 MOG2) -> largest foreground blob's box. Call once per frame."""

    def __init__(self, params: Mog2Params = Mog2Params()) -> None:
        self.params = params
        self._mog = cv2.createBackgroundSubtractorMOG2(history=params.history, varThreshold=params.var_threshold,
                                                       detectShadows=False)
        self._k = (cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (params.opening_px, params.opening_px))
                   if params.opening_px > 1 else None)

    def step(self, image: np.ndarray) -> BaselineResult:
        """:param image: ``(H, W)`` or ``(H, W, 3)`` uint8 frame."""
        fg = self._mog.apply(np.asarray(image))
        if self._k is not None:
            fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, self._k)
        n, _, stats, _ = cv2.connectedComponentsWithStats((fg > 0).view(np.uint8), connectivity=8)
        if n <= 1:
            return BaselineResult(None, 0.0)
        areas = stats[1:, cv2.CC_STAT_AREA]
        i = int(np.argmax(areas))
        if areas[i] < self.params.min_area_px:
            return BaselineResult(None, 0.0)
        x, y, w, h = (int(v) for v in stats[1 + i, :4])
        return BaselineResult(np.array([x, y, x + w, y + h], np.float64), float(areas[i] / (w * h)))


class KcfTracker:
    """The paper's KCF tracker (opencv-contrib), initialised from one box; then ``step`` per frame."""

    def __init__(self) -> None:
        create = getattr(cv2, "TrackerKCF_create", None) or getattr(getattr(cv2, "legacy", None), "TrackerKCF_create", None)
        if create is None:
            raise PipelineError("expected OpenCV with the contrib trackers (cv2.TrackerKCF_create), found none: "
                                "install opencv-contrib-python-headless")
        self._create = create
        self._tracker = None

    def init(self, image: np.ndarray, box_xyxy_px: np.ndarray) -> None:
        """Start tracking ``box_xyxy_px`` (``(4,)`` px) in ``image``."""
        b = np.asarray(box_xyxy_px, np.float64).reshape(4)
        x, y = int(round(b[0])), int(round(b[1]))
        w, h = max(int(round(b[2] - b[0])), 2), max(int(round(b[3] - b[1])), 2)
        self._tracker = self._create()
        self._tracker.init(np.asarray(image), (x, y, w, h))

    @property
    def initialised(self) -> bool:
        return self._tracker is not None

    def step(self, image: np.ndarray) -> BaselineResult:
        """Track into the next frame; a lost target gives no box (and stays lost until :meth:`init`)."""
        if self._tracker is None:
            return BaselineResult(None, 0.0)
        ok, (x, y, w, h) = self._tracker.update(np.asarray(image))
        if not ok:
            self._tracker = None
            return BaselineResult(None, 0.0)
        return BaselineResult(np.array([x, y, x + w, y + h], np.float64), 1.0)
