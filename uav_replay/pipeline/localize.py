"""Drone position from a camera box (and the lidar): the paper's method, a geometric one, fusion.

(a) The paper's method: the lidar cluster's length ``L`` (m) and the box width ``l`` (px) give a
metres-per-pixel scale, so the box centre offset ``C_P`` (px from the principal point) maps to
``C_R = C_P * L / l`` (m, lateral and vertical); depth ``D_i = D_c * l_c / l_i`` from a
calibration ``(D_c, l_c)`` taken when the drone crossed the lidar plane (in plane, the lidar's
``D`` is used directly).

(b) Geometric: back-project the box centre through the recorded intrinsics ``K``; the range along
that ray comes from the lidar when the drone is in the scan plane (the matching cluster's centre),
else from the box size and the drone's known width (``z = fx * width_m / w_px``); the camera
point goes to the world with ``T_world_cam``. :class:`FusionFilter` smooths the world positions
of every source with a 3D constant-velocity Kalman filter (filterpy), with per-source noise.

Frames: camera optical (x right, y down, z forward), ``world`` = VICON. Lengths in metres.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from uav_replay.geometry import invert_T, transform_points

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

SOURCE_RGB = "rgb"
SOURCE_THERMAL = "thermal"
SOURCE_LIDAR = "lidar"


@dataclass(frozen=True, slots=True)
class DroneSize:
    """The drone's known dimensions as a camera's box sees them (m).

    :param width_m: / :param height_m: the box's width (seen side-on) and height.
    :param centre_up_m: height of the box's centre above the point VICON tracks (the body
        origin), drone level; negative when the box hangs below it (landing gear). Without it every
        estimate sits that much too low.
    """

    width_m: float
    height_m: float
    centre_up_m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.width_m > 0 and self.height_m > 0):
            raise ValueError(f"expected positive drone dimensions, found {self.width_m} x {self.height_m} m")


@dataclass(frozen=True, slots=True)
class LocalizeParams:
    """:param size_from: box dimension used for range from size: ``"width"``, ``"height"`` or
        ``"mean"`` (mean of both depth estimates).
    :param lidar_surface_offset_m: the lidar sees the drone's near surface; its centre is this much
        further along the lidar ray (m). Measured, not guessed: on the tuning recording (seed 60)
        in-plane depths with 0.05 m came out 63 mm short (median of 633 RGB frames; the same on the
        thermal ones), so 0.11 m; the mean of the points a 0.25-degree scan gets from the
        simulated Phantom alone would say 0.067 m. It is a property of the drone (and the lidar):
        calibrate it for another one from a recording with VICON (``report.json``'s in-plane depth).
    :param max_ray_miss_m: a lidar point further than this from the camera ray is not the drone.
    :param oblique: range from size accounts for the box being off the optical axis: a body of
        width ``W`` at depth ``z`` whose ray is ``x = (u - cx) / fx`` off the axis shows
        ``w = fx * W * sqrt(1 + x^2) / z`` px, not ``fx * W / z`` (it is nearer than its depth says,
        and the image stretches away from the centre). Without it the range comes out
        ``1 - cos(angle)`` short: 3-4 % at 15 degrees off the axis.
    :param max_shape_ratio: a box whose proportions are more than this factor off the drone's
        (see :func:`shape_ratio`) does not show the whole drone and is not localized (None: all
        are). A thermal blob that lost the drone's body to a warm background kept only its motors:
        the box shrank to a fifth of the drone's width over a few frames and put it 30 m away
        (seed 60: 13 such frames carried a third of the thermal depth error). Real boxes stay
        within 1.25x (the drone's heading and tilt change its proportions that much).
    """

    size_from: str = "width"
    lidar_surface_offset_m: float = 0.11
    max_ray_miss_m: float = 0.5
    oblique: bool = True
    max_shape_ratio: float | None = 1.5

    def __post_init__(self) -> None:
        if self.size_from not in ("width", "height", "mean"):
            raise ValueError(f"expected size_from in (width, height, mean), found {self.size_from!r}")
        if self.max_shape_ratio is not None and not self.max_shape_ratio >= 1.0:
            raise ValueError(f"expected max_shape_ratio >= 1 or None, found {self.max_shape_ratio}")

    def accepts_shape(self, ratio: float) -> bool:
        """Whether a box of this :func:`shape_ratio` shows the whole drone (within ``max_shape_ratio``)."""
        return self.max_shape_ratio is None or 1.0 / self.max_shape_ratio <= ratio <= self.max_shape_ratio


@dataclass(frozen=True, slots=True)
class GeometricEstimate:
    """:param position_world_m / position_cam_m: ``(3,)`` drone centre (m).
    :param depth_m: optical depth z (m). :param range_source: ``"lidar"`` or ``"size"``.
    :param ray_cam: ``(3,)`` unit ray through the box centre (optical frame).
    :param centre_px: ``(2,)`` box centre. :param ray_miss_m: lidar point's distance to the ray (NaN without lidar).
    """

    position_world_m: np.ndarray
    position_cam_m: np.ndarray
    depth_m: float
    range_source: str
    ray_cam: np.ndarray
    centre_px: np.ndarray
    box_size_px: np.ndarray
    ray_miss_m: float


def _box_centre_size(box_xyxy_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    b = np.asarray(box_xyxy_px, np.float64).reshape(4)
    w, h = b[2] - b[0], b[3] - b[1]
    if not (w > 0 and h > 0):
        raise ValueError(f"expected a box with positive size, found {b.tolist()}")
    return np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]), np.array([w, h])


def shape_ratio(box_xyxy_px: np.ndarray, *, K: np.ndarray, drone: DroneSize, oblique: bool = True) -> float:
    """How far a box's proportions are from the drone's: the depth its height implies over the
    depth its width implies, ``(fy H ky / h) / (fx W kx / w)``; 1 for a box of exactly the drone's
    shape, < 1 when it is too narrow for its height, > 1 when too wide.

    :param oblique: include the obliquity factors ``kx, ky`` (as :class:`LocalizeParams` does).
    """
    c, size = _box_centre_size(box_xyxy_px)
    ray = np.linalg.inv(np.asarray(K, np.float64)) @ np.array([c[0], c[1], 1.0])
    kx, ky = _obliquity(ray) if oblique else (1.0, 1.0)
    zw = float(K[0][0]) * drone.width_m * kx / size[0]
    zh = float(K[1][1]) * drone.height_m * ky / size[1]
    return zh / zw


def localize_geometric(box_xyxy_px: np.ndarray, *, K: np.ndarray, T_world_cam: np.ndarray, drone: DroneSize,
                       lidar_point_world_m: np.ndarray | None = None,
                       T_world_lidar: np.ndarray | None = None,
                       params: LocalizeParams = LocalizeParams()) -> GeometricEstimate:
    """Drone centre from a box by back-projection.

    :param box_xyxy_px: ``(4,)`` ``[x1, y1, x2, y2]`` px.
    :param K: ``(3, 3)`` intrinsics of the (undistorted) camera.
    :param T_world_cam: ``(4, 4)`` optical camera frame in the world.
    :param lidar_point_world_m: ``(3,)`` centre of the lidar cluster matched to the drone (world),
        or None when the drone is out of the scan plane: the range then comes from the box size.
    :param T_world_lidar: lidar pose, used to push the surface point back by
        ``params.lidar_surface_offset_m`` along the lidar ray; None skips that correction.
    """
    c, size = _box_centre_size(box_xyxy_px)
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    ray = Kinv @ np.array([c[0], c[1], 1.0])
    ray_unit = ray / np.linalg.norm(ray)
    miss = float("nan")
    if lidar_point_world_m is not None:
        p_w = np.asarray(lidar_point_world_m, np.float64).reshape(3)
        if T_world_lidar is not None and params.lidar_surface_offset_m:
            o = np.asarray(T_world_lidar, np.float64)[:3, 3]
            d = p_w - o
            p_w = p_w + params.lidar_surface_offset_m * d / max(np.linalg.norm(d), 1e-9)
        p_c = transform_points(invert_T(np.asarray(T_world_cam, np.float64)), p_w)[0]
        t = float(p_c @ ray_unit)
        miss = float(np.linalg.norm(p_c - t * ray_unit))
        if t > 0 and miss <= params.max_ray_miss_m:
            p_cam = t * ray_unit
            src = SOURCE_LIDAR
        else:
            lidar_point_world_m = None
    if lidar_point_world_m is None:
        p_cam = ray * _size_depth_m(ray, size, K, drone, params)  # ray has z = 1
        src = "size"
    T = np.asarray(T_world_cam, np.float64)
    p_world = transform_points(T, p_cam)[0]
    if drone.centre_up_m:  # the box centre -> the tracked origin, along the world's up (VICON z)
        p_world = p_world - np.array([0.0, 0.0, drone.centre_up_m])
        p_cam = transform_points(invert_T(T), p_world)[0]
    return GeometricEstimate(p_world, p_cam, float(p_cam[2]), src, ray_unit, c, size, miss)


@dataclass(frozen=True, slots=True)
class AssociationParams:
    """When a lidar cluster is the drone's (:func:`associate_cluster`); one-sigma uncertainties.

    :param k_sigma: agreement means within this many standard deviations.
    :param size_range_rel_std: relative error of the range from box size beyond the box's own
        px error: the drone's apparent width changes with its heading (a Phantom's is 0.49 m
        side-on, 0.59 m corner-on: spread evenly over that, 0.029 m = 5.3 % of the mean) and
        with its tilt.
    :param box_px_std: error of each box edge (px).
    :param lidar_range_std_m: lidar range noise (m): UST-10LX +-40 mm, UTM-30LX +-30 mm (<10 m).
    :param solid_extent_m: the longest chord the drone's solid parts can show in the scan plane
        (m): motor to motor 0.35 m plus the two motors (rotor discs are transparent to a lidar).
        A cluster may also be as long as the box is wide at the cluster's range.
    :param plane_margin_m: how far beyond its half height the drone may sit from the scan plane
        and still be hit (beam divergence, mount tilt), m.
    """

    k_sigma: float = 3.0
    size_range_rel_std: float = 0.055
    box_px_std: float = 2.0
    lidar_range_std_m: float = 0.04
    solid_extent_m: float = 0.42
    plane_margin_m: float = 0.03


# Why a scan gave no range (stable strings, counted in report.json): the camera's range puts the
# drone out of the scan plane; or the best cluster is off the camera's ray, at another range, or
# longer than the drone; or it came from somewhere off the camera's ray ("history").
REFUSED_PLANE, REFUSED_BEARING, REFUSED_RANGE, REFUSED_EXTENT = "plane", "bearing", "range", "extent"
REFUSED_HISTORY = "history"


@dataclass(frozen=True, slots=True)
class Association:
    """:param index: the drone's cluster (index into the scan's clusters), -1 for none.
    :param reason: "" when one was found, else why not: ``"no cluster"`` or a ``REFUSED_*``.
    :param size_range_m: / :param size_range_std_m: the range along the ray from the box size, and its sigma.
    :param range_m: / :param miss_m: the chosen cluster's range along the ray and distance from it (NaN: none).
    :param off_ray: ``(C,)`` bool, the clusters too far from the camera's ray to be the drone
        (for :meth:`~uav_replay.pipeline.lidar.ClusterHistory.mark`).
    """

    index: int
    reason: str
    size_range_m: float
    size_range_std_m: float
    range_m: float = float("nan")
    miss_m: float = float("nan")
    off_ray: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)


def associate_cluster(box_xyxy_px: np.ndarray, *, K: np.ndarray, T_world_cam: np.ndarray, T_world_lidar: np.ndarray,
                      drone: DroneSize, centres_world_m: np.ndarray, lengths_m: np.ndarray,
                      beam_increment_rad: float, seen_off_ray: np.ndarray | None = None,
                      params: AssociationParams = AssociationParams(),
                      localize: LocalizeParams = LocalizeParams()) -> Association:
    """The lidar cluster that is the drone in a camera's box, or none (the range then comes from the box size).

    A cluster is the drone's only when everything the camera says agrees with it within the
    uncertainties (``k_sigma``): the range from the box size puts the drone in the scan plane
    somewhere within its own error (*plane*); the cluster is on the camera's ray, no further from
    it than the plane's cut through the drone can be plus the box centre's error at that range
    (*bearing*); its
    range along the ray (after ``localize.lidar_surface_offset_m``) matches the range from size
    (*range*); and it is no longer than the drone can show (*extent*). The nearest-to-the-ray
    rule alone took walls and people of a real scan as the drone (issue #18: depth error
    165 -> 1219 mm). Of the clusters that agree, the one closest in range wins.

    :param box_xyxy_px: ``(4,)`` the camera's box. :param K: ``(3, 3)``. :param T_world_cam: /
        :param T_world_lidar: ``(4, 4)`` poses. :param drone: its size in this camera (the range from size).
    :param centres_world_m: ``(C, 3)`` cluster centres (world, m); :param lengths_m: ``(C,)`` their length L (m).
    :param beam_increment_rad: the scan's angular step (the cluster's ends are uncertain by a beam).
    :param seen_off_ray: ``(C,)`` bool, clusters that continue one seen off a camera's ray before
        (:class:`~uav_replay.pipeline.lidar.ClusterHistory`): never the drone's. A person who
        walks into the drone's line of sight agrees with it for a moment (issue #18's office
        scans: 20 of 580 RGB frames within 3 % of the range from size), but came from elsewhere;
        the drone's cluster appears where the camera sees the drone and stays on its ray.
    """
    c, size = _box_centre_size(box_xyxy_px)
    ray = np.linalg.inv(np.asarray(K, np.float64)) @ np.array([c[0], c[1], 1.0])
    norm = float(np.linalg.norm(ray))
    s_size = _size_depth_m(ray, size, K, drone, localize) * norm
    rel = float(np.hypot(params.size_range_rel_std, np.sqrt(2.0) * params.box_px_std / size[0]))
    sd = s_size * rel
    k = params.k_sigma
    T_wc = np.asarray(T_world_cam, np.float64)
    o, d = T_wc[:3, 3], T_wc[:3, :3] @ (ray / norm)
    T_lw = invert_T(np.asarray(T_world_lidar, np.float64))
    h_o, h_d = float(T_lw[2, :3] @ o + T_lw[2, 3]), float(T_lw[2, :3] @ d)
    h = [h_o + (s_size + sgn * k * sd) * h_d for sgn in (-1, 1)]
    h_min = 0.0 if h[0] * h[1] <= 0 else min(abs(h[0]), abs(h[1]))
    in_plane = h_min <= drone.height_m / 2 + params.plane_margin_m
    P = np.asarray(centres_world_m, np.float64).reshape(-1, 3)
    if not len(P):
        return Association(-1, "no cluster" if in_plane else REFUSED_PLANE, s_size, sd, off_ray=np.zeros(0, bool))
    if localize.lidar_surface_offset_m:
        v = P - np.asarray(T_world_lidar, np.float64)[:3, 3]
        P = P + localize.lidar_surface_offset_m * v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    t = (P - o) @ d
    miss = np.linalg.norm(P - o - t[:, None] * d, axis=1)
    fx = float(K[0][0])
    # The box centre's ray passes through the drone's centre; the cluster (pushed back by the
    # surface offset) is the plane's cut through the drone: up to half its height below or
    # above that, and off it sideways by what the near side hides (a quarter of its width).
    off_m = float(np.hypot(drone.height_m / 2, drone.width_m / 4))
    bearing_ok = (t > 0) & (miss <= np.minimum(off_m + k * np.abs(t) * params.box_px_std / fx,
                                               localize.max_ray_miss_m))
    range_z = np.abs(t - s_size) / np.hypot(sd, params.lidar_range_std_m)
    range_ok = range_z <= k
    L = np.asarray(lengths_m, np.float64).reshape(-1)
    width_at_t = size[0] * np.abs(t) / (fx * norm)
    sigma_L = np.sqrt(2.0) * np.abs(t) * abs(beam_increment_rad) + params.lidar_range_std_m
    extent_ok = L <= np.maximum(params.solid_extent_m, width_at_t) + k * sigma_L
    before = np.zeros(len(P), bool) if seen_off_ray is None else np.asarray(seen_off_ray, bool).reshape(len(P))
    if not in_plane:
        return Association(-1, REFUSED_PLANE, s_size, sd, off_ray=~bearing_ok)
    ok = bearing_ok & range_ok & extent_ok & ~before
    if np.any(ok):
        i = int(np.argmin(np.where(ok, range_z, np.inf)))
        return Association(i, "", s_size, sd, float(t[i]), float(miss[i]), ~bearing_ok)
    j = int(np.argmin(np.where(t > 0, miss, np.inf))) if np.any(t > 0) else 0
    reason = (REFUSED_BEARING if not bearing_ok[j] else REFUSED_HISTORY if before[j]
              else REFUSED_RANGE if not range_ok[j] else REFUSED_EXTENT)
    return Association(-1, reason, s_size, sd, off_ray=~bearing_ok)


def _size_depth_m(ray: np.ndarray, size_px: np.ndarray, K: np.ndarray, drone: DroneSize,
                  params: LocalizeParams) -> float:
    """Optical depth (m) from the box size: ``z = f * W * k / w`` (``ray``: ``(3,)`` with z = 1)."""
    fx, fy = float(K[0][0]), float(K[1][1])
    kx, ky = _obliquity(ray) if params.oblique else (1.0, 1.0)
    zw, zh = fx * drone.width_m * kx / size_px[0], fy * drone.height_m * ky / size_px[1]
    return {"width": zw, "height": zh, "mean": (zw + zh) / 2}[params.size_from]


def _obliquity(ray: np.ndarray) -> tuple[float, float]:
    """``(sqrt(1 + x^2), sqrt(1 + y^2))`` of a ray ``(x, y, z)``: how much wider and taller than at
    the image centre a body at the same depth looks there (the derivative of ``u = fx * X / Z``
    across the line of sight)."""
    x, y = float(ray[0] / ray[2]), float(ray[1] / ray[2])
    return float(np.sqrt(1.0 + x * x)), float(np.sqrt(1.0 + y * y))


def remove_motion_blur(box_xyxy_px: np.ndarray, velocity_px_s: np.ndarray, exposure_s: float) -> np.ndarray:
    """The box of the drone at mid-exposure from the box of its blurred image.

    A moving drone smears over ``|v| * exposure`` px during the shutter time, and the detector's
    box spans the smear: at 1 m/s across the view and a 1/60 s shutter that is 17 mm, 3.5 % of a
    Phantom's width, and range from size comes out 3.5 % short. Each side shrinks by half the
    smear (the centre stays); a box never shrinks below half its size.

    :param velocity_px_s: ``(2,)`` the box centre's velocity (px/s, e.g. the tracker's state).
    :param exposure_s: shutter time (s), as the camera recorded it.
    """
    b = np.asarray(box_xyxy_px, np.float64).reshape(4)
    w, h = b[2] - b[0], b[3] - b[1]
    smear = np.abs(np.asarray(velocity_px_s, np.float64).reshape(2)) * max(float(exposure_s), 0.0)
    dw, dh = min(smear[0], w / 2) / 2, min(smear[1], h / 2) / 2
    return np.array([b[0] + dw, b[1] + dh, b[2] - dw, b[3] - dh])


@dataclass(frozen=True, slots=True)
class WidthCalibrationParams:
    """:param window: the last this many in-plane sightings are kept.
    :param min_samples: fewer than this: the configured width is used.
    """

    window: int = 200
    min_samples: int = 5


class WidthCalibration:
    """The drone's apparent width (m) in one camera, measured whenever the lidar gives its range.

    A quadcopter's box width depends on its heading (rotor tips side-on vs. corner-on: 0.49 to
    0.59 m for a Phantom), so a fixed width biases every range from size. In the lidar plane the
    range is measured, and ``width = depth * w_px / fx`` is what the box shows; the median of the
    recent in-plane sightings replaces the configured width out of the plane (the geometric
    counterpart of the paper's ``D_c * l_c / l_i`` calibration at a crossing).
    """

    def __init__(self, configured_m: float, params: WidthCalibrationParams = WidthCalibrationParams()) -> None:
        self.configured_m = float(configured_m)
        self.params = params
        self._samples: deque[float] = deque(maxlen=params.window)

    def observe(self, est: GeometricEstimate, K: np.ndarray, *, oblique: bool = True) -> None:
        """Record an in-plane estimate (``range_source == "lidar"``); others are ignored.

        :param oblique: take the box's obliquity out (as :class:`LocalizeParams` ``oblique`` puts
            it back in range from size), so the width holds wherever in the image it was seen.
        """
        if est.range_source != SOURCE_LIDAR or not est.depth_m > 0:
            return
        k = _obliquity(est.ray_cam)[0] if oblique else 1.0
        self._samples.append(est.depth_m * float(est.box_size_px[0]) / (float(K[0][0]) * k))

    @property
    def samples(self) -> int:
        return len(self._samples)

    @property
    def width_m(self) -> float:
        """The calibrated width, or the configured one until ``min_samples`` sightings."""
        if len(self._samples) < self.params.min_samples:
            return self.configured_m
        return float(np.median(self._samples))


@dataclass(frozen=True, slots=True)
class PaperCalibration:
    """The paper's range calibration, taken when the drone crosses the lidar plane.

    :param D_c_m: lidar distance D at that moment (m). :param l_c_px: box width then (px).
    :param L_c_m: lidar length L then (m), used as the scale while out of the plane.
    """

    D_c_m: float
    l_c_px: float
    L_c_m: float

    @staticmethod
    def from_crossing(*, D_m: float, L_m: float, box_xyxy_px: np.ndarray) -> "PaperCalibration":
        _, size = _box_centre_size(box_xyxy_px)
        return PaperCalibration(float(D_m), float(size[0]), float(L_m))


@dataclass(frozen=True, slots=True)
class PaperEstimate:
    """Every number of the paper's chain.

    :param C_P_px: ``(2,)`` box centre minus principal point (px). :param l_px: box width (px).
    :param L_m: object length used (lidar's, or the calibration's out of plane).
    :param D_m: depth: lidar D in plane, else ``D_c * l_c / l``. :param C_R_m: ``(2,)`` ``C_P * L / l``.
    :param position_cam_m / position_world_m: ``(3,)`` ``[C_R_x, C_R_y, D]`` and its world image.
    """

    C_P_px: np.ndarray
    l_px: float
    L_m: float
    D_m: float
    C_R_m: np.ndarray
    in_plane: bool
    position_cam_m: np.ndarray
    position_world_m: np.ndarray


def localize_paper(box_xyxy_px: np.ndarray, *, K: np.ndarray, T_world_cam: np.ndarray,
                   calibration: PaperCalibration, lidar_D_m: float | None = None,
                   lidar_L_m: float | None = None) -> PaperEstimate:
    """The paper's pixel-to-metric localisation.

    :param lidar_D_m / lidar_L_m: the matching cluster's D and L when the drone is in the lidar
        plane, else None (then ``D = D_c * l_c / l`` and ``L = L_c``).
    """
    c, size = _box_centre_size(box_xyxy_px)
    C_P = c - np.array([float(K[0][2]), float(K[1][2])])
    l = float(size[0])
    in_plane = lidar_D_m is not None and lidar_L_m is not None
    L = float(lidar_L_m) if in_plane else calibration.L_c_m
    D = float(lidar_D_m) if in_plane else calibration.D_c_m * calibration.l_c_px / l
    C_R = C_P * L / l
    p_cam = np.array([C_R[0], C_R[1], D])
    p_world = transform_points(np.asarray(T_world_cam, np.float64), p_cam)[0]
    return PaperEstimate(C_P, l, L, D, C_R, in_plane, p_cam, p_world)


def finite_difference_velocity(p_prev_m: np.ndarray, t_prev_ns: int, p_m: np.ndarray, t_ns: int) -> np.ndarray:
    """The paper's ``v = dp / dt`` (m/s) between two estimates; ``(3,)``."""
    dt = (int(t_ns) - int(t_prev_ns)) * 1e-9
    if dt <= 0:
        raise ValueError(f"expected increasing times, found dt = {dt} s")
    return (np.asarray(p_m, np.float64) - np.asarray(p_prev_m, np.float64)) / dt


