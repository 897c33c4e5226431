"""Every Rerun entity path and timeline name, in one place.

The tree follows the frame tree (DESIGN.md section 6): ``world`` (VICON, z up) -> ``world/rig``
-> ``world/rig/{iphone,flir,hokuyo}``. The blueprint is built from these same constants.

An A/B review logs a second setting's results (``variant``, e.g. ``B_thermal.min_contrast-12``)
beside A's: its boxes under the same camera image (``.../image/<variant>/detection``, so they are
drawn over A's image), its estimates under ``world/estimate/<variant>/``, its errors and latencies
under ``metrics/error/<variant>/`` and ``metrics/latency/<variant>/`` (so A's plots show both
series). A's paths are the same with or without a comparison.
"""

from __future__ import annotations

TIMELINE_TIME = "time"  # common (host) clock, timestamp
TIMELINE_RGB_FRAME = "rgb_frame"
TIMELINE_THERMAL_FRAME = "thermal_frame"

WORLD = "world"
RIG = "world/rig"
VICON_DRONE = "world/vicon/phantom"
VICON_TRAJECTORY = "world/vicon/trajectory"
ESTIMATE = "world/estimate"
SCENE = "world/scene"
LOG = "log"

CAMERAS = {"rgb": "iphone", "thermal": "flir"}


def camera_path(modality: str) -> str:
    """``world/rig/iphone`` for ``"rgb"``, ``world/rig/flir`` for ``"thermal"``."""
    return f"{RIG}/{CAMERAS[modality]}"


def image_path(modality: str) -> str:
    return f"{camera_path(modality)}/image"


def _v(variant: str | None) -> str:
    return "" if variant is None else f"{variant}/"


def boxes_path(modality: str, kind: str, variant: str | None = None) -> str:
    """Boxes drawn on a camera image; ``kind`` in candidates / detection / track / truth."""
    return f"{camera_path(modality)}/image/{_v(variant)}{kind}"


def mask_path(variant: str | None = None) -> str:
    return f"{camera_path('thermal')}/image/{_v(variant)}mask"


LIDAR = f"{RIG}/hokuyo"
LIDAR_SCAN = f"{LIDAR}/scan"
LIDAR_CLUSTERS = f"{LIDAR}/clusters"


def estimate_path(source: str, variant: str | None = None) -> str:
    """Current estimate point of ``rgb`` / ``thermal`` / ``fused``."""
    return f"{ESTIMATE}/{_v(variant)}{source}"


def estimate_trajectory_path(source: str, variant: str | None = None) -> str:
    return f"{ESTIMATE}/{_v(variant)}{source}/trajectory"


METRICS_ERROR = "metrics/error"
METRICS_LATENCY = "metrics/latency"


def error_path(source: str, axis: str, variant: str | None = None) -> str:
    return f"{METRICS_ERROR}/{_v(variant)}{source}/{axis}"


METRIC_ISO = "metrics/iso"
METRIC_MODALITY = "metrics/modality"


def modality_path(variant: str | None = None) -> str:
    """0 = RGB in charge, 1 = thermal; a variant's under A's."""
    return METRIC_MODALITY if variant is None else f"{METRIC_MODALITY}/{variant}"


def latency_path(stage: str, variant: str | None = None) -> str:
    return f"{METRICS_LATENCY}/{_v(variant)}{stage}"


# The crop verifier's probability that the track's chosen detection is a drone (runs with a verifier).
METRICS_VERIFIER = "metrics/verifier"


def verifier_path(camera: str, variant: str | None = None) -> str:
    return f"{METRICS_VERIFIER}/{_v(variant)}{camera}"


# An A/B review's disagreements: one TextLog line per frame that differs, and a scalar lane
# (1 at each such frame, per kind) to step from one to the next on the time panel.
COMPARE_LOG = "compare/disagreements"


def disagreement_lane_path(kind: str) -> str:
    return f"compare/lane/{kind}"


# Box class ids (AnnotationContext) so detections, tracks and truth get distinct colours/labels.
CLASS_CANDIDATE = 0
CLASS_DETECTION = 1
CLASS_TRACK = 2
CLASS_TRUTH = 3
# A comparison's (B's) boxes, drawn over A's image in colours of their own.
CLASS_B_CANDIDATE = 4
CLASS_B_DETECTION = 5
CLASS_B_TRACK = 6
B_CLASSES = {"candidates": CLASS_B_CANDIDATE, "detection": CLASS_B_DETECTION, "track": CLASS_B_TRACK}
