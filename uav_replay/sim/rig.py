"""The sensor rig: where it stands, how the sensors are mounted, their intrinsics.

``T_world_rig``: 1.2 m above the floor at the ``x = 0`` end of the hall, facing +x (REP 103).
The cameras are mounted with small, realistic misalignments (fractions of a degree) so that
downstream code must use the recorded extrinsics; the lidar is level, its scan plane at
``RIG_HEIGHT_M + LIDAR_UP_M`` = 1.25 m.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.spatial.transform import Rotation

from uav_replay.geometry import R_BODY_OPTICAL, intrinsics_from_fov, invert_T, make_T

RIG_POSITION_M = (0.0, 0.0, 1.2)
LIDAR_UP_M = 0.05


@dataclass(frozen=True, slots=True)
class Camera:
    """A pinhole camera on the rig.

    :param K: ``(3, 3)`` intrinsics, px.
    :param T_rig_cam: ``(4, 4)`` optical frame in the rig frame.
    """

    name: str
    frame_id: str
    width_px: int
    height_px: int
    K: np.ndarray
    T_rig_cam: np.ndarray


@dataclass(frozen=True, slots=True)
class Rig:
    """Rig pose in the world and its three sensors."""

    T_world_rig: np.ndarray
    iphone: Camera
    flir: Camera
    T_rig_hokuyo: np.ndarray

    def T_world_cam(self, cam: Camera) -> np.ndarray:
        return self.T_world_rig @ cam.T_rig_cam

    def T_cam_world(self, cam: Camera) -> np.ndarray:
        return invert_T(self.T_world_cam(cam))

    @property
    def T_world_hokuyo(self) -> np.ndarray:
        return self.T_world_rig @ self.T_rig_hokuyo

    @property
    def lidar_plane_z_m(self) -> float:
        return float(self.T_world_hokuyo[2, 3])


def _mount(translation_m: tuple[float, float, float], ypr_deg: tuple[float, float, float]) -> np.ndarray:
    """Optical frame mounted at ``translation_m`` in the rig, body axes rotated by yaw/pitch/roll."""
    R_rig_body = Rotation.from_euler("ZYX", ypr_deg, degrees=True).as_matrix()
    return make_T(R_rig_body @ R_BODY_OPTICAL, np.asarray(translation_m))


def build_rig(*, rgb_size_px: tuple[int, int] = (1920, 1080), rgb_hfov_deg: float = 67.0,
              thermal_size_px: tuple[int, int] = (640, 512), thermal_hfov_deg: float = 45.0) -> Rig:
    """The rig with cameras of the given sizes ``(width, height)`` and horizontal FOVs."""
    return _build_rig(tuple(rgb_size_px), float(rgb_hfov_deg), tuple(thermal_size_px), float(thermal_hfov_deg))


@cache
def _build_rig(rgb_size_px, rgb_hfov_deg, thermal_size_px, thermal_hfov_deg) -> Rig:
    iphone = Camera("iphone", "iphone_optical", rgb_size_px[0], rgb_size_px[1],
                    intrinsics_from_fov(rgb_size_px[0], rgb_size_px[1], np.deg2rad(rgb_hfov_deg)),
                    _mount((0.06, 0.07, 0.0), (0.4, -0.3, 0.2)))
    flir = Camera("flir", "flir_optical", thermal_size_px[0], thermal_size_px[1],
                  intrinsics_from_fov(thermal_size_px[0], thermal_size_px[1], np.deg2rad(thermal_hfov_deg)),
                  _mount((0.06, -0.07, 0.0), (-0.5, 0.6, -0.3)))
    T_rig_hokuyo = make_T(np.eye(3), np.array([0.08, 0.0, LIDAR_UP_M]))
    return Rig(make_T(np.eye(3), np.asarray(RIG_POSITION_M)), iphone, flir, T_rig_hokuyo)


def pixel_rays_world(rig: Rig, cam: Camera, *, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unit world-frame rays through pixel centres (every ``step`` px).

    :returns: ``(origin (3,), dirs (H/step * W/step, 3))``, row-major.
    """
    u = np.arange(0, cam.width_px, step) + step / 2.0
    v = np.arange(0, cam.height_px, step) + step / 2.0
    uu, vv = np.meshgrid(u, v)
    x = (uu - cam.K[0, 2]) / cam.K[0, 0]
    y = (vv - cam.K[1, 2]) / cam.K[1, 1]
    d = np.stack([x, y, np.ones_like(x)], axis=-1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    T = rig.T_world_cam(cam)
    return T[:3, 3].copy(), d @ T[:3, :3].T
