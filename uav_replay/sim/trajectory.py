"""Drone trajectories in the world frame: the default flight and recorded (TUM / EuRoC) ones.

A :class:`Trajectory` answers ``pose(t_s) -> T_world_phantom`` (4x4) and ``velocity(t_s)``
for any time since t0. The default flight is a periodic cubic spline through keyframes (60 s
period, seed-perturbed); attitude follows the acceleration (a multirotor tilts into it) plus a
slowly varying yaw.
Between keyframes the default flight is a Catmull-Rom (cubic Hermite) spline, so two equal
keyframes with zero tangents give an exact hover; the tilt uses the acceleration averaged over
0.25 s, as a real multirotor's attitude loop smooths it. Recorded trajectories are re-centred and uniformly scaled into the hall's
flight volume and loop when shorter than the recording.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import CubicHermiteSpline, CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from uav_replay.errors import SimError

GRAVITY_M_S2 = 9.81
# Flight volume recorded trajectories are scaled into (world frame, m).
FLIGHT_BOX_M = ((2.5, 7.5), (-2.0, 2.0), (0.7, 2.2))

# (t_s, x, y, z, yaw_deg): in view and through the lidar plane (z ~ 1.25 m) within 3 s, retreat,
# far point, lateral pass, out of the FOV on the left and back, lateral pass, 6 s hover in the
# plane, close approach, climb-out, far lateral pass, back to start (period 60 s).
DEFAULT_KEYFRAMES = np.array([
    [0.0, 3.0, 0.35, 1.00, 180.0],
    [1.5, 3.3, -0.15, 1.50, 175.0],
    [3.0, 3.9, -0.55, 1.05, 170.0],
    [5.0, 5.6, -0.8, 1.60, 160.0],
    [8.0, 7.4, 0.0, 2.00, 180.0],
    [11.0, 5.6, 1.3, 1.30, 200.0],
    [14.0, 4.0, 2.9, 1.35, 210.0],
    [16.5, 2.8, 3.4, 1.10, 200.0],
    [19.5, 3.4, 0.8, 1.20, 190.0],
    [21.2, 3.6, -2.4, 1.40, 170.0],
    [26.0, 4.5, 0.0, 1.25, 180.0],
    [32.0, 4.5, 0.0, 1.25, 180.0],
    [35.0, 2.6, 0.3, 1.55, 185.0],
    [38.0, 2.0, -0.2, 0.90, 180.0],
    [41.5, 5.0, -1.0, 1.80, 165.0],
    [45.5, 8.0, 1.0, 1.20, 190.0],
    [49.5, 6.0, -1.9, 1.00, 170.0],
    [53.5, 4.0, 1.0, 1.60, 185.0],
    [57.0, 3.2, 0.6, 1.15, 180.0],
    [60.0, 3.0, 0.35, 1.00, 180.0],
])
# Keyframes that must not move (the 6 s hover) and ones perturbed less (the first 3 s).
_HOVER = (10, 11)


@dataclass(frozen=True, slots=True)
class Trajectory:
    """A drone flight. Build with :func:`default_trajectory` or :func:`trajectory_from_samples`.

    :param times_s: ``(N,)`` knot times, s since t0 (strictly increasing, first = 0).
    :param positions_m: ``(N, 3)`` world positions at the knots.
    :param yaw_rad: ``(N,)`` yaw at the knots (default flight), or None when ``quats_xyzw`` is given.
    :param quats_xyzw: ``(N, 4)`` recorded attitudes (file trajectories), or None.
    :param period_s: the flight repeats after this many seconds.
    :param source: ``"default"`` or the file name.
    """

    times_s: np.ndarray
    positions_m: np.ndarray
    yaw_rad: np.ndarray | None
    quats_xyzw: np.ndarray | None
    period_s: float
    source: str
    _spline: Any = field(init=False, repr=False, compare=False)
    _slerp: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        periodic = self.quats_xyzw is None
        if periodic:
            spline = CubicHermiteSpline(self.times_s, self.positions_m, _catmull_rom_tangents(self.times_s, self.positions_m),
                                        axis=0)
        else:
            spline = CubicSpline(self.times_s, self.positions_m, axis=0, bc_type="not-a-knot")
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_slerp", None if periodic else Slerp(self.times_s, Rotation.from_quat(self.quats_xyzw)))

    def _local(self, t_s: np.ndarray | float) -> np.ndarray:
        """Map time since t0 into the knot range: periodic (default) or ping-pong (recorded)."""
        if self.quats_xyzw is None:
            return np.mod(t_s, self.period_s)
        return self.period_s - np.abs(np.mod(t_s, 2 * self.period_s) - self.period_s)

    def position(self, t_s: np.ndarray | float) -> np.ndarray:
        """``(..., 3)`` world position (m) at ``t_s`` (s since t0)."""
        return self._spline(self._local(t_s))

    def velocity(self, t_s: np.ndarray | float) -> np.ndarray:
        """``(..., 3)`` world velocity (m/s) (sign-flipped on the return leg of a recorded flight)."""
        v = self._spline(self._local(t_s), 1)
        if self.quats_xyzw is not None:
            back = (np.mod(t_s, 2 * self.period_s) > self.period_s)
            v = np.where(np.asarray(back)[..., None], -v, v)
        return v

    def rotation(self, t_s: np.ndarray | float) -> Rotation:
        """Attitude ``R_world_phantom`` at ``t_s`` (always a vector Rotation)."""
        tm = np.atleast_1d(self._local(t_s))
        if self._slerp is not None:
            return self._slerp(np.clip(tm, self.times_s[0], self.times_s[-1]))
        h = 0.125
        acc = (self._spline(np.mod(tm + h, self.period_s), 1) - self._spline(np.mod(tm - h, self.period_s), 1)) / (2 * h)
        yaw = np.interp(tm, self.times_s, np.unwrap(self.yaw_rad))
        thrust = acc + [0, 0, GRAVITY_M_S2]
        z = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
        xh = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
        y = np.cross(z, xh)
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        x = np.cross(y, z)
        return Rotation.from_matrix(np.stack([x, y, z], axis=2))

    def pose(self, t_s: float) -> np.ndarray:
        """``T_world_phantom`` (4x4) at ``t_s``."""
        T = np.eye(4)
        T[:3, :3] = self.rotation(t_s).as_matrix()[0]
        T[:3, 3] = self.position(t_s)
        return T

    def poses(self, t_s: np.ndarray) -> np.ndarray:
        """``(N, 4, 4)`` poses at ``(N,)`` times."""
        t_s = np.asarray(t_s, np.float64)
        T = np.tile(np.eye(4), (len(t_s), 1, 1))
        T[:, :3, :3] = self.rotation(t_s).as_matrix()
        T[:, :3, 3] = self.position(t_s)
        return T


def _catmull_rom_tangents(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Periodic Catmull-Rom tangents (knot ``n`` repeats knot 0); zero where a keyframe repeats
    a neighbour (a hover)."""
    n = len(t) - 1
    period = t[n] - t[0]
    m = np.zeros_like(p)
    for i in range(n + 1):
        a, ta = (i - 1, t[i - 1]) if i > 0 else (n - 1, t[n - 1] - period)
        b, tb = (i + 1, t[i + 1]) if i < n else (1, t[1] + period)
        if np.allclose(p[i], p[a]) or np.allclose(p[i], p[b]):
            continue
        m[i] = (p[b] - p[a]) / (tb - ta)
    return m


