"""Single-target constant-velocity Kalman box tracker (filterpy), SORT-style, dt-aware.

State ``x = [cx, cy, w, h, vcx, vcy, vw, vh]`` (px and px/s, box centre and size); measurement
``z = [cx, cy, w, h]`` px. Each :meth:`BoxTracker.step` predicts over ``dt_s``, gates the
detections (Mahalanobis chi-square on the innovation, or IoU with the predicted box), updates
with the closest gated one, and manages the track's life: a track is born from a detection,
confirmed after ``birth_hits`` matched frames, coasts on the prediction through misses and dies
after ``max_misses`` consecutive ones. Used for the thermal detector and to choose among RGB
candidates. Ids live on the instance.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from uav_replay.geometry import box_iou_xyxy

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

_DIM_X = 8
_DIM_Z = 4


@dataclass(frozen=True, slots=True)
class TrackerParams:
    """Tuning of :class:`BoxTracker`.

    :param accel_std_px_s2: white-acceleration noise of the box centre (px/s^2).
    :param size_accel_std_px_s2: white-acceleration noise of the box size (px/s^2).
    :param meas_std_px: detection noise of the centre (px); size noise is ``2 x`` this.
    :param init_vel_std_px_s: initial velocity uncertainty of a new track (px/s).
    :param gate_prob: chi-square gate probability (4 dof) on the Mahalanobis distance.
    :param iou_gate: a detection with at least this IoU with the predicted box is also in the gate
        (0 disables the IoU gate).
    :param birth_hits: matched frames (the birth frame included) before the track is confirmed.
    :param max_misses: consecutive frames without a gated detection before a confirmed track dies;
        a tentative track dies at its first miss.
    :param min_score: detections scoring below this are ignored.
    :param score_weight: association cost is ``d2 - score_weight * 2 ln(score)``: among gated
        detections a confident one is preferred over a slightly closer weak one.
    """

    accel_std_px_s2: float = 400.0
    size_accel_std_px_s2: float = 100.0
    meas_std_px: float = 2.0
    init_vel_std_px_s: float = 300.0
    gate_prob: float = 0.999
    iou_gate: float = 0.1
    birth_hits: int = 2
    max_misses: int = 5
    min_score: float = 0.0
    score_weight: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gate_prob < 1.0 or self.birth_hits < 1 or self.max_misses < 0:
            raise ValueError(f"expected 0 < gate_prob < 1, birth_hits >= 1, max_misses >= 0, found "
                             f"{self.gate_prob}, {self.birth_hits}, {self.max_misses}")


@dataclass(frozen=True, slots=True)
class TrackerInput:
    """One frame's detections.

    :param dt_s: time since the previous step (s, >= 0; the first step's value is ignored).
    :param boxes_xyxy_px: ``(N, 4)`` ``[x1, y1, x2, y2]`` px; ``N`` may be 0.
    :param scores: ``(N,)`` confidences.
    """

    dt_s: float
    boxes_xyxy_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, slots=True)
class TrackerOutput:
    """What :meth:`BoxTracker.step` did.

    :param box_xyxy_px: ``(4,)`` the confirmed track's box after the update (the prediction while
        coasting), or None when there is no confirmed track.
    :param predicted_box_xyxy_px: ``(4,)`` prediction of the track that existed before this step,
        or None.
    :param chosen_index: index of the detection used for the update (or the birth), -1 if none.
    :param mahalanobis_d2: ``(N,)`` squared Mahalanobis distance of each detection (inf when no
        track existed).
    :param iou: ``(N,)`` IoU of each detection with the predicted box (0 without a track).
    :param x_prior / P_prior: ``(8,)`` / ``(8, 8)`` state and covariance after predict (None
        without a track before this step).
    :param x_post / P_post: after the update (or birth); None when no track exists after the step.
    """

    track_id: int | None
    box_xyxy_px: np.ndarray | None
    predicted_box_xyxy_px: np.ndarray | None
    chosen_index: int
    mahalanobis_d2: np.ndarray
    iou: np.ndarray
    x_prior: np.ndarray | None = field(repr=False)
    P_prior: np.ndarray | None = field(repr=False)
    x_post: np.ndarray | None = field(repr=False)
    P_post: np.ndarray | None = field(repr=False)
    confirmed: bool
    coasting: bool
    hits: int
    misses: int
    born: bool
    died: bool


def box_to_z(box_xyxy_px: np.ndarray) -> np.ndarray:
    """``[x1, y1, x2, y2]`` -> ``[cx, cy, w, h]`` (px)."""
    b = np.asarray(box_xyxy_px, np.float64).reshape(-1, 4)
    return np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], 1)


def z_to_box(z: np.ndarray) -> np.ndarray:
    """``[cx, cy, w, h, ...]`` -> ``(4,)`` ``[x1, y1, x2, y2]`` px (size floored at 1 px)."""
    cx, cy = float(z[0]), float(z[1])
    w, h = max(float(z[2]), 1.0), max(float(z[3]), 1.0)
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2])


@lru_cache(maxsize=8)
def _chi2_gate(prob: float, dof: int) -> float:
    """Squared Mahalanobis distance that holds ``prob`` of true measurements (chi-square quantile)."""
    from scipy.stats import chi2

    return float(chi2.ppf(prob, dof))


class BoxTracker:
    """Single-target box tracker. Call :meth:`step` once per frame, even with no detections."""

    def __init__(self, params: TrackerParams = TrackerParams()) -> None:
        self.params = params
        self._next_id = 1
        self._kf: KalmanFilter | None = None
        self._id: int | None = None
        self._hits = 0
        self._misses = 0
        H = np.zeros((_DIM_Z, _DIM_X))
        H[:, :4] = np.eye(4)
        self._H = H
        s = params.meas_std_px
        self._R = np.diag([s * s, s * s, 4 * s * s, 4 * s * s])

    @property
    def has_track(self) -> bool:
        return self._kf is not None

    def _F_Q(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        F = np.eye(_DIM_X)
        F[:4, 4:] = np.eye(4) * dt
        p = self.params
        q = np.array([p.accel_std_px_s2] * 2 + [p.size_accel_std_px_s2] * 2) ** 2
        Q = np.zeros((_DIM_X, _DIM_X))
        idx = np.arange(4)
        Q[idx, idx] = q * dt ** 4 / 4
        Q[idx, idx + 4] = Q[idx + 4, idx] = q * dt ** 3 / 2
        Q[idx + 4, idx + 4] = q * dt ** 2
        return F, Q

    def _birth(self, z: np.ndarray) -> None:
        from filterpy.kalman import KalmanFilter  # here, not at import: filterpy pulls in scipy.stats (~0.6 s)

        kf = KalmanFilter(dim_x=_DIM_X, dim_z=_DIM_Z)
        kf.H = self._H.copy()
        kf.R = self._R.copy()
        kf.x = np.concatenate([z, np.zeros(4)]).reshape(_DIM_X, 1)
        v = self.params.init_vel_std_px_s ** 2
        kf.P = np.diag(np.concatenate([np.diag(self._R), [v, v, v / 4, v / 4]]))
        self._kf = kf
        self._id = self._next_id
        self._next_id += 1
        self._hits, self._misses = 1, 0

    def predict_box_xyxy_px(self, dt_s: float) -> np.ndarray | None:
        """Where the track will be after ``dt_s`` (s), without changing it; None without a track.

        Use it to place a detector's search window before calling :meth:`step`.
        """
        if self._kf is None:
            return None
        F, _ = self._F_Q(float(dt_s))
        return z_to_box(F @ self._kf.x.reshape(-1))

    def predict_only(self, dt_s: float) -> TrackerOutput:
        """A step without detections: the track coasts on its prediction (or dies)."""
        return self.step(TrackerInput(dt_s))

    def step(self, inp: TrackerInput) -> TrackerOutput:
        """Predict over ``inp.dt_s``, gate and associate ``inp``'s detections, update the track."""
        p = self.params
        boxes = np.asarray(inp.boxes_xyxy_px, np.float64).reshape(-1, 4)
        scores = np.asarray(inp.scores, np.float64).reshape(-1)
        if len(scores) != len(boxes):
            raise ValueError(f"expected one score per box, found {len(boxes)} boxes and {len(scores)} scores")
        if inp.dt_s < 0 or not np.isfinite(inp.dt_s):
            raise ValueError(f"expected dt_s >= 0, found {inp.dt_s}")
        n = len(boxes)
        usable = scores >= p.min_score
        zs = box_to_z(boxes)
        d2 = np.full(n, np.inf)
        ious = np.zeros(n)
        x_prior = P_prior = pred_box = None
        chosen, born, died = -1, False, False
        kf = self._kf
        if kf is not None:
            kf.F, kf.Q = self._F_Q(float(inp.dt_s))
            kf.predict()
            kf.x[2:4] = np.maximum(kf.x[2:4], 1.0)
            x_prior, P_prior = kf.x.reshape(-1).copy(), kf.P.copy()
            pred_box = z_to_box(x_prior)
            if n:
                S = self._H @ kf.P @ self._H.T + self._R
                innov = zs - (self._H @ kf.x).reshape(1, -1)
                d2 = np.einsum("ni,ij,nj->n", innov, np.linalg.inv(S), innov)
                ious = box_iou_xyxy(pred_box, boxes)[0]
            gated = usable & ((d2 <= _chi2_gate(p.gate_prob, _DIM_Z)) | ((ious >= p.iou_gate) if p.iou_gate > 0 else False))
            if np.any(gated):
                cost = d2 - p.score_weight * 2.0 * np.log(np.clip(scores, 1e-3, None))
                chosen = int(np.flatnonzero(gated)[np.argmin(cost[gated])])
                kf.update(zs[chosen].reshape(-1, 1))
                kf.x[2:4] = np.maximum(kf.x[2:4], 1.0)
                self._hits += 1
                self._misses = 0
            else:
                self._misses += 1
                confirmed_before = self._hits >= p.birth_hits
                if not confirmed_before or self._misses > p.max_misses:
                    self._kf, self._id, died = None, None, True
        if self._kf is None and np.any(usable):
            chosen = int(np.flatnonzero(usable)[np.argmax(scores[usable])])
            self._birth(zs[chosen])
            born = True
        kf = self._kf
        confirmed = kf is not None and self._hits >= p.birth_hits
        coasting = kf is not None and self._misses > 0
        x_post = kf.x.reshape(-1).copy() if kf is not None else None
        return TrackerOutput(
            track_id=self._id, box_xyxy_px=z_to_box(x_post) if confirmed else None,
            predicted_box_xyxy_px=pred_box, chosen_index=chosen, mahalanobis_d2=d2, iou=ious,
            x_prior=x_prior, P_prior=P_prior, x_post=x_post,
            P_post=kf.P.copy() if kf is not None else None, confirmed=confirmed,
            coasting=coasting, hits=self._hits if kf is not None else 0,
            misses=self._misses if kf is not None else 0, born=born, died=died)