@dataclass(frozen=True, slots=True)
class FusionParams:
    """:param accel_std_m_s2: white-acceleration process noise (m/s^2).
    :param rgb_std_m / thermal_std_m / lidar_std_m: default isotropic measurement noise per source (m).
    :param init_vel_std_m_s: initial velocity uncertainty (m/s).
    """

    accel_std_m_s2: float = 3.0
    rgb_std_m: float = 0.08
    thermal_std_m: float = 0.12
    lidar_std_m: float = 0.05
    init_vel_std_m_s: float = 2.0


@dataclass(frozen=True, slots=True)
class FusionMeasurement:
    """:param position_world_m: ``(3,)``. :param source: ``"rgb"``, ``"thermal"`` or ``"lidar"``.
    :param cov_m2: ``(3, 3)`` covariance overriding the source's default, or None."""

    position_world_m: np.ndarray
    source: str
    cov_m2: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class FusionOutput:
    """State ``[x, y, z, vx, vy, vz]`` (world, m and m/s) before and after this step's updates."""

    position_world_m: np.ndarray | None
    velocity_world_m_s: np.ndarray | None
    x_prior: np.ndarray | None = field(repr=False)
    P_prior: np.ndarray | None = field(repr=False)
    x_post: np.ndarray | None = field(repr=False)
    P_post: np.ndarray | None = field(repr=False)
    n_updates: int = 0


