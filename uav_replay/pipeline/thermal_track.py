"""The thermal detector and its tracker on a stream of frames: search window, fallback, background.

One :meth:`ThermalTracker.step` per frame does what ``run`` does for the thermal camera: search
in a window around the track's prediction (:func:`roi_around_box`), the whole frame when the
window holds nothing, step the :class:`BoxTracker`, then let the :class:`ThermalBackground` learn
the frame outside the confirmed track. It needs no recording, so clips of real video (the
Svanström clips, ``benchmarks/bench_thermal_heldout.py``) and tests run the same loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_replay.pipeline.thermal import (BackgroundParams, ThermalBackground, ThermalParams, ThermalResult,
                                         detect_thermal, roi_around_box)
from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerOutput, TrackerParams


@dataclass(frozen=True, slots=True)
class ThermalTrackStep:
    """One frame: the detector's result and the tracker's output (``track.box_xyxy_px`` is the box)."""

    detection: ThermalResult
    track: TrackerOutput


class ThermalTracker:
    """Detector + tracker + background model for one camera. Call :meth:`step` once per frame.

    :param params: detector tuning. :param tracker: tracker tuning (the runner's thermal default).
    :param background: background model tuning, or None for no background rejection.
    """

    def __init__(self, *, params: ThermalParams = ThermalParams(),
                 tracker: TrackerParams = TrackerParams(birth_hits=2, max_misses=5),
                 background: BackgroundParams | None = BackgroundParams()) -> None:
        self.params = params
        self.tracker = BoxTracker(tracker)
        self._bg_params = background
        self.background: ThermalBackground | None = None
        self._first = True

    def step(self, image_u8: np.ndarray, *, dt_s: float) -> ThermalTrackStep:
        """:param image_u8: ``(H, W)`` uint8 frame. :param dt_s: time since the previous frame (s)."""
        img = np.asarray(image_u8)
        if img.ndim == 3:
            img = img[..., 0]
        if self._bg_params is not None and (self.background is None or self.background.shape_px != img.shape):
            self.background = ThermalBackground(img.shape, params=self._bg_params)
        predicted = self.tracker.predict_box_xyxy_px(dt_s) if self.tracker.has_track else None
        roi = roi_around_box(predicted, img.shape) if predicted is not None else None
        det = detect_thermal(img, params=self.params, roi_xyxy=roi, background=self.background)
        if roi is not None and det.box_xyxy_px is None:  # lost in the window: search everything
            det = detect_thermal(img, params=self.params, background=self.background)
        out = self.tracker.step(TrackerInput(dt_s, det.boxes_xyxy_px, det.scores))
        if self.background is not None:  # never learn the confirmed track (a hovering drone stays foreground)
            keep = [b for b in (out.box_xyxy_px, out.predicted_box_xyxy_px if out.confirmed else None) if b is not None]
            self.background.observe(img, dt_s=0.0 if self._first else dt_s,
                                    exclude_xyxy_px=np.asarray(keep, float).reshape(-1, 4), fit=det.background_fit)
        self._first = False
        return ThermalTrackStep(det, out)
