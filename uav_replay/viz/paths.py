"""Every Rerun entity path and timeline name, in one place.

The tree follows the frame tree (DESIGN.md section 6): ``world`` (VICON, z up) -> ``world/rig``
-> ``world/rig/{iphone,flir,hokuyo}``. The blueprint is built from these same constants.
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


def boxes_path(modality: str, kind: str) -> str:
    """Boxes drawn on a camera image; ``kind`` in candidates / detection / track / truth."""
    return f"{camera_path(modality)}/image/{kind}"


def mask_path() -> str:
    return f"{camera_path('thermal')}/image/mask"


LIDAR = f"{RIG}/hokuyo"
LIDAR_SCAN = f"{LIDAR}/scan"
LIDAR_CLUSTERS = f"{LIDAR}/clusters"


def estimate_path(source: str) -> str:
    """Current estimate point of ``rgb`` / ``thermal`` / ``fused``."""
    return f"{ESTIMATE}/{source}"


def estimate_trajectory_path(source: str) -> str:
    return f"{ESTIMATE}/{source}/trajectory"


def error_path(source: str, axis: str) -> str:
    return f"metrics/error/{source}/{axis}"


METRIC_ISO = "metrics/iso"
METRIC_MODALITY = "metrics/modality"


def latency_path(stage: str) -> str:
    return f"metrics/latency/{stage}"


# Box class ids (AnnotationContext) so detections, tracks and truth get distinct colours/labels.
CLASS_CANDIDATE = 0
CLASS_DETECTION = 1
CLASS_TRACK = 2
CLASS_TRUTH = 3
