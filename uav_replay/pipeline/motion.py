"""Motion-based clock offsets: the lag that best aligns a sensor's track with the VICON truth.

A sensor stamps a measurement of the drone at ``stamp = capture + offset`` (its clock offset to
the host clock, on which VICON is). Given the measured track ``m_i`` at stamps ``t_i`` (box
centres in px for a camera, cluster centres in m for the lidar) and the truth ``r(t)`` expressed
the same way (VICON projected into the camera, or moved into the lidar frame), the offset is::

    o* = argmin_o  sum_i rho(m_i - b - r(t_i - o)),    b = constant bias (box centre vs body origin)

searched on a grid of candidate lags with a robust cost (median absolute residual after the
median bias), then refined by Gauss-Newton on the inliers. Precision: the Gauss-Newton standard
error ``s / sqrt(sum |dr/dt|^2)`` with ``s`` the inlier residual scatter - it is small when the
drone moves fast across the view and large when it hovers (no motion, no information).

Two results are no estimate and are refused (``ok`` False, a ``reason``, no offset): an optimum
on the edge of the searched range (the cost still falls outside it: the true lag may be anywhere
beyond, or the track is not the drone's at all), and a track that does not follow the truth
(:func:`fraction_inside`: too few of its points inside the drone's projected VICON box at the
fitted lag; issue #18's RGB track, on a lamp for the whole flight, gave "-200.00 +- 34.88 ms").

Pure numpy: no file I/O. Time in integer ns at the interface, seconds inside the maths.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from uav_replay.geometry import transform_points


@dataclass(frozen=True, slots=True)
class MotionParams:
    """Tuning of :func:`estimate_motion_offset`.

    :param min_lag_ms: / :param max_lag_ms: searched offsets, ms (``[min, max]``).
    :param step_ms: grid step of the coarse search, ms.
    :param inlier_k: inliers have ``|residual| <= inlier_k * 1.4826 * MAD`` at the coarse optimum.
    :param min_scale: floor on that scale (measurement units; keeps a perfect track usable).
    :param min_samples: fewer usable samples than this: no estimate (``ok`` False).
    :param iterations: Gauss-Newton refinements.
    :param block_gap_s: / :param block_s: the jackknife's blocks of consecutive samples: a new
        block after a gap over ``block_gap_s`` or once a block spans ``block_s``, s.
    :param min_follow_fraction: see :func:`refuse_unfollowed` (0 = never refused).
    """

    min_lag_ms: float = -200.0
    max_lag_ms: float = 200.0
    step_ms: float = 1.0
    inlier_k: float = 3.0
    min_scale: float = 1e-3
    min_samples: int = 10
    iterations: int = 5
    block_gap_s: float = 0.25
    block_s: float = 0.5
    # A camera track is the drone's when at least this fraction of its box centres lie inside the
    # drone's projected VICON box at the fitted lag; a correct detection's centre always does, so
    # half leaves room for a track that lost the drone for a while and found it again.
    min_follow_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not self.max_lag_ms > self.min_lag_ms or not self.step_ms > 0 or self.min_samples < 3:
            raise ValueError(f"expected min_lag_ms < max_lag_ms, step_ms > 0, min_samples >= 3, found "
                             f"{self.min_lag_ms}, {self.max_lag_ms}, {self.step_ms}, {self.min_samples}")


@dataclass(frozen=True, slots=True)
class MotionOffset:
    """Result of :func:`estimate_motion_offset`.

    :param offset_ns: estimated ``stamp - capture`` of the measured sensor, ns (0 when not ``ok``).
    :param precision_ns: one-sigma standard error of ``offset_ns``, ns (inf when not ``ok``).
    :param samples: measurements usable at every candidate lag; :param inliers: used in the fit.
    :param residual_rms: inlier residual RMS after bias and offset (measurement units).
    :param bias: ``(D,)`` mean bias ``measurement - truth`` over the fit (measurement units).
    :param lags_ns: / :param cost: the coarse search: candidate offsets and their robust cost.
    :param at_bound: the optimum is on the edge of the searched range (the true offset may be
        outside): then ``ok`` is False and there is no offset.
    :param reason: why there is no estimate (``ok`` False), else "".
    :param follow_fraction: fraction of the track inside the drone's projected truth box at the
        fitted lag (NaN: not tested, e.g. the lidar, whose track is gated by the truth already).
    """

    ok: bool
    offset_ns: int
    precision_ns: float
    samples: int
    inliers: int
    residual_rms: float
    bias: np.ndarray
    lags_ns: np.ndarray = field(repr=False)
    cost: np.ndarray = field(repr=False)
    at_bound: bool = False
    reason: str = ""
    follow_fraction: float = float("nan")


def _interp(t_s: np.ndarray, ref_t_s: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t_s, ref_t_s, ref[:, d]) for d in range(ref.shape[1])], axis=1)


def _failed(reason: str, n: int, dim: int) -> MotionOffset:
    return MotionOffset(False, 0, float("inf"), n, 0, float("nan"), np.full(dim, np.nan), np.zeros(0), np.zeros(0),
                        False, reason)


def estimate_motion_offset(meas_t_ns: np.ndarray, meas: np.ndarray, ref_t_ns: np.ndarray, ref: np.ndarray, *,
                           ref_basis: np.ndarray | None = None, params: MotionParams = MotionParams()) -> MotionOffset:
    """Offset of a measured track's stamps against a reference (truth) track.

    :param meas_t_ns: ``(N,)`` int64 stamps of the measurements (the sensor's clock), ns.
    :param meas: ``(N, D)`` measurements (e.g. box centres ``[u, v]`` px).
    :param ref_t_ns: ``(M,)`` int64 increasing stamps of the reference (host clock), ns.
    :param ref: ``(M, D)`` the reference in the same space and units as ``meas``.
    :param ref_basis: ``(M, K)`` optional regressors at the reference stamps on which the bias
        ``measurement - reference`` may depend linearly (e.g. the image scale ``f / z``: a point
        off the body origin by a fixed distance shifts the box centre by that many px per m).
        None: a constant bias.
    :returns: :class:`MotionOffset`; ``ok`` False (with ``reason``) when too few samples overlap.
    """
    mt = np.asarray(meas_t_ns, np.int64).reshape(-1)
    rt = np.asarray(ref_t_ns, np.int64).reshape(-1)
    r = np.asarray(ref, np.float64).reshape(len(rt), -1)
    # no measurements at all (a lidar that never saw the drone): an empty track of the truth's dimension
    m = np.asarray(meas, np.float64).reshape(len(mt), -1) if len(mt) else np.zeros((0, r.shape[1]))
    if m.shape[1] != r.shape[1]:
        raise ValueError(f"expected measurements and reference of the same dimension, found {m.shape[1]} "
                         f"and {r.shape[1]}")
    basis = None
    if ref_basis is not None:
        basis = np.asarray(ref_basis, np.float64)
        basis = basis.reshape(len(basis), -1)
        if len(basis) != len(rt):
            raise ValueError(f"expected one ref_basis row per reference sample ({len(rt)}), found {len(basis)}")
    if len(rt) > 1 and np.any(np.diff(rt) <= 0):
        raise ValueError("expected strictly increasing reference stamps, found a repeat or a step back")
    p = params
    dim = m.shape[1]
    if len(rt) < 2:
        return _failed(f"expected at least 2 reference samples, found {len(rt)}", 0, dim)
    t0 = int(rt[0])
    rts = (rt - t0) / 1e9
    mts = (mt - t0) / 1e9
    lo_s, hi_s = p.min_lag_ms / 1e3, p.max_lag_ms / 1e3
    # Usable at every lag: t - o inside the reference for all o in [lo, hi].
    use = np.isfinite(m).all(axis=1) & (mts - hi_s >= rts[0]) & (mts - lo_s <= rts[-1])
    mts, m = mts[use], m[use]
    n = len(mts)
    if n < p.min_samples:
        return _failed(f"expected at least {p.min_samples} measurements inside the truth's time span, found {n}",
                       n, dim)
    lags_s = np.arange(lo_s, hi_s + 1e-12, p.step_ms / 1e3)
    cost = np.empty(len(lags_s))
    for k, o in enumerate(lags_s):
        res = m - _interp(mts - o, rts, r)
        res -= np.median(res, axis=0)
        cost[k] = float(np.median(np.linalg.norm(res, axis=1)))
    k0 = int(np.argmin(cost))
    o = float(lags_s[k0])
    res = m - _interp(mts - o, rts, r)
    res -= np.median(res, axis=0)
    scale = max(1.4826 * float(np.median(np.linalg.norm(res, axis=1))), p.min_scale)
    inl = np.linalg.norm(res, axis=1) <= p.inlier_k * scale
    if inl.sum() < p.min_samples:
        return _failed(f"expected at least {p.min_samples} inliers, found {int(inl.sum())}", n, dim)
    # Gauss-Newton on (offset, bias) over the inliers; r(t - o) moves by -v * d_o. The bias is
    # linear in [1, basis(t - o)] per axis; the offset's Jacobian is taken orthogonal to it.
    vel = np.gradient(r, rts, axis=0)
    mi, ti = m[inl], mts[inl]
    scale_r = max(float(np.sum(r * r)) / r.size, 1.0)

    def fit(o_s: float, t: np.ndarray, y_meas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pred = _interp(t - o_s, rts, r)
        A = np.ones((len(t), 1))
        if basis is not None:
            A = np.column_stack([A, _interp(t - o_s, rts, basis)])
        y = y_meas - pred
        coef = np.linalg.lstsq(A, y, rcond=None)[0]
        v = _interp(t - o_s, rts, vel)
        vc = v - A @ np.linalg.lstsq(A, v, rcond=None)[0]
        return y - A @ coef, vc, (A @ coef).mean(axis=0)

    def refine(o_s: float, t: np.ndarray, y_meas: np.ndarray) -> float | None:
        for _ in range(p.iterations):
            e, vc, _ = fit(o_s, t, y_meas)
            den = float(np.sum(vc * vc))
            if den <= 1e-12 * len(vc) * scale_r:  # rounding of a still truth
                return None
            step = -float(np.sum(vc * e)) / den
            o_s = float(np.clip(o_s + step, lo_s, hi_s))
            if abs(step) < 1e-7:
                break
        return o_s

    o = refine(o, ti, mi)
    if o is None:
        return _failed("expected the truth to move during the measurements, found it still", n, dim)
    e, vc, bias = fit(o, ti, mi)
    n_bias = 1 if basis is None else 1 + basis.shape[1]
    dof = max(e.size - dim * n_bias - 1, 1)
    s2 = float(np.sum(e * e)) / dof
    precision_s = float(np.sqrt(s2 / max(float(np.sum(vc * vc)), 1e-300)))
    # The Gauss-Newton error assumes independent residuals. They are not: a box or a cluster is
    # off the truth by an amount that lasts (a pose, a cut through the drone), and a lidar sees
    # the drone in a few passes through its plane. A jackknife over blocks of consecutive samples
    # measures what that does to the offset (it was 10-100x the Gauss-Newton figure for a lidar
    # on 15 s); the precision reported is the larger of the two.
    blocks = _blocks(ti, gap_s=p.block_gap_s, max_s=p.block_s)
    n_blocks = int(blocks[-1]) + 1  # numbered in time order
    if n_blocks >= 3:
        loo = [refine(o, ti[blocks != b], mi[blocks != b]) for b in range(n_blocks)]
        loo = np.array([x for x in loo if x is not None])
        if len(loo) >= 3:
            jk = float(np.sqrt((len(loo) - 1) / len(loo) * np.sum((loo - loo.mean()) ** 2)))
            precision_s = max(precision_s, jk)
    if k0 in (0, len(lags_s) - 1):
        bound_ms = (p.min_lag_ms if k0 == 0 else p.max_lag_ms)
        return MotionOffset(False, 0, float("inf"), n, int(inl.sum()), float("nan"), np.full(dim, np.nan),
                            np.round(lags_s * 1e9).astype(np.int64), cost, True,
                            f"the best lag is the search bound ({bound_ms:+.0f} ms): the true one may lie beyond "
                            f"it, or the track is not the drone's; no estimate")
    return MotionOffset(True, int(round(o * 1e9)), precision_s * 1e9, n, int(inl.sum()),
                        float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), bias, np.round(lags_s * 1e9).astype(np.int64),
                        cost, False, "")


def fraction_inside(points_px: np.ndarray, boxes_xyxy_px: np.ndarray, *, min_half_px: float = 4.0) -> float:
    """Fraction of ``points_px`` ``(N, 2)`` inside their box ``(N, 4)`` ``[x1, y1, x2, y2]`` px (a NaN
    box, the drone not in view, counts as outside); boxes are grown to at least ``min_half_px``
    half size. 0 for no points."""
    pts = np.asarray(points_px, np.float64).reshape(-1, 2)
    b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
    if len(pts) != len(b):
        raise ValueError(f"expected one box per point, found {len(b)} boxes for {len(pts)} points")
    if not len(pts):
        return 0.0
    c, half = (b[:, :2] + b[:, 2:]) / 2, np.maximum((b[:, 2:] - b[:, :2]) / 2, min_half_px)
    with np.errstate(invalid="ignore"):
        inside = np.all(np.abs(pts - c) <= half, axis=1)
    return float(np.count_nonzero(inside)) / len(pts)


def refuse_unfollowed(result: MotionOffset, follow_fraction: float, *,
                      params: MotionParams = MotionParams()) -> MotionOffset:
    """``result`` with its :func:`fraction_inside` recorded; refused (no estimate) when that is
    below ``params.min_follow_fraction``: the track is not the drone's."""
    out = replace(result, follow_fraction=float(follow_fraction))
    if not follow_fraction < params.min_follow_fraction:
        return out
    why = (f"the track follows the drone's projected VICON box in {100 * follow_fraction:.0f} % of its samples "
           f"(expected >= {100 * params.min_follow_fraction:.0f} %): it is not on the drone; no estimate")
    reason = f"{result.reason}; {why}" if result.reason else why
    return replace(out, ok=False, offset_ns=0, precision_ns=float("inf"), reason=reason)


def _blocks(t_s: np.ndarray, *, gap_s: float, max_s: float) -> np.ndarray:
    """Block number of each sample (time order): a new block after a gap over ``gap_s`` or once a
    block spans ``max_s``."""
    out = np.zeros(len(t_s), np.int64)
    b, start = 0, None
    for i, t in enumerate(np.asarray(t_s, np.float64)):
        if start is None:
            start = t
        elif t - t_s[i - 1] > gap_s or t - start > max_s:
            b, start = b + 1, t
        out[i] = b
    return out


def project_points_px(points_world_m: np.ndarray, *, K: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """Pinhole projection of world points: ``(N, 3)`` m -> ``(N, 2)`` ``[u, v]`` px (NaN behind the camera).

    :param K: ``(3, 3)`` camera matrix, px. :param T_world_cam: ``(4, 4)`` optical frame in world.
    """
    pc = transform_points(np.linalg.inv(T_world_cam), np.asarray(points_world_m, np.float64).reshape(-1, 3))
    uvw = pc @ np.asarray(K, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    uv[pc[:, 2] <= 1e-6] = np.nan
    return uv


def project_box_centres_px(T_world_drone: np.ndarray, *, half_extents_m: np.ndarray, K: np.ndarray,
                           T_world_cam: np.ndarray, centre_m: np.ndarray | None = None,
                           shape: str = "box") -> np.ndarray:
    """Centre of the image box around each drone pose's 3D box: what a detector's box centre sees.

    The projected body origin is off the detected box's centre by an amount that changes with the
    view (perspective, attitude), and a changing bias aliases into the lag; the centre of the
    projected box of the drone's extent follows the detection closely.

    :param T_world_drone: ``(N, 4, 4)`` drone poses. :param half_extents_m: ``(3,)`` half sizes
        along the drone's x, y, z, m. :param centre_m: ``(3,)`` the box's centre in the body frame
        (None: the origin).
    :param shape: ``"box"`` (the 8 corners) or ``"cylinder"``: the body is round in plan (a
        quadcopter's rotor tips), an ellipse of semi-axes ``half_extents_m[:2]`` at the top and the
        bottom. A box's corners stick out 41 % past a round airframe when it turns 45 degrees, so its
        projected centre swings with the heading; the RGB detector bounds the whole airframe, and
        the cylinder took the RGB lag error from -5.1..-1.6 ms to -2.7..+0.2 ms (6 recordings).
    :returns: ``(N, 2)`` ``[u, v]`` px; NaN where a point is behind the camera.
    """
    T = np.asarray(T_world_drone, np.float64).reshape(-1, 4, 4)
    h = np.asarray(half_extents_m, np.float64).reshape(3)
    if shape == "box":
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float64) * h
    elif shape == "cylinder":
        a = np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False)
        ring = np.column_stack([h[0] * np.cos(a), h[1] * np.sin(a)])
        corners = np.concatenate([np.column_stack([ring, np.full(len(a), z)]) for z in (-h[2], h[2])])
    else:
        raise ValueError(f"expected shape 'box' or 'cylinder', found {shape!r}")
    if centre_m is not None:
        corners = corners + np.asarray(centre_m, np.float64).reshape(3)
    pw = np.einsum("nij,kj->nki", T[:, :3, :3], corners) + T[:, None, :3, 3]
    uv = project_points_px(pw.reshape(-1, 3), K=K, T_world_cam=T_world_cam).reshape(len(T), len(corners), 2)
    return (uv.min(axis=1) + uv.max(axis=1)) / 2
