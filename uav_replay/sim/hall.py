"""The motion-capture hall: geometry, materials and a vectorised ray caster.

World frame = VICON (z up), hall ``x in [0, 10]``, ``y in [-4, 4]``, ``z in [0, 4]`` m. Static
objects: a pillar, a tripod carrying a (warm) lamp, a table with an equipment case on it (its
top crosses the lidar plane), wall-mounted VICON cameras, ceiling light panels and an open
doorway in the far wall (nothing within 30 m behind it: the lidar reports +inf there).

Everything is pure numpy; :func:`cast` intersects any bundle of rays with the scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class Material(IntEnum):
    FLOOR = 0
    CEILING = 1
    WALL = 2
    DOORWAY = 3
    PILLAR = 4
    TRIPOD = 5
    LAMP = 6
    TABLE = 7
    CASE = 8
    VICON_CAM = 9
    CEILING_LIGHT = 10
    NONE = 11


DOORWAY_DEPTH_M = 60.0  # rays through the doorway "hit" this far away (beyond any range_max)


@dataclass(frozen=True, slots=True)
class Box:
    """An oriented box: centre (m), rotation ``(3, 3)`` (box axes in world), half extents (m)."""

    centre_m: tuple[float, float, float]
    rotation: tuple[tuple[float, float, float], ...]
    half_m: tuple[float, float, float]
    material: Material


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A vertical cylinder: axis at ``(x, y)``, radius, ``z`` from ``z0`` to ``z1`` (m)."""

    x_m: float
    y_m: float
    radius_m: float
    z0_m: float
    z1_m: float
    material: Material


@dataclass(frozen=True, slots=True)
class Hall:
    """Room size (m), doorway in the far wall ``x = length`` and the static objects."""

    length_m: float = 10.0
    width_m: float = 8.0
    height_m: float = 4.0
    door_y_m: tuple[float, float] = (1.0, 2.2)
    door_height_m: float = 2.1
    boxes: tuple[Box, ...] = ()
    cylinders: tuple[Cylinder, ...] = ()
    lamp_centre_m: tuple[float, float, float] = (5.0, -1.6, 1.75)
    ceiling_lights_m: tuple[tuple[float, float], ...] = ()


_I3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rot_y(pitch: float) -> np.ndarray:
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _tup(R: np.ndarray) -> tuple[tuple[float, float, float], ...]:
    return tuple(tuple(float(v) for v in row) for row in R)


def default_hall() -> Hall:
    """The 10 x 8 x 4 m hall with pillar, tripod + lamp, table + case, VICON cameras, lights."""
    boxes: list[Box] = []
    cyl: list[Cylinder] = [Cylinder(6.0, 2.0, 0.2, 0.0, 4.0, Material.PILLAR)]
    # Tripod at (5.0, -1.6): mast 0.55..1.65 m, three splayed legs, lamp head on top facing the rig.
    tx, ty = 5.0, -1.6
    cyl.append(Cylinder(tx, ty, 0.018, 0.55, 1.65, Material.TRIPOD))
    for k in range(3):
        yaw = k * 2 * np.pi / 3 + 0.4
        splay = np.deg2rad(25.0)
        R = _rot_z(yaw) @ _rot_y(splay)  # leg axis = R @ z
        axis = R[:, 2]
        length = 0.6
        c = np.array([tx, ty, 0.55]) - axis * length / 2
        boxes.append(Box(tuple(c), _tup(R), (0.012, 0.012, length / 2), Material.TRIPOD))
    boxes.append(Box((tx - 0.02, ty, 1.75), _tup(_rot_z(np.deg2rad(160.0))), (0.09, 0.11, 0.09), Material.LAMP))
    # Table at (7.5, -2.5): top 1.2 x 0.8 m at 0.75 m, four legs, an equipment case up to 1.38 m.
    bx, by = 7.5, -2.5
    boxes.append(Box((bx, by, 0.735), _I3, (0.6, 0.4, 0.015), Material.TABLE))
    for sx in (-1, 1):
        for sy in (-1, 1):
            boxes.append(Box((bx + sx * 0.55, by + sy * 0.35, 0.36), _I3, (0.02, 0.02, 0.36), Material.TABLE))
    boxes.append(Box((bx - 0.1, by + 0.05, 1.065), _tup(_rot_z(0.25)), (0.25, 0.2, 0.315), Material.CASE))
    # VICON cameras high on the walls, tilted down into the hall.
    for (x, y, yaw) in ((9.9, 3.9, -2.4), (9.9, -3.9, 2.4), (5.0, 3.92, -np.pi / 2), (5.0, -3.92, np.pi / 2),
                        (2.0, 3.92, -np.pi / 2), (2.0, -3.92, np.pi / 2)):
        boxes.append(Box((x, y, 3.55), _tup(_rot_z(yaw) @ _rot_y(0.5)), (0.07, 0.06, 0.05), Material.VICON_CAM))
    lights = tuple((x, y) for x in (2.0, 5.0, 8.0) for y in (-2.0, 2.0))
    return Hall(boxes=tuple(boxes), cylinders=tuple(cyl), lamp_centre_m=(tx - 0.02, ty, 1.75), ceiling_lights_m=lights)