class FusionFilter:
    """3D constant-velocity filter of the drone's world position. Call :meth:`step` once per bundle."""

    def __init__(self, params: FusionParams = FusionParams()) -> None:
        self.params = params
        self._kf: KalmanFilter | None = None

    def _R(self, m: FusionMeasurement) -> np.ndarray:
        if m.cov_m2 is not None:
            return np.asarray(m.cov_m2, np.float64).reshape(3, 3)
        std = {SOURCE_RGB: self.params.rgb_std_m, SOURCE_THERMAL: self.params.thermal_std_m,
               SOURCE_LIDAR: self.params.lidar_std_m}.get(m.source)
        if std is None:
            raise ValueError(f"expected source rgb, thermal or lidar, found {m.source!r}")
        return np.eye(3) * std * std

    def step(self, dt_s: float, measurements: tuple[FusionMeasurement, ...] | list[FusionMeasurement] = ()) -> FusionOutput:
        """Predict over ``dt_s`` (s), then update with each measurement in turn."""
        if dt_s < 0:
            raise ValueError(f"expected dt_s >= 0, found {dt_s}")
        kf = self._kf
        x_prior = P_prior = None
        meas = list(measurements)
        if kf is None:
            if not meas:
                return FusionOutput(None, None, None, None, None, None, 0)
            first = meas.pop(0)
            from filterpy.kalman import KalmanFilter  # at the first estimate: it imports scipy.stats (~0.6 s)

            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
            kf.x = np.concatenate([np.asarray(first.position_world_m, np.float64).reshape(3), np.zeros(3)]).reshape(6, 1)
            P = np.zeros((6, 6))
            P[:3, :3] = self._R(first)
            P[3:, 3:] = np.eye(3) * self.params.init_vel_std_m_s ** 2
            kf.P = P
            self._kf = kf
            n = 1
        else:
            F = np.eye(6)
            F[:3, 3:] = np.eye(3) * dt_s
            q = self.params.accel_std_m_s2 ** 2
            Q = np.zeros((6, 6))
            Q[:3, :3] = np.eye(3) * q * dt_s ** 4 / 4
            Q[:3, 3:] = Q[3:, :3] = np.eye(3) * q * dt_s ** 3 / 2
            Q[3:, 3:] = np.eye(3) * q * dt_s ** 2
            kf.predict(F=F, Q=Q)
            x_prior, P_prior = kf.x.reshape(-1).copy(), kf.P.copy()
            n = 0
        for m in meas:
            kf.update(np.asarray(m.position_world_m, np.float64).reshape(3, 1), R=self._R(m))
            n += 1
        x = kf.x.reshape(-1).copy()
        return FusionOutput(x[:3], x[3:], x_prior, P_prior, x, kf.P.copy(), n)
