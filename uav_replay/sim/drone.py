"""A DJI Phantom 4 Pro-like quadcopter: polygon mesh for the cameras, solids for the lidar.

Body frame ``phantom``: x forward, y left, z up, origin at the centre of the body shell (the
VICON object origin). 350 mm motor-to-motor diagonal, white shell and arms, dark motors,
semi-transparent blurred rotor discs (9.4 in props) above the motors, landing gear below, a
gimbal camera under the nose. Every face carries a :class:`Part` so renderers can give parts
colours (RGB) or temperatures (thermal).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import cache

import cv2
import numpy as np

from uav_replay.sim.hall import ray_box

DIAGONAL_M = 0.35
ROTOR_RADIUS_M = 0.12
ROTOR_Z_M = 0.052


class Part(IntEnum):
    BODY = 0
    ARM = 1
    MOTOR = 2
    ROTOR = 3
    GEAR = 4
    GIMBAL = 5


@dataclass(frozen=True, slots=True, eq=False)
class Mesh:
    """Convex polygons in the body frame.

    :param vertices_m: ``(V, 3)`` float64 body-frame vertices.
    :param faces: tuple of ``(k,)`` int index arrays (convex polygons, k >= 3).
    :param normals: ``(F, 3)`` outward unit normals (body frame).
    :param parts: ``(F,)`` int Part of each face.
    :param two_sided: ``(F,)`` bool (rotor discs are drawn from both sides).
    """

    vertices_m: np.ndarray
    faces: tuple[np.ndarray, ...]
    normals: np.ndarray
    parts: np.ndarray
    two_sided: np.ndarray

    def part_vertices(self, parts: tuple[Part, ...]) -> np.ndarray:
        """``(M,)`` indices of the vertices used by faces of ``parts``."""
        return _part_vertices(self, tuple(parts))


@cache
def _part_vertices(mesh: Mesh, parts: tuple[Part, ...]) -> np.ndarray:
    idx = [f for f, p in zip(mesh.faces, mesh.parts) if p in parts]
    return np.unique(np.concatenate(idx))


class _Builder:
    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.p: list[int] = []
        self.c: list[np.ndarray] = []  # centre used to orient normals outward
        self.two: list[bool] = []
        self.n = 0

    def add(self, verts: np.ndarray, faces: list[list[int]], part: Part, centre: np.ndarray,
            two_sided: bool = False) -> None:
        for face in faces:
            self.f.append(np.asarray(face) + self.n)
            self.p.append(int(part))
            self.c.append(centre)
            self.two.append(two_sided)
        self.v.append(verts)
        self.n += len(verts)

    def box(self, centre, R, half, part: Part) -> None:
        s = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                      [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], np.float64)
        v = (s * half) @ np.asarray(R).T + centre
        faces = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]]
        self.add(v, faces, part, np.asarray(centre, np.float64))

    def build(self) -> Mesh:
        V = np.concatenate(self.v)
        normals = []
        for face, c in zip(self.f, self.c):
            p = V[face]
            nrm = np.cross(p[1] - p[0], p[2] - p[0])
            if np.linalg.norm(nrm) < 1e-12:
                nrm = np.cross(p[2] - p[0], p[-1] - p[0])
            nrm /= np.linalg.norm(nrm)
            if np.dot(nrm, p.mean(axis=0) - c) < 0:
                nrm = -nrm
            normals.append(nrm)
        return Mesh(V, tuple(self.f), np.array(normals), np.array(self.p), np.array(self.two))


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


BODY_HALF_M = (0.125, 0.09, 0.05)
MOTOR_XY_M = DIAGONAL_M / 2 / np.sqrt(2)


@cache
def phantom_mesh() -> Mesh:
    """The drone mesh (built once per process; immutable)."""
    b = _Builder()
    # Body shell: ellipsoid, lat-long polygons.
    a, bb, c = BODY_HALF_M
    n_lon, n_lat = 14, 7
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    lat = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 1)
    verts = []
    for la in lat:
        for lo in lon:
            verts.append([a * np.cos(la) * np.cos(lo), bb * np.cos(la) * np.sin(lo), c * np.sin(la)])
    verts = np.array(verts)
    faces = []
    for i in range(n_lat):
        for j in range(n_lon):
            j2 = (j + 1) % n_lon
            q = [i * n_lon + j, i * n_lon + j2, (i + 1) * n_lon + j2, (i + 1) * n_lon + j]
            if i == 0:
                q = [q[0], q[2], q[3]]
            elif i == n_lat - 1:
                q = [q[0], q[1], q[2]]
            faces.append(q)
    b.add(verts, faces, Part.BODY, np.zeros(3))
    for k in range(4):
        yaw = np.pi / 4 + k * np.pi / 2
        R = _rz(yaw)
        r = DIAGONAL_M / 2
        b.box(R @ np.array([r / 2 + 0.02, 0, 0.005]), R, np.array([r / 2 - 0.02, 0.011, 0.009]), Part.ARM)
        mc = R @ np.array([r, 0, 0])
        # Motor: octagonal prism from z=-0.01 to 0.035.
        ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
        ring = np.stack([np.cos(ang) * 0.018, np.sin(ang) * 0.018, np.zeros(8)], axis=1)
        mv = np.concatenate([ring + mc + [0, 0, -0.01], ring + mc + [0, 0, 0.035]])
        mf = [[i, (i + 1) % 8, 8 + (i + 1) % 8, 8 + i] for i in range(8)]
        mf += [list(range(8)), list(range(8, 16))]
        b.add(mv, mf, Part.MOTOR, mc + [0, 0, 0.0125])
        # Rotor disc: 16-gon, two-sided, semi-transparent when rendered.
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        disc = np.stack([np.cos(ang) * ROTOR_RADIUS_M, np.sin(ang) * ROTOR_RADIUS_M, np.full(16, ROTOR_Z_M)], axis=1)
        b.add(disc + [mc[0], mc[1], 0], [list(range(16))], Part.ROTOR, np.array([mc[0], mc[1], ROTOR_Z_M - 1]), True)
    # Landing gear: two legs per side down to skids at z = -0.135.
    for side in (-1, 1):
        for fx in (-1, 1):
            top = np.array([fx * 0.055, side * 0.06, -0.035])
            bottom = np.array([fx * 0.07, side * 0.105, -0.125])
            mid = (top + bottom) / 2
            axis = (bottom - top) / np.linalg.norm(bottom - top)
            x = np.cross([1.0, 0, 0], axis)
            x /= np.linalg.norm(x)
            y = np.cross(axis, x)
            R = np.stack([x, y, axis], axis=1)
            b.box(mid, R, np.array([0.006, 0.008, np.linalg.norm(bottom - top) / 2]), Part.GEAR)
        b.box(np.array([0.0, side * 0.105, -0.13]), np.eye(3), np.array([0.11, 0.007, 0.006]), Part.GEAR)
    b.box(np.array([0.085, 0.0, -0.06]), np.eye(3), np.array([0.025, 0.022, 0.025]), Part.GIMBAL)
    return b.build()


def drone_dimensions() -> dict[str, float]:
    """Extents of the full model (rotor discs and gear included), m."""
    v = phantom_mesh().vertices_m
    ext = v.max(axis=0) - v.min(axis=0)
    return {"diagonal_m": DIAGONAL_M, "length_m": float(ext[0]), "width_m": float(ext[1]),
            "height_m": float(ext[2]), "body_length_m": 2 * BODY_HALF_M[0], "body_width_m": 2 * BODY_HALF_M[1]}


# --- lidar solids ------------------------------------------------------------------------------

def ray_drone(origin_m: np.ndarray, dirs: np.ndarray, T_world_phantom: np.ndarray) -> np.ndarray:
    """Distance (m) along unit world rays to the drone's solid parts; inf on miss.

    Body shell as an ellipsoid; arms, motors, gear and gimbal as boxes (rotor discs are
    transparent to the lidar).
    """
    R = T_world_phantom[:3, :3]
    o = (np.asarray(origin_m) - T_world_phantom[:3, 3]) @ R  # in body frame
    d = np.asarray(dirs, np.float64) @ R
    # ellipsoid
    s = np.asarray(BODY_HALF_M)
    os_, ds = o / s, d / s
    a = (ds * ds).sum(1)
    b = 2 * (ds @ os_)
    c = os_ @ os_ - 1
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    t = np.where(t > 0, t, np.inf)
    for centre, Rb, half in _solid_boxes():
        tb, _ = ray_box(o, d, centre, Rb, half)
        t = np.minimum(t, tb)
    return t


@cache
def _solid_boxes() -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]:
    out = []
    r = DIAGONAL_M / 2
    for k in range(4):
        R = _rz(np.pi / 4 + k * np.pi / 2)
        out.append((R @ np.array([r / 2 + 0.02, 0, 0.005]), R, np.array([r / 2 - 0.02, 0.011, 0.009])))
        out.append((R @ np.array([r, 0, 0.0125]), R, np.array([0.018, 0.018, 0.0225])))
    for side in (-1, 1):
        out.append((np.array([0.0, side * 0.105, -0.13]), np.eye(3), np.array([0.11, 0.007, 0.006])))
        for fx in (-1, 1):
            out.append((np.array([fx * 0.0625, side * 0.0825, -0.08]), np.eye(3), np.array([0.008, 0.025, 0.045])))
    out.append((np.array([0.085, 0.0, -0.06]), np.eye(3), np.array([0.025, 0.022, 0.025])))
    return tuple(out)


# --- rasterisation -----------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Projected:
    """The mesh seen by one camera at one pose.

    :param points_cam: ``(V, 3)`` optical-frame vertices, m.
    :param uv_px: ``(V, 2)`` pixel coordinates of every vertex.
    :param z_m: ``(V,)`` optical depth of every vertex, m.
    :param normals_cam: ``(F, 3)`` face normals in the optical frame.
    :param normals_world: ``(F, 3)`` face normals in the world frame.
    """

    points_cam: np.ndarray
    uv_px: np.ndarray
    z_m: np.ndarray
    normals_cam: np.ndarray
    normals_world: np.ndarray


def project_mesh(mesh: Mesh, K: np.ndarray, T_cam_world: np.ndarray, T_world_phantom: np.ndarray) -> Projected:
    """Project every vertex of ``mesh`` at pose ``T_world_phantom`` into a camera."""
    T_cam_phantom = T_cam_world @ T_world_phantom
    pc = mesh.vertices_m @ T_cam_phantom[:3, :3].T + T_cam_phantom[:3, 3]
    z = pc[:, 2]
    zs = np.where(z > 0.02, z, np.nan)
    uv = np.stack([K[0, 0] * pc[:, 0] / zs + K[0, 2], K[1, 1] * pc[:, 1] / zs + K[1, 2]], axis=1)
    return Projected(pc, uv, z, mesh.normals @ T_cam_phantom[:3, :3].T, mesh.normals @ T_world_phantom[:3, :3].T)


def rasterise(mesh: Mesh, proj: Projected, face_values: np.ndarray, roi: tuple[int, int, int, int],
              *, include: np.ndarray | None = None, scale: float = 1.0) -> np.ndarray:
    """Painter's-algorithm fill of the front-facing faces into an ROI.

    :param face_values: ``(F, C)`` float32 value per face (colour or temperature), C <= 3.
    :param roi: ``(x0, y0, w, h)`` px in image coordinates (at ``scale``).
    :param include: ``(F,)`` bool faces to draw (default all).
    :param scale: pixel scale of the ROI relative to the camera's image (0.25 = quarter size).
    :returns: ``(h, w, C + 1) float32``: the values, then coverage (1 where a face was drawn).
    """
    x0, y0, w, h = roi
    C = face_values.shape[1]
    canvas = np.zeros((h, w, C + 1), np.float32)
    pad, cnt = _padded_faces(mesh)
    valid = np.arange(pad.shape[1])[None, :] < cnt[:, None]
    z = np.where(valid, proj.z_m[pad], np.nan)
    pc = proj.points_cam[pad]                                  # (F, P, 3)
    centre = np.nansum(np.where(valid[..., None], pc, 0.0), axis=1) / cnt[:, None]
    zf = centre[:, 2]
    draw = np.nanmin(z, axis=1) >= 0.03
    draw &= mesh.two_sided | ((proj.normals_cam * centre).sum(1) < 0)   # back-face culling
    if include is not None:
        draw &= include
    faces = np.nonzero(draw)[0]
    if len(faces) == 0:
        return canvas
    faces = faces[np.argsort(-zf[faces], kind="stable")]
    shift = 4
    pts_all = np.round((proj.uv_px * scale - [x0, y0]) * (1 << shift)).astype(np.int32)
    vals = np.concatenate([face_values, np.ones((len(face_values), 1), np.float32)], axis=1).tolist()
    for i in faces.tolist():
        cv2.fillConvexPoly(canvas, pts_all[mesh.faces[i]], vals[i], cv2.LINE_8, shift)
    return canvas


@cache
def _padded_faces(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Faces as a padded ``(F, P)`` index array (padding repeats vertex 0) and their sizes."""
    P = max(len(f) for f in mesh.faces)
    pad = np.zeros((len(mesh.faces), P), np.int64)
    cnt = np.zeros(len(mesh.faces), np.int64)
    for i, f in enumerate(mesh.faces):
        pad[i, :len(f)] = f
        pad[i, len(f):] = f[0]
        cnt[i] = len(f)
    return pad, cnt


