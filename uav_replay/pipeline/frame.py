"""What one camera frame produced, stage by stage: the record that the runner (``app.runner``)
yields and that the review logger (``viz.review``), the frame dump and the tests read.

It lives here, below both, so that the Rerun code depends on data and not on the orchestrator.
Boxes are ``[x1, y1, x2, y2]`` px in the full image; positions are world frame, m; times ns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from uav_replay.pipeline.lidar import LidarResult
from uav_replay.pipeline.modality import ModalityDecision
from uav_replay.pipeline.thermal import ThermalResult
from uav_replay.pipeline.track import TrackerOutput
from uav_replay.schemas.bundle import Bundle


@dataclass(slots=True)
class CameraCalibration:
    """One camera's recorded calibration: intrinsics ``K`` (3x3, px), image size (px) and the
    camera's pose on the rig ``T_rig_cam`` (4x4, optical frame -> rig)."""

    K: np.ndarray
    width: int
    height: int
    T_rig_cam: np.ndarray


class RigCalibration(Protocol):
    """Where the rig's sensors sit, as learnt from the recording (``app.runner.Runner`` is one).

    :attr cameras: the cameras being processed, in order; the first one's frames carry the truth track.
    """

    cameras: tuple[str, ...]

    def calibration(self, camera: str) -> CameraCalibration | None:
        """The camera's calibration, None until its CameraInfo and ``/tf_static`` have been seen."""

    @property
    def T_rig_lidar(self) -> np.ndarray | None:
        """The lidar's pose on the rig (4x4), None until ``/tf_static`` has been seen."""


@dataclass(slots=True)
class LidarFrame:
    """One processed scan: points in the lidar frame and the clusters found."""

    stamp_ns: int
    points_lidar_m: np.ndarray  # (N, 3) valid returns only
    cluster_ids: np.ndarray  # (N,) int, -1 = not in a cluster
    result: LidarResult
    centres_world_m: np.ndarray  # (K, 3)


@dataclass(slots=True)
class FrameResult:
    """Everything computed for one camera frame (the unit ``run`` logs and ``frame`` dumps).

    Boxes are ``[x1, y1, x2, y2]`` px in the full image; positions are world frame, m.
    """

    camera: str
    index: int
    t_ns: int
    bundle: Bundle = field(repr=False)
    modality: ModalityDecision | None = None
    active: bool = False  # this camera's modality is the one in use
    candidates_xyxy_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    candidate_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    detection_xyxy_px: np.ndarray | None = None
    detection_score: float = 0.0
    track: TrackerOutput | None = None
    truth_xyxy_px: np.ndarray | None = None
    truth_visible: bool = False
    thermal: ThermalResult | None = field(default=None, repr=False)
    rgb: Any = field(default=None, repr=False)
    lidar: LidarFrame | None = None
    lidar_is_new: bool = False
    estimate: Any = None  # GeometricEstimate
    paper: Any = None  # PaperEstimate
    position_m: np.ndarray | None = None  # this camera's estimate (headline method)
    fused_m: np.ndarray | None = None
    truth_m: np.ndarray | None = None
    latency_ms: dict[str, float] = field(default_factory=dict)
    segments: tuple[str, ...] = ()
    # why this frame's box was not localized: "edge" (cut by the frame) or "shape ratio 0.42"
    # (not the drone's proportions, LocalizeParams.max_shape_ratio); None: localized, or no box
    not_localized: str | None = None
    # with a crop verifier (pipeline/verify.py): whether the track is verified as a drone (None:
    # no verifier), and the verifier's probability for this frame's chosen detection
    verified: bool | None = None
    verifier_probability: float | None = None