def default_trajectory(*, seed: int, jitter_m: float = 0.15, speed_scale: float = 1.0) -> Trajectory:
    """The default flight, keyframes perturbed by ``N(0, jitter_m)`` from ``seed`` (first 3 s by a
    quarter of it, the hover not at all), flown ``speed_scale`` times faster."""
    kf = DEFAULT_KEYFRAMES.copy()
    rng = np.random.default_rng([int(seed), 7001])
    jit = rng.normal(0.0, jitter_m, (len(kf), 3))
    jit[:3] *= 0.25
    jit[list(_HOVER)] = 0.0
    jit[-1] = jit[0]  # periodic
    kf[:, 1:4] += jit
    kf[:, 3] = np.clip(kf[:, 3], 0.6, 2.6)
    return Trajectory(kf[:, 0] / speed_scale, kf[:, 1:4], np.deg2rad(kf[:, 4]), None,
                      60.0 / speed_scale, "default")


def trajectory_from_samples(times_s: np.ndarray, positions_m: np.ndarray, quats_xyzw: np.ndarray, *,
                            source: str) -> Trajectory:
    """A recorded trajectory re-centred and uniformly scaled into :data:`FLIGHT_BOX_M`.

    :param times_s: ``(N,)`` sample times (any origin, s); sorted and de-duplicated here.
    :param positions_m: ``(N, 3)`` positions in the recording's own frame (z up assumed).
    :param quats_xyzw: ``(N, 4)`` attitudes.
    :raises SimError: fewer than 4 samples, non-finite values or no time span.
    """
    t = np.asarray(times_s, np.float64)
    p = np.asarray(positions_m, np.float64)
    q = np.asarray(quats_xyzw, np.float64)
    if len(t) < 4 or p.shape != (len(t), 3) or q.shape != (len(t), 4):
        raise SimError(f"trajectory {source}: expected >= 4 samples of t, xyz, quaternion, found {len(t)}")
    if not (np.isfinite(t).all() and np.isfinite(p).all() and np.isfinite(q).all()):
        raise SimError(f"trajectory {source}: found non-finite values")
    order = np.argsort(t, kind="stable")
    t, p, q = t[order], p[order], q[order]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, p, q = t[keep], p[keep], q[keep]
    if len(t) < 4 or t[-1] - t[0] <= 0:
        raise SimError(f"trajectory {source}: expected a positive time span, found {t[-1] - t[0]:.3f} s")
    norms = np.linalg.norm(q, axis=1, keepdims=True)
    if (norms < 1e-6).any():
        raise SimError(f"trajectory {source}: found a zero quaternion")
    q = q / norms
    lo, hi = p.min(axis=0), p.max(axis=0)
    box = np.asarray(FLIGHT_BOX_M)
    span = np.maximum(hi - lo, 1e-6)
    scale = min(1.0, float(np.min((box[:, 1] - box[:, 0]) / span)))  # shrink to fit, never enlarge
    centre_in = (lo + hi) / 2
    centre_out = box.mean(axis=1)
    p = (p - centre_in) * scale + centre_out
    t = t - t[0]
    return Trajectory(t, p, None, q, float(t[-1]), source)