def drone_layer(mesh: Mesh, proj: Projected, face_values: np.ndarray, roi: tuple[int, int, int, int],
                front: np.ndarray, *, rotor_alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Premultiplied drone layer in an ROI: opaque parts, then the translucent rotor discs over them.

    :param front: ``(h, w) float32`` 1 where the drone is nearer than the hall (occlusion test).
    :returns: ``(colour (h, w, C) float32 premultiplied, alpha (h, w) float32)``.
    """
    C = face_values.shape[1]
    rotor = mesh.parts == Part.ROTOR
    body = rasterise(mesh, proj, face_values, roi, include=~rotor)
    rot = rasterise(mesh, proj, face_values, roi, include=rotor)
    a_body = body[..., C] * front
    a_rot = rot[..., C] * (rotor_alpha * front)
    keep = (1.0 - a_rot)[..., None]
    colour = body[..., :C] * a_body[..., None] * keep + rot[..., :C] * a_rot[..., None]
    alpha = a_body * (1.0 - a_rot) + a_rot
    return colour, alpha


def motion_kernel(dx_px: float, dy_px: float) -> np.ndarray | None:
    """Normalised line kernel for a linear motion of ``(dx, dy)`` px over the exposure; None if < 1 px."""
    length = float(np.hypot(dx_px, dy_px))
    if length < 1.0:
        return None
    r = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), np.float32)
    s = 16
    p0 = (int(round((r - dx_px / 2) * s)), int(round((r - dy_px / 2) * s)))
    p1 = (int(round((r + dx_px / 2) * s)), int(round((r + dy_px / 2) * s)))
    cv2.line(k, p0, p1, 1.0, 1, cv2.LINE_AA, 4)
    return k / k.sum()


def blur_px(K: np.ndarray, T_cam_world: np.ndarray, poses: np.ndarray) -> tuple[float, float]:
    """Image motion (px) of the drone's centre from the first to the last of ``poses``."""
    a = T_cam_world[:3, :3] @ poses[0][:3, 3] + T_cam_world[:3, 3]
    b = T_cam_world[:3, :3] @ poses[-1][:3, 3] + T_cam_world[:3, 3]
    if a[2] < 0.05 or b[2] < 0.05:
        return 0.0, 0.0
    return (float(K[0, 0] * (b[0] / b[2] - a[0] / a[2])), float(K[1, 1] * (b[1] / b[2] - a[1] / a[2])))
