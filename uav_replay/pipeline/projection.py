"""The drone's VICON pose projected into a camera: the box a detector should draw around it.

One implementation for every user: ``train``'s labels (:mod:`uav_replay.app.labels`), the run's
evaluation when a recording carries no ``/truth/*/boxes`` (every real one), and ``check
--motion``'s test that a track follows the drone. A hull of points around the airframe (drone
frame ``phantom``: x forward, y left, z up, origin at the body centre, the VICON object origin)
is moved into the camera's optical frame, projected through the recorded intrinsics (and
distortion), and the bounding box of the projection, clipped to the image, is the box.

Two hulls, because the two cameras see different things:

* :class:`DroneSizeModel` - the whole airframe (rotor-disc rims and skid ends): what an RGB box
  bounds, and what the simulator's RGB truth box is.
* :class:`PartsHull` - only the parts named (default :data:`WARM_PARTS`: body, arms, motors,
  gimbal, what a FLIR sees above ambient; rotors and landing gear sit near ambient). A simulated
  recording names its warm parts in its truth metadata (``thermal.warm_parts``): the hull then
  bounds what its thermal truth box bounds. The part geometry is the simulator's Phantom 4 Pro
  (``sim/drone.py``), restated here because ``pipeline`` may not import ``sim``.

Pure maths: numpy and OpenCV's ``projectPoints``; boxes ``[x1, y1, x2, y2]`` px, lengths m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from uav_replay.geometry import transform_points

@dataclass(frozen=True, slots=True)
class DroneSizeModel:
    """The airframe's hull, in the drone frame (``phantom``: x forward, y left, z up, origin at
    the body centre, the VICON object origin). Defaults: a DJI Phantom 4 Pro.

    The hull points are the rim of the four rotor discs (motors on the diagonals, at
    ``top_z_m``) and the four skid ends (at ``bottom_z_m``); the label is the bounding box of
    their projection. (A plain 8-corner box around the rotors would overstate the width by up
    to 40 % when the drone is yawed 45 deg.)

    :param diagonal_m: motor-to-motor diagonal (0.35 m).
    :param rotor_radius_m: propeller disc radius (9.4 in props: 0.12 m).
    :param top_z_m / bottom_z_m: rotor-disc plane and skid bottom (height 0.188 m).
    :param gear_half_length_m / gear_half_width_m: skid ends at ``(+-length, +-width)``.
    """

    diagonal_m: float = 0.35
    rotor_radius_m: float = 0.12
    top_z_m: float = 0.052
    bottom_z_m: float = -0.136
    gear_half_length_m: float = 0.11
    gear_half_width_m: float = 0.105

    def corners_m(self) -> np.ndarray:
        """``(68, 3)`` hull points in the drone frame, m (4 x 16 rotor-rim points + 4 skid ends)."""
        m = self.diagonal_m / (2 * np.sqrt(2.0))
        a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        rim = np.stack([np.cos(a), np.sin(a)], axis=1) * self.rotor_radius_m
        pts = [np.column_stack([rim + [sx * m, sy * m], np.full(16, self.top_z_m)])
               for sx in (-1, 1) for sy in (-1, 1)]
        gear = [[sx * self.gear_half_length_m, sy * self.gear_half_width_m, self.bottom_z_m]
                for sx in (-1, 1) for sy in (-1, 1)]
        return np.concatenate(pts + [np.asarray(gear, np.float64)])

    @property
    def height_m(self) -> float:
        return self.top_z_m - self.bottom_z_m

    @staticmethod
    def from_truth(drone: dict[str, Any]) -> "DroneSizeModel":
        """From the ``drone`` section of a simulated recording's truth metadata.

        Uses ``diagonal_m``, ``length_m`` (overall, rotors included: sets the rotor radius),
        ``height_m`` (keeps the rotor plane, moves the skids) and, when present,
        ``top_z_m`` / ``bottom_z_m``; anything missing keeps the Phantom default.
        """
        d = DroneSizeModel()
        diag = float(drone.get("diagonal_m", d.diagonal_m))
        m = diag / (2 * np.sqrt(2.0))
        radius = float(drone["length_m"]) / 2 - m if "length_m" in drone else d.rotor_radius_m
        top = float(drone.get("top_z_m", d.top_z_m))
        bottom = float(drone.get("bottom_z_m", top - float(drone.get("height_m", d.height_m))))
        return DroneSizeModel(diag, max(radius, 0.0), top, bottom, d.gear_half_length_m, d.gear_half_width_m)




def project_drone_box(K: np.ndarray, d: np.ndarray, T_cam_drone: np.ndarray, size: Hull,
                      image_wh: tuple[int, int]) -> tuple[np.ndarray | None, float]:
    """Project the hull; returns ``(clipped box (4,) or None, visible fraction in [0, 1])``.

    None (and 0): the drone is outside the image, or part of the hull is behind or within 5 cm
    of the camera. The visible fraction is the clipped box's area over the unclipped one's.

    :param K: ``(3, 3)`` intrinsics; :param d: distortion (plumb_bob) or empty.
    :param T_cam_drone: ``4x4`` drone pose in the camera's optical frame.
    """
    import cv2

    pts = transform_points(T_cam_drone, size.corners_m())
    if np.any(pts[:, 2] <= 0.05):
        return None, 0.0
    dist = np.asarray(d, np.float64).reshape(-1)
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.asarray(K, np.float64),
                              dist if dist.size else None)
    uv = uv.reshape(-1, 2)
    box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    w, h = image_wh
    clipped = np.array([max(box[0], 0), max(box[1], 0), min(box[2], w), min(box[3], h)])
    area = (box[2] - box[0]) * (box[3] - box[1])
    if clipped[2] <= clipped[0] or clipped[3] <= clipped[1] or area <= 0:
        return None, 0.0
    return clipped, float((clipped[2] - clipped[0]) * (clipped[3] - clipped[1]) / area)




class Hull(Protocol):
    """Anything with hull points in the drone frame: :class:`DroneSizeModel`, :class:`PartsHull`."""

    def corners_m(self) -> np.ndarray:
        """``(N, 3)`` float64 points in the drone frame, m."""


# The Phantom's parts as the simulator builds them (sim/drone.py phantom_mesh), m.
_DIAGONAL_M = 0.35
_BODY_HALF_M = (0.125, 0.09, 0.05)
_MOTOR_RADIUS_M, _MOTOR_Z_M = 0.018, (-0.01, 0.035)
_ROTOR_RADIUS_M, _ROTOR_Z_M = 0.12, 0.052
_ARM_X_M, _ARM_HALF_Y_M, _ARM_Z_M = (0.04, 0.175), 0.011, (-0.004, 0.014)
_GEAR_HALF_M, _GEAR_Z_M = (0.11, 0.112), -0.136
_GIMBAL_CENTRE_M, _GIMBAL_HALF_M = (0.085, 0.0, -0.06), (0.025, 0.022, 0.025)
PARTS = ("body", "arm", "motor", "rotor", "gear", "gimbal")
# What a FLIR sees above ambient on a flying Phantom (the simulator's default thermal truth box).
WARM_PARTS = ("body", "arm", "motor", "gimbal")


def _ring(radius_m: float, n: int) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([np.cos(a), np.sin(a)], axis=1) * radius_m


def _part_points(part: str) -> np.ndarray:
    """``(N, 3)`` points bounding one part of the Phantom, drone frame, m."""
    m = _DIAGONAL_M / (2 * np.sqrt(2.0))
    motors = [(sx * m, sy * m) for sx in (-1, 1) for sy in (-1, 1)]
    if part == "body":
        lon = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        lat = np.linspace(-np.pi / 2, np.pi / 2, 9)
        la, lo = np.meshgrid(lat, lon)
        a, b, c = _BODY_HALF_M
        return np.column_stack([(a * np.cos(la) * np.cos(lo)).ravel(), (b * np.cos(la) * np.sin(lo)).ravel(),
                                (c * np.sin(la)).ravel()])
    if part in ("motor", "rotor"):
        ring = _ring(_MOTOR_RADIUS_M, 8) if part == "motor" else _ring(_ROTOR_RADIUS_M, 16)
        zs = _MOTOR_Z_M if part == "motor" else (_ROTOR_Z_M,)
        return np.concatenate([np.column_stack([ring + c, np.full(len(ring), z)]) for c in motors for z in zs])
    if part == "arm":
        pts = []
        for k in range(4):
            yaw = np.pi / 4 + k * np.pi / 2
            R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
            for x in _ARM_X_M:
                for y in (-_ARM_HALF_Y_M, _ARM_HALF_Y_M):
                    pts += [[*(R @ [x, y]), z] for z in _ARM_Z_M]
        return np.asarray(pts, np.float64)
    if part == "gear":
        return np.array([[sx * _GEAR_HALF_M[0], sy * _GEAR_HALF_M[1], _GEAR_Z_M] for sx in (-1, 1) for sy in (-1, 1)])
    if part == "gimbal":
        c, h = np.asarray(_GIMBAL_CENTRE_M), np.asarray(_GIMBAL_HALF_M)
        return np.array([c + h * [sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    raise ValueError(f"expected a part in {', '.join(PARTS)}, found {part!r}")


@dataclass(frozen=True, slots=True)
class PartsHull:
    """The hull of some parts of the Phantom (see the module docstring): the thermal truth box.

    :param parts: names from :data:`PARTS`; default :data:`WARM_PARTS`.
    """

    parts: tuple[str, ...] = WARM_PARTS

    def __post_init__(self) -> None:
        bad = [p for p in self.parts if p not in PARTS]
        if bad or not self.parts:
            raise ValueError(f"expected parts among {', '.join(PARTS)}, found {list(self.parts)}")

    def corners_m(self) -> np.ndarray:
        """``(N, 3)`` hull points in the drone frame, m."""
        return np.concatenate([_part_points(p) for p in self.parts])

    @staticmethod
    def from_truth(thermal: dict[str, Any]) -> "PartsHull":
        """From the ``thermal`` section of a simulated recording's truth metadata (``warm_parts``);
        the default warm parts when it names none of :data:`PARTS`."""
        parts = tuple(p for p in thermal.get("warm_parts", ()) if p in PARTS)
        return PartsHull(parts) if parts else PartsHull()


def truth_hulls(truth: dict[str, Any] | None) -> dict[str, Hull]:
    """The hull each camera's truth box bounds: ``{"rgb": airframe, "thermal": warm parts}``.

    :param truth: a simulated recording's truth metadata (its ``drone`` and ``thermal`` sections),
        or None (a real recording): the Phantom 4 Pro defaults.
    """
    truth = truth or {}
    rgb = DroneSizeModel.from_truth(truth["drone"]) if "drone" in truth else DroneSizeModel()
    thermal = PartsHull.from_truth(truth["thermal"]) if "thermal" in truth else PartsHull()
    return {"rgb": rgb, "thermal": thermal}
