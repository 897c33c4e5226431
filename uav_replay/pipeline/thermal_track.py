"""The thermal detector and its tracker on a stream of frames: search window, fallback, background.

One :meth:`ThermalTracker.step` per frame does what ``run`` does for the thermal camera: search
in a window around the track's prediction (:func:`roi_around_box`), the whole frame when the
window holds nothing, step the :class:`BoxTracker`, then let the :class:`ThermalBackground` learn
the frame outside the confirmed track. It needs no recording, so clips of real video (the
Svanström clips, ``benchmarks/bench_thermal_heldout.py``) and tests run the same loop.

Warm fixtures (:class:`FixtureCue`). A lamp, radiator or window hotter than the drone passes every
single-frame test, and once the track holds it the background model never learns it (it never
learns under the confirmed track, so that a hovering drone stays foreground). The cue that
separates them is persistence *with* the lack of a hot core: a track that has not moved since its
birth for ``still_s`` and whose blob is a uniform plate (median ``core`` under ``max_core``: a
drone's motors make a hot core on a cooler body, about 0.5 on the real clips, 0.47 in the
simulator) is a fixture. Its box becomes a fixture zone for the rest of the stream: detections
matching it (IoU >= ``zone_iou``) are withheld from the tracker, so the track dies and the next
birth can be the drone, and the background learns under it. Why not the other cues: motion alone
would take a drone standing still before take-off (or hovering from the first frame) for a
fixture; agreement with the lidar or the RGB track needs those streams, which the thermal stage
alone (clips, night flights with the lidar out of plane) does not have. A drone flying in front of
the fixture changes the blob's box (IoU under ``zone_iou``) and is not withheld.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal import (BackgroundParams, ThermalBackground, ThermalParams, ThermalResult,
                                         detect_thermal, roi_around_box)
from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerOutput, TrackerParams
from uav_replay.pipeline.verify import CropVerifier, TrackVerifier, VerifierParams


@dataclass(frozen=True, slots=True)
class FixtureParams:
    """Tuning of :class:`FixtureCue`.

    :param still_s: a track not moving for this long since its birth can be a fixture (s).
    :param still_px: ... "not moving": its centre stayed within ``max(still_px, still_frac * size)``
        of where it was born (px; ``size`` the box's smaller side).
    :param max_core: ... and the median hot-core measure of its detections is below this.
    :param zone_iou: detections with at least this IoU with a fixture zone are withheld.
    """

    still_s: float = 1.5
    still_px: float = 3.0
    still_frac: float = 0.25
    max_core: float = 0.25
    zone_iou: float = 0.6

    def __post_init__(self) -> None:
        if not (self.still_s > 0 and self.still_px >= 0 and 0 <= self.max_core <= 1 and 0 < self.zone_iou <= 1):
            raise ValueError(f"expected still_s > 0, still_px >= 0, max_core in [0, 1], zone_iou in (0, 1], found "
                             f"{self.still_s}, {self.still_px}, {self.max_core}, {self.zone_iou}")


class FixtureCue:
    """Learns warm fixtures from the track (module docstring). Per frame: :meth:`gate_scores` on
    the detections, step the tracker with them, :meth:`update` with its output, and let the
    background learn outside :func:`track_exclusions`."""

    def __init__(self, params: FixtureParams = FixtureParams()) -> None:
        self.params = params
        self.zones: list[np.ndarray] = []  # (4,) boxes px, for the rest of the stream
        self._id: int | None = None
        self._birth_xy = np.zeros(2)
        self._age_s = 0.0
        self._moved = False
        self._cores: list[float] = []

    def withhold(self, boxes_xyxy_px: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: detections that match a fixture zone."""
        b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
        if not self.zones or not len(b):
            return np.zeros(len(b), bool)
        return box_iou_xyxy(b, np.asarray(self.zones)).max(axis=1) >= self.params.zone_iou

    def gate_scores(self, boxes_xyxy_px: np.ndarray, scores: np.ndarray) -> np.ndarray:
        """``(N,)`` scores with the withheld detections' set to -1: below any ``TrackerParams.min_score``
        >= 0, so the tracker ignores them and the detections keep their indices."""
        return np.where(self.withhold(boxes_xyxy_px), -1.0, np.asarray(scores, np.float64).reshape(-1))

    def update(self, track: TrackerOutput, detection: ThermalResult, boxes_xyxy_px: np.ndarray, *,
               dt_s: float) -> bool:
        """Account for one step; True when the track was just found to hold a fixture.

        :param boxes_xyxy_px: ``(N, 4)`` the detections the tracker was given (``track.chosen_index``
            indexes them).
        """
        p = self.params
        b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
        box_xyxy_px = b[track.chosen_index] if track.chosen_index >= 0 else None
        if track.track_id is None:
            self._id = None
            return False
        box = track.box_xyxy_px if track.box_xyxy_px is not None else box_xyxy_px  # tentative: the detection
        if box is None:
            return False
        xy = np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
        if track.track_id != self._id:
            self._id, self._birth_xy, self._age_s, self._moved, self._cores = track.track_id, xy, 0.0, False, []
        else:
            self._age_s += float(dt_s)
        size = min(box[2] - box[0], box[3] - box[1])
        if np.hypot(*(xy - self._birth_xy)) > max(p.still_px, p.still_frac * size):
            self._moved = True
        if box_xyxy_px is not None:
            acc = [c for c in detection.candidates if c.accepted and np.isfinite(c.core)]
            if acc:
                iou = box_iou_xyxy(np.asarray(box_xyxy_px, float), np.array([c.box_xyxy_px for c in acc]))[0]
                self._cores.append(float(acc[int(np.argmax(iou))].core))
        if (not self._moved and self._age_s >= p.still_s and self._cores
                and float(np.median(self._cores)) < p.max_core):
            self.zones.append(np.asarray(box, np.float64).copy())
            self._moved = True  # one zone per track
            return True
        return False


def track_exclusions(track: TrackerOutput, cue: FixtureCue | None = None) -> np.ndarray:
    """``(K, 4)`` boxes the background must not learn: the confirmed track's box and prediction,
    unless they lie on one of ``cue``'s fixture zones (then learning them is the point)."""
    keep = [b for b in (track.box_xyxy_px, track.predicted_box_xyxy_px if track.confirmed else None)
            if b is not None and (cue is None or not cue.withhold(b)[0])]
    return np.asarray(keep, np.float64).reshape(-1, 4)


@dataclass(frozen=True, slots=True)
class ThermalTrackStep:
    """One frame: the detector's result and the tracker's output (``track.box_xyxy_px`` is the box).

    :param withheld: ``(N,)`` bool, detections withheld as a known fixture (:class:`FixtureCue`)
        or gated by the verifier.
    :param fixture_found: this step found the track to hold a fixture.
    :param verified: with a verifier, whether the track's evidence says drone (None: no verifier).
    :param probabilities: ``(N,)`` the verifier's probability for each detection (empty without one).
    """

    detection: ThermalResult
    track: TrackerOutput
    withheld: np.ndarray
    fixture_found: bool
    verified: bool | None = None
    probabilities: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def box_xyxy_px(self) -> np.ndarray | None:
        """The box to report: the track's, unless the verifier has not (yet) verified the track."""
        return None if self.verified is False else self.track.box_xyxy_px


class ThermalTracker:
    """Detector + tracker + background model for one camera. Call :meth:`step` once per frame.

    :param params: detector tuning. :param tracker: tracker tuning (the runner's thermal default).
    :param background: background model tuning, or None for no background rejection.
    :param fixtures: the warm-fixture cue's tuning, or None for no cue.
    :param verifier: a thermal :class:`CropVerifier` (:mod:`uav_replay.pipeline.verify`) that gates
        the detections and the reported box, or None for none. :param verify: its tuning.
    """

    def __init__(self, *, params: ThermalParams = ThermalParams(),
                 tracker: TrackerParams = TrackerParams(birth_hits=2, max_misses=5),
                 background: BackgroundParams | None = BackgroundParams(),
                 fixtures: FixtureParams | None = FixtureParams(),
                 verifier: CropVerifier | None = None, verify: VerifierParams = VerifierParams()) -> None:
        self.params = params
        self.verifier = TrackVerifier(verifier, verify) if verifier is not None else None
        self.fixtures = FixtureCue(fixtures) if fixtures is not None else None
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
        cue = self.fixtures
        scores = cue.gate_scores(det.boxes_xyxy_px, det.scores) if cue is not None else det.scores
        prob = np.zeros(0)
        if self.verifier is not None:
            scores, prob = self.verifier.gate_scores(img, det.boxes_xyxy_px, scores)
        out = self.tracker.step(TrackerInput(dt_s, det.boxes_xyxy_px, scores))
        found = cue.update(out, det, det.boxes_xyxy_px, dt_s=dt_s) if cue is not None else False
        verified = None if self.verifier is None else self.verifier.judge(out.track_id, out.chosen_index, prob)
        if self.background is not None:  # never learn the confirmed track (a hovering drone stays foreground)
            self.background.observe(img, dt_s=0.0 if self._first else dt_s, exclude_xyxy_px=track_exclusions(out, cue),
                                    fit=det.background_fit)
        self._first = False
        return ThermalTrackStep(det, out, np.asarray(scores) < 0, found, verified, prob)
