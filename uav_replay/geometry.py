"""Pure frame, pinhole and quaternion maths shared by ``sim/`` and ``pipeline/``.

Transforms are 4x4 homogeneous matrices named by their frames: ``T_a_b`` maps points in frame
``b`` into frame ``a`` (``p_a = T_a_b @ p_b``), so ``T_a_c = T_a_b @ T_b_c``. Quaternions are
``[x, y, z, w]`` (ROS order, which is also scipy's).
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(q_xyzw: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation matrix of a quaternion ``[x, y, z, w]`` (normalised first), as
    ``scipy.spatial.transform.Rotation.from_quat(q).as_matrix()`` gives it.

    Written out because it runs for every pose of a replay (~5 us here against scipy's ~90 us) and
    importing ``scipy.spatial`` costs 0.45 s of every start-up.
    """
    x, y, z, w = np.asarray(q_xyzw, np.float64) / np.linalg.norm(q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def make_T(rotation: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """4x4 transform from a ``(3, 3)`` rotation matrix or ``(4,)`` quaternion and a ``(3,)`` translation."""
    T = np.eye(4)
    R = np.asarray(rotation, np.float64)
    T[:3, :3] = quat_to_matrix(R) if R.shape == (4,) else R
    T[:3, 3] = np.asarray(translation_m, np.float64)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (no general matrix inverse needed)."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T`` to ``(N, 3)`` points; returns ``(N, 3)``."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


def quat_from_T(T: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` of the rotation of ``T`` (scipy's sign convention)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(T[:3, :3]).as_quat()


# Optical frame (x right, y down, z forward) expressed in a REP 103 body frame (x fwd, y left, z up).
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def intrinsics_from_fov(width_px: int, height_px: int, hfov_rad: float) -> np.ndarray:
    """``(3, 3)`` camera matrix of an ideal pinhole with square pixels and a centred principal point."""
    fx = (width_px / 2.0) / np.tan(hfov_rad / 2.0)
    return np.array([[fx, 0.0, width_px / 2.0], [0.0, fx, height_px / 2.0], [0.0, 0.0, 1.0]])


def project(K: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project ``(N, 3)`` optical-frame points (m) to ``(N, 2)`` pixels.

    :returns: ``(uv_px, in_front)``: pixels, and a ``(N,)`` bool mask of points with z > 1 cm
        (points behind the camera get NaN pixels).
    """
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    in_front = p[:, 2] > 0.01
    z = np.where(in_front, p[:, 2], np.nan)
    u = K[0, 0] * p[:, 0] / z + K[0, 2]
    v = K[1, 1] * p[:, 1] / z + K[1, 2]
    return np.stack([u, v], axis=1), in_front


def back_project(K: np.ndarray, uv_px: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """Inverse of :func:`project`: ``(N, 2)`` pixels at optical depth z (m) -> ``(N, 3)`` points."""
    uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
    z = np.asarray(depth_m, np.float64).reshape(-1)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=1)


def box_iou_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every pair: ``a`` ``(N, 4)``, ``b`` ``(M, 4)`` as ``[x1, y1, x2, y2]`` px -> ``(N, M)``."""
    a = np.asarray(a, np.float64).reshape(-1, 4)[:, None, :]
    b = np.asarray(b, np.float64).reshape(-1, 4)[None, :, :]
    w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = w * h
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    union = area_a + area_b - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)