@dataclass(frozen=True, slots=True)
class Hit:
    """Result of :func:`cast` for N rays: distance along the (unit) ray, material, normal, point."""

    t_m: np.ndarray        # (N,) float64
    material: np.ndarray   # (N,) int8 Material
    normal: np.ndarray     # (N, 3) float32, facing the ray origin
    point_m: np.ndarray    # (N, 3) float64


def cast(hall: Hall, origin_m: np.ndarray, dirs: np.ndarray) -> Hit:
    """Intersect rays from ``origin_m`` (3,) along unit ``dirs`` (N, 3) with the hall and its objects."""
    o = np.asarray(origin_m, np.float64)
    d = np.asarray(dirs, np.float64).reshape(-1, 3)
    n = len(d)
    big = 1e9
    # Room interior: exit distance along each axis.
    lo = np.array([0.0, -hall.width_m / 2, 0.0])
    hi = np.array([hall.length_m, hall.width_m / 2, hall.height_m])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(d > 0, (hi - o) / d, np.where(d < 0, (lo - o) / d, big))
    axis = np.argmin(t_axis, axis=1)
    t = t_axis[np.arange(n), axis]
    sign = np.sign(d[np.arange(n), axis])
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = -sign
    material = np.full(n, Material.WALL, np.int8)
    material[axis == 2] = np.where(sign[axis == 2] > 0, Material.CEILING, Material.FLOOR)
    p = o + d * t[:, None]
    door = ((axis == 0) & (sign > 0) & (p[:, 1] >= hall.door_y_m[0]) & (p[:, 1] <= hall.door_y_m[1])
            & (p[:, 2] <= hall.door_height_m))
    material[door] = Material.DOORWAY
    t = np.where(door, DOORWAY_DEPTH_M, t)
    lights = _ceiling_light_mask(hall, p, material)
    material[lights] = Material.CEILING_LIGHT

    for c in hall.cylinders:
        tc, nc = _ray_cylinder(o, d, c)
        closer = tc < t
        t = np.where(closer, tc, t)
        normal[closer] = nc[closer]
        material[closer] = c.material
    for b in hall.boxes:
        # Cheap bounding-sphere cull first: only rays passing near the box get the slab test.
        c = np.asarray(b.centre_m)
        r = float(np.linalg.norm(b.half_m))
        oc = c - o
        along = d @ oc
        cand = np.nonzero((along > -r) & ((oc @ oc) - along * along < r * r))[0]
        if len(cand) == 0:
            continue
        tb, nb = ray_box(o, d[cand], c, np.asarray(b.rotation), np.asarray(b.half_m))
        closer = tb < t[cand]
        sel = cand[closer]
        t[sel] = tb[closer]
        normal[sel] = nb[closer]
        material[sel] = b.material
    return Hit(t, material, normal.astype(np.float32), o + d * t[:, None])


def _ceiling_light_mask(hall: Hall, p: np.ndarray, material: np.ndarray) -> np.ndarray:
    m = np.zeros(len(p), bool)
    ceil = material == Material.CEILING
    for (x, y) in hall.ceiling_lights_m:
        m |= ceil & (np.abs(p[:, 0] - x) < 0.6) & (np.abs(p[:, 1] - y) < 0.3)
    return m


def _ray_cylinder(o: np.ndarray, d: np.ndarray, c: Cylinder) -> tuple[np.ndarray, np.ndarray]:
    """Distance to a vertical cylinder's side (inf on miss) and the outward normal."""
    ox, oy = o[0] - c.x_m, o[1] - c.y_m
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    cc = ox * ox + oy * oy - c.radius_m ** 2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = o[2] + d[:, 2] * t
    ok = (disc > 0) & (t > 1e-6) & (z >= c.z0_m) & (z <= c.z1_m)
    t = np.where(ok, t, np.inf)
    px = ox + d[:, 0] * np.where(ok, t, 0)
    py = oy + d[:, 1] * np.where(ok, t, 0)
    nrm = np.stack([px, py, np.zeros_like(px)], axis=1) / c.radius_m
    return t, nrm


def ray_box(o: np.ndarray, d: np.ndarray, centre: np.ndarray, R: np.ndarray,
            half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Slab test of rays (origin (3,), dirs (N, 3)) against an oriented box.

    :returns: ``(t, normal)``: ``(N,)`` entry distance (inf on miss or when inside), ``(N, 3)``
        world normal of the entry face.
    """
    ol = (o - centre) @ R          # (3,) origin in box coordinates
    dl = d @ R                      # (N, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dl
        t1 = (-half - ol) * inv
        t2 = (half - ol) * inv
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tmin = np.where(np.isnan(tmin), -np.inf, tmin)
    tmax = np.where(np.isnan(tmax), np.inf, tmax)
    t_enter = tmin.max(axis=1)
    t_exit = tmax.min(axis=1)
    hit = (t_enter <= t_exit) & (t_enter > 1e-6)
    face = np.argmax(tmin, axis=1)
    nl = np.zeros_like(dl)
    idx = np.arange(len(d))
    nl[idx, face] = -np.sign(dl[idx, face])
    return np.where(hit, t_enter, np.inf), nl @ R.T
