"""One time base for every stream: the host clock, onto which sensor stamps are mapped.

Three clocks exist (DESIGN.md section 5): a sensor's ``header.stamp``, the MCAP ``log_time``
(host receive time) and the common clock (host time of capture). :class:`TimeMode` picks which
one a consumer sees; ``corrected`` (the default) maps each sensor's stamps onto the host clock::

    stamp = capture + offset + drift_ppm * 1e-6 * (capture - t_ref)
    log   = capture + latency,            latency = floor + jitter, jitter >= 0

so ``y = log - stamp = latency - offset - drift_ppm * 1e-6 * (capture - t_ref)``: a line (slope
``-drift``, intercept ``floor - offset``) with every sample on or above it. The estimator fits
the *lower envelope* of ``y`` against host time: the linear programme "maximise the line at the
mean time, subject to every sample lying on or above it", whose optimum is the edge of the
samples' lower convex hull that spans the mean time (exact, O(n) on time-ordered samples,
insensitive to how heavy the jitter tail is). A sensor whose clock jumps is split into segments
where its window floors step by more than ``ClockParams.jump_threshold_ms``; each is fitted alone.

Latency or clock? A step in ``log - stamp`` has two physical causes that ``y`` alone cannot tell
apart: the stamps jumped (a clock jump: the stamp sequence moves against the host and stays) or
the log times did (a latency change: the iPhone's exposure grew at lights-out and its mid-exposure
stamp is sent at the exposure's end; a network hiccup). The stamps' own cadence can: a periodic
sensor stamps on a grid of its period ``p``, and a clock jump ``J`` moves that grid's phase by ``J``
(mod ``p``), while a latency change leaves it in place (network) or moves it by a different amount
(half the exposure growth, while ``y`` steps by the other half). :func:`classify_step` compares the
grid's phase shift across the step (circular mean over ``window_s`` on each side) with the shift a
clock jump of that size would make: equal within ``max(0.3 ms, 0.1 p)``: a clock jump (new
segment, new offset); different: a latency step (new segment for the floor, the offset carried
over so the host map stays continuous, reported as a latency step, not a jump). Conservative: a
latency step of a whole number of periods, or a stream whose phase cannot be read (mixed cadences,
stamps jittering by more than ``p / 4``) is called a clock jump.

Identifiability: only ``floor - offset`` is observable. VICON is the reference (offset 0, stamps
on the host clock), so its intercept is its latency floor. A sensor's offset is reported
*assuming its latency floor equals VICON's* unless ``[clock.<sensor>] latency_floor_ms`` gives
the floor: estimated offset = true offset - (floor_sensor - floor_vicon). Drift is measured
against the host (``log_time``) clock directly and needs no such assumption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Mapping

import numpy as np

from uav_replay.replay.stamp_index import StampCache, stamp_index
from uav_replay.schemas.contract import DEFAULT_CONTRACT, SENSOR_HOST, SENSOR_VICON, Contract, Role


# Streams whose stamps feed a clock fit: the periodic sensor streams (no CameraInfo, truth, tf).
FIT_ROLES: tuple[Role, ...] = (Role.RGB_IMAGE, Role.RGB_EXPOSURE, Role.THERMAL_IMAGE, Role.LIDAR,
                               Role.VICON_DRONE, Role.VICON_RIG)
REFERENCE_SENSOR = SENSOR_VICON


class TimeMode(str, Enum):
    """Which clock a replay uses for a message's time."""

    LOG = "log"              # MCAP log_time (host receive time, includes transport latency)
    HEADER = "header"        # header.stamp as recorded (each sensor's own clock)
    CORRECTED = "corrected"  # header.stamp mapped onto the host clock (offset + drift)


@dataclass(frozen=True, slots=True)
class ClockParams:
    """Estimator settings.

    :param window_s: length of the windows whose floors are compared to find clock jumps, s.
    :param jump_threshold_ms: a floor step between adjacent windows larger than this is a jump.
    :param min_samples: fewer samples than this: no fit (offset/drift reported as NaN, identity map).
    """

    window_s: float = 0.5
    jump_threshold_ms: float = 3.0
    min_samples: int = 8


@dataclass(frozen=True, slots=True)
class ClockOverride:
    """Per-sensor values from a config file's ``[clock.<sensor>]``; None = estimate it."""

    offset_ms: float | None = None
    drift_ppm: float | None = None
    latency_floor_ms: float | None = None


@dataclass(frozen=True, slots=True)
class LineFit:
    """A lower-envelope line ``y = intercept + slope * (x - x_ref)`` (x, y in ns).

    :param slope: dimensionless (ns per ns).
    :param intercept_ns: line value at ``x_ref``.
    :param slope_se: standard error of ``slope`` from the scatter of window floors about the line.
    """

    slope: float
    intercept_ns: float
    slope_se: float
    n: int


@dataclass(frozen=True, slots=True)
class ClockSegment:
    """One stretch of a sensor clock with constant offset and drift.

    :param start_log_ns: host (log) time from which the segment applies; the first one is -inf-like.
    :param start_stamp_ns: first sensor stamp of the segment (to select a segment from a stamp alone).
    :param offset_ns: stamp - capture at ``t_ref_ns``.
    :param drift_ppm: stamp clock rate minus host rate, parts per million.
    :param intercept_ns: raw lower-envelope value of ``log - stamp`` at ``t_ref_ns``.
    """

    start_log_ns: int
    start_stamp_ns: int
    offset_ns: float
    drift_ppm: float
    intercept_ns: float
    drift_se_ppm: float = math.nan
    n: int = 0


@dataclass(frozen=True, slots=True)
class ClockFit:
    """One sensor's (or, in ``check``, one stream's) clock: what the report shows and the map.

    :param offset_ms: sensor clock minus host clock at ``t_ref_ns`` (first segment), ms.
    :param drift_ppm: sensor clock rate error against the host clock, ppm (first segment).
    :param drift_se_ppm: its standard error, ppm (NaN when too few windows to tell).
    :param floor_ms: lower envelope of ``log - stamp`` at ``t_ref_ns`` (= latency floor - offset), ms.
    :param t_ref_ns: host time at which offsets are expressed (default: the recording's start).
    :param jumps: ``(host_ns, jump_ms)`` per detected clock jump (the stamp's step, ms).
    :param latency_steps: ``(host_ns, step_ms)`` per step of ``log - stamp`` that the stamps'
        cadence attributes to a latency change (``step_ms`` > 0: latency grew); not clock jumps.
    :param origin: ``"estimated"``, ``"config"``, ``"reference"`` or ``"none"`` (too few samples).
    """

    name: str
    offset_ms: float
    drift_ppm: float
    drift_se_ppm: float
    floor_ms: float
    n: int
    t_ref_ns: int
    segments: tuple[ClockSegment, ...] = ()
    jumps: tuple[tuple[int, float], ...] = ()
    origin: str = "estimated"
    latency_steps: tuple[tuple[int, float], ...] = ()

    def segment_for(self, stamp_ns: int, *, log_time_ns: int | None = None) -> ClockSegment | None:
        """The segment in force; by host time when ``log_time_ns`` is given, else by stamp."""
        if not self.segments:
            return None
        chosen = self.segments[0]
        for seg in self.segments[1:]:
            if log_time_ns is not None:
                if log_time_ns >= seg.start_log_ns:
                    chosen = seg
            elif stamp_ns >= seg.start_stamp_ns:
                chosen = seg
        return chosen

    def to_host_ns(self, stamp_ns: int, *, log_time_ns: int | None = None) -> int:
        """Map a sensor stamp (ns) onto the host clock: the capture time, ns.

        :param log_time_ns: the message's log time; picks the clock segment by host time
            (unambiguous after a backward clock jump). None: picked by stamp.
        """
        seg = self.segment_for(stamp_ns, log_time_ns=log_time_ns)
        if seg is None:
            return int(stamp_ns)
        rel = int(stamp_ns) - self.t_ref_ns - seg.offset_ns
        return int(round(self.t_ref_ns + rel / (1.0 + seg.drift_ppm * 1e-6)))

    def to_host_array(self, stamp_ns: np.ndarray, log_time_ns: np.ndarray | None = None) -> np.ndarray:
        """Vectorised :meth:`to_host_ns` over ``(N,) int64`` stamps -> ``(N,) int64`` host ns."""
        stamp = np.asarray(stamp_ns, np.int64)
        if not self.segments:
            return stamp.copy()
        key = stamp if log_time_ns is None else np.asarray(log_time_ns, np.int64)
        starts = np.array([s.start_stamp_ns if log_time_ns is None else s.start_log_ns
                           for s in self.segments[1:]], np.int64)
        idx = np.searchsorted(starts, key, side="right") if len(starts) else np.zeros(len(stamp), np.int64)
        off = np.array([s.offset_ns for s in self.segments])[idx]
        rate = 1.0 + np.array([s.drift_ppm for s in self.segments])[idx] * 1e-6
        rel = (stamp - self.t_ref_ns).astype(np.float64) - off
        return self.t_ref_ns + np.round(rel / rate).astype(np.int64)


def identity_fit(name: str, *, t_ref_ns: int = 0, origin: str = "none", n: int = 0) -> ClockFit:
    """A clock that maps stamps unchanged (the reference, or a sensor with too few samples)."""
    seg = ClockSegment(start_log_ns=-(2**62), start_stamp_ns=-(2**62), offset_ns=0.0, drift_ppm=0.0,
                       intercept_ns=math.nan, n=n)
    nan = math.nan if origin == "none" else 0.0
    return ClockFit(name, nan, nan, math.nan, math.nan, n, t_ref_ns, (seg,), (), origin)


def fit_lower_envelope(x_ns: np.ndarray, y_ns: np.ndarray, *, x_ref_ns: float, window_ns: float) -> LineFit:
    """Lower-envelope line of the points ``(x, y)``: every point on or above it, highest at mean(x).

    This is the linear programme of clock-skew estimation (Moon et al. 1999); its optimum is the
    edge of the lower convex hull spanning ``mean(x)``. A single distinct x gives slope 0.

    :param x_ns: ``(N,)`` host times, ns (any order). :param y_ns: ``(N,)`` ``log - stamp``, ns.
    :param x_ref_ns: where the intercept is expressed. :param window_ns: window for ``slope_se``.
    """
    x = np.asarray(x_ns, np.float64)
    y = np.asarray(y_ns, np.float64)
    n = len(x)
    if n == 0:
        raise ValueError("fit_lower_envelope needs at least one point")
    x0 = float(x.min())
    xs = (x - x0) * 1e-9  # seconds: conditions the hull
    ys = y * 1e-6         # ms
    hull = _lower_hull(xs, ys)
    xm = float(xs.mean())
    if len(hull) == 1 or xs.max() == xs.min():
        slope_s = 0.0
        k = int(np.argmin(ys))
        b0 = float(ys[k])
        ax = xs[k]
    else:
        hx, hy = xs[hull], ys[hull]
        j = int(np.clip(np.searchsorted(hx, xm, side="right") - 1, 0, len(hx) - 2))
        slope_s = float((hy[j + 1] - hy[j]) / (hx[j + 1] - hx[j]))
        b0, ax = float(hy[j]), float(hx[j])
    # back to ns: y_ms = b0 + slope_s * (x_s - ax); slope ns/ns = slope_s * 1e6 / 1e9
    slope = slope_s * 1e-3
    xr = (x_ref_ns - x0) * 1e-9
    intercept_ns = (b0 + slope_s * (xr - ax)) * 1e6
    se = _slope_se(xs, ys, slope_s, b0, ax, window_s=window_ns * 1e-9)
    return LineFit(slope, intercept_ns, se * 1e-3, n)


def _lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of ``(x, y)`` in increasing x (Andrew's monotone chain).

    The chain runs on Python floats (~3 ms per 1000 points). Past :data:`_QHULL_ABOVE` points (a
    VICON stream of 30 minutes) it runs only over the qhull vertices when qhull succeeds: importing
    ``scipy.spatial`` costs 0.4 s and 25 MB, which a recording of ordinary length should not pay.
    """
    cand = np.arange(len(x))
    if len(x) > _QHULL_ABOVE:
        try:
            from scipy.spatial import ConvexHull

            cand = np.unique(ConvexHull(np.column_stack([x, y])).vertices)
        except Exception:  # degenerate (collinear) input: qhull refuses it; the chain copes
            cand = np.arange(len(x))
    order = cand[np.lexsort((y[cand], x[cand]))]
    hull: list[int] = []
    hx: list[float] = []
    hy: list[float] = []
    for i, xi, yi in zip(order.tolist(), x[order].tolist(), y[order].tolist()):
        while len(hull) >= 2 and (hx[-1] - hx[-2]) * (yi - hy[-2]) - (hy[-1] - hy[-2]) * (xi - hx[-2]) <= 0:
            hull.pop()
            hx.pop()
            hy.pop()
        if hx and hx[-1] == xi:
            continue  # same x, higher y (lexsort put the lowest first)
        hull.append(i)
        hx.append(xi)
        hy.append(yi)
    return np.asarray(hull, np.int64)


_QHULL_ABOVE = 400_000


def _slope_se(xs: np.ndarray, ys: np.ndarray, slope_s: float, b0: float, ax: float, *, window_s: float) -> float:
    """Standard error of the slope from window floors' scatter about the line (NaN under 3 windows)."""
    if window_s <= 0 or len(xs) < 3:
        return math.nan
    r = ys - (b0 + slope_s * (xs - ax))
    w = np.floor(xs / window_s).astype(np.int64)
    order = np.lexsort((r, w))
    first = np.ones(len(order), bool)
    first[1:] = w[order][1:] != w[order][:-1]
    idx = order[first]
    if len(idx) < 3:
        return math.nan
    xw, rw = xs[idx], r[idx]
    sxx = float(((xw - xw.mean()) ** 2).sum())
    if sxx <= 0:
        return math.nan
    sigma = float(np.sqrt(((rw - rw.mean()) ** 2).sum() / (len(idx) - 2)))
    return sigma / math.sqrt(sxx)


def _segment_bounds(x: np.ndarray, y: np.ndarray, *, window_ns: float, threshold_ns: float) -> list[int]:
    """Split points (sorted by x) where the floor steps: returns start indices of segments after the first."""
    if len(x) < 4:
        return []
    w = np.floor((x - x[0]) / window_ns).astype(np.int64)
    change = np.flatnonzero(np.diff(w)) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(x)]])
    floors = np.minimum.reduceat(y, starts)
    cuts: list[int] = []
    for k in range(len(floors) - 1):
        step = floors[k + 1] - floors[k]
        if abs(step) <= threshold_ns:
            continue
        lo, hi = starts[k], ends[k + 1]
        seg = y[lo:hi]
        if step < 0:  # stamp jumped forward: first sample clearly below the earlier floor
            below = np.flatnonzero(seg < floors[k] - threshold_ns / 2)
            cut = lo + int(below[0]) if len(below) else starts[k + 1]
        else:         # stamp jumped back: after the last sample clearly below the later floor
            below = np.flatnonzero(seg < floors[k + 1] - threshold_ns / 2)
            cut = lo + int(below[-1]) + 1 if len(below) else starts[k + 1]
        if cuts and cut <= cuts[-1]:
            continue
        cuts.append(int(cut))
    return [c for c in cuts if 0 < c < len(x)]


def fit_clock(name: str, log_ns: np.ndarray, stamp_ns: np.ndarray, *, t_ref_ns: int,
              params: ClockParams = ClockParams(), floor_assumed_ns: float = 0.0,
              override: ClockOverride = ClockOverride()) -> ClockFit:
    """Fit one clock from samples ``(log_time, stamp)`` (ns, any order; pooled streams welcome).

    :param floor_assumed_ns: latency floor the sensor is taken to have (VICON's, by default), ns;
        ``offset = floor_assumed - intercept``. ``override.latency_floor_ms`` replaces it.
    :param override: config values; a given ``offset_ms`` / ``drift_ppm`` is used, not estimated.
    """
    log = np.asarray(log_ns, np.int64)
    stamp = np.asarray(stamp_ns, np.int64)
    if override.latency_floor_ms is not None:
        floor_assumed_ns = override.latency_floor_ms * 1e6
    if override.offset_ms is not None and override.drift_ppm is not None:
        seg = ClockSegment(-(2**62), -(2**62), override.offset_ms * 1e6, override.drift_ppm,
                           floor_assumed_ns - override.offset_ms * 1e6, n=len(log))
        return ClockFit(name, override.offset_ms, override.drift_ppm, 0.0, seg.intercept_ns * 1e-6,
                        len(log), t_ref_ns, (seg,), (), "config")
    if len(log) < params.min_samples:
        return identity_fit(name, t_ref_ns=t_ref_ns, n=len(log))
    order = np.argsort(log, kind="stable")
    log, stamp = log[order], stamp[order]
    x = (log - t_ref_ns).astype(np.float64)
    y = (log - stamp).astype(np.float64)
    window_ns = params.window_s * 1e9
    cuts = _segment_bounds(x, y, window_ns=window_ns, threshold_ns=params.jump_threshold_ms * 1e6)
    bounds = [0, *cuts, len(x)]
    segments: list[ClockSegment] = []
    jumps: list[tuple[int, float]] = []
    latency_steps: list[tuple[int, float]] = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        xs, ys = x[lo:hi], y[lo:hi]
        if override.drift_ppm is not None:  # fixed slope: intercept = min(y - slope x)
            slope = -override.drift_ppm * 1e-6
            line = LineFit(slope, float(np.min(ys - slope * xs)), 0.0, len(xs))
        else:
            line = fit_lower_envelope(xs, ys, x_ref_ns=0.0, window_ns=window_ns)
        drift = -line.slope * 1e6
        offset_ns = (override.offset_ms * 1e6 if override.offset_ms is not None
                     else floor_assumed_ns - line.intercept_ns)
        seg = ClockSegment(
            start_log_ns=-(2**62) if lo == 0 else int(log[lo]),
            start_stamp_ns=-(2**62) if lo == 0 else int(stamp[lo]),
            offset_ns=offset_ns, drift_ppm=drift, intercept_ns=line.intercept_ns,
            drift_se_ppm=line.slope_se * 1e6, n=len(xs))
        if segments:
            prev = segments[-1]
            at = seg.start_log_ns - t_ref_ns
            step_ms = float((seg.intercept_ns - seg.drift_ppm * 1e-6 * at)
                            - (prev.intercept_ns - prev.drift_ppm * 1e-6 * at)) * 1e-6
            if classify_step(log, stamp, lo, -step_ms * 1e6, window_ns=window_ns) == "latency":
                # the clock did not move: keep the host map continuous at the step's first stamp
                s_rel = float(stamp[lo] - t_ref_ns)
                host_rel = (s_rel - prev.offset_ns) / (1.0 + prev.drift_ppm * 1e-6)
                seg = replace(seg, offset_ns=s_rel - host_rel * (1.0 + seg.drift_ppm * 1e-6))
                latency_steps.append((seg.start_log_ns, step_ms))
            else:
                jumps.append((seg.start_log_ns, -step_ms))
        segments.append(seg)
    s0 = segments[0]
    origin = "config" if override.offset_ms is not None or override.drift_ppm is not None else "estimated"
    return ClockFit(name, s0.offset_ns * 1e-6, s0.drift_ppm, s0.drift_se_ppm, s0.intercept_ns * 1e-6,
                    len(log), t_ref_ns, tuple(segments), tuple(jumps), origin, tuple(latency_steps))


def _phase(stamp_ns: np.ndarray, origin_ns: int, period_ns: float) -> tuple[float, float]:
    """Circular mean phase of stamps on a grid of ``period_ns`` from ``origin_ns``: ``(ns, R)``,
    the phase in ``(-p/2, p/2]`` and the resultant length (1: every stamp on one grid)."""
    theta = 2 * np.pi * ((stamp_ns - origin_ns) % period_ns) / period_ns
    z = complex(np.cos(theta).mean(), np.sin(theta).mean())
    return float(np.angle(z)) / (2 * np.pi) * period_ns, abs(z)


def classify_step(log_ns: np.ndarray, stamp_ns: np.ndarray, at: int, stamp_step_ns: float, *,
                  window_ns: float) -> str:
    """``"clock"`` or ``"latency"``: what moved at a step of ``log - stamp`` (see the module note).

    :param log_ns: / :param stamp_ns: ``(N,) int64`` samples sorted by log time.
    :param at: index of the first sample after the step.
    :param stamp_step_ns: the stamps' step if it were a clock jump (``-(y_after - y_before)``), ns.
    :param window_ns: how far on each side (host time) the stamps' cadence is read.
    """
    t = int(log_ns[at])
    before = np.unique(stamp_ns[(log_ns >= t - window_ns) & (log_ns < t)])
    after = np.unique(stamp_ns[(log_ns >= t) & (log_ns < t + window_ns)])
    if len(before) < 4 or len(after) < 4:
        return "clock"
    period = float(np.median(np.concatenate([np.diff(before), np.diff(after)])))
    if period <= 0:
        return "clock"
    origin = int(before[0])
    phase_b, r_b = _phase(before, origin, period)
    phase_a, r_a = _phase(after, origin, period)
    if min(r_b, r_a) < 0.7:  # no single cadence to read (about p/4 of stamp jitter, or mixed streams)
        return "clock"
    moved = phase_a - phase_b
    mismatch = (moved - stamp_step_ns + period / 2) % period - period / 2
    return "clock" if abs(mismatch) <= max(0.3e6, 0.1 * period) else "latency"


@dataclass(frozen=True, slots=True)
class ClockModel:
    """Every sensor's clock plus the time mode; answers "what time is this message".

    :param sensors: sensor name (contract ``StreamSpec.sensor``) -> fit. Missing = identity map.
    """

    mode: TimeMode = TimeMode.CORRECTED
    sensors: Mapping[str, ClockFit] = field(default_factory=dict)
    contract: Contract = DEFAULT_CONTRACT
    t_ref_ns: int = 0

    def for_sensor(self, sensor: str) -> ClockFit:
        """The sensor's clock (identity when not fitted)."""
        fit = self.sensors.get(sensor)
        return fit if fit is not None else identity_fit(sensor, t_ref_ns=self.t_ref_ns)

    def sensor_of(self, topic: str) -> str | None:
        spec = self.contract.by_topic().get(topic)
        return spec.sensor if spec is not None else None

    def to_host_ns(self, sensor: str, stamp_ns: int, *, log_time_ns: int | None = None) -> int:
        """A sensor stamp on the host clock, ns (unchanged for the reference and unknown sensors)."""
        fit = self.sensors.get(sensor)
        return int(stamp_ns) if fit is None else fit.to_host_ns(stamp_ns, log_time_ns=log_time_ns)

    def time_ns(self, topic: str, stamp_ns: int | None, log_time_ns: int) -> int:
        """A message's time under :attr:`mode`, ns. A message without a stamp falls back to log time.

        The host (``/tf_static``) and topics outside the contract use their stamp in ``corrected``.
        """
        if self.mode is TimeMode.LOG or stamp_ns is None:
            return int(log_time_ns)
        if self.mode is TimeMode.HEADER:
            return int(stamp_ns)
        sensor = self.sensor_of(topic)
        if sensor is None or sensor == SENSOR_HOST:
            return int(stamp_ns)
        return self.to_host_ns(sensor, stamp_ns, log_time_ns=log_time_ns)


def fit_topics(contract: Contract) -> dict[str, str]:
    """``{topic: sensor}`` of the streams that feed clock fits (:data:`FIT_ROLES`)."""
    return {contract.topic(r): contract.spec(r).sensor for r in FIT_ROLES}


def clock_from_samples(samples: Mapping[str, tuple[np.ndarray, np.ndarray]], *, t_ref_ns: int,
                       mode: TimeMode = TimeMode.CORRECTED, contract: Contract = DEFAULT_CONTRACT,
                       overrides: Mapping[str, ClockOverride] | None = None,
                       params: ClockParams = ClockParams()) -> ClockModel:
    """Build a :class:`ClockModel` from pooled samples per sensor.

    :param samples: ``{sensor: (log_ns, stamp_ns)}``, ``(N,) int64`` each.
    :param overrides: ``{sensor: ClockOverride}`` from the config file.
    """
    overrides = dict(overrides or {})
    fits: dict[str, ClockFit] = {}
    floor_ref = 0.0
    if REFERENCE_SENSOR in samples and len(samples[REFERENCE_SENSOR][0]) >= params.min_samples:
        ref = fit_clock(REFERENCE_SENSOR, *samples[REFERENCE_SENSOR], t_ref_ns=t_ref_ns, params=params)
        floor_ref = ref.segments[0].intercept_ns
        fits[REFERENCE_SENSOR] = ClockFit(REFERENCE_SENSOR, 0.0, 0.0, 0.0, ref.floor_ms, ref.n, t_ref_ns,
                                          (identity_fit(REFERENCE_SENSOR).segments[0],), (), "reference")
    for sensor, (log, stamp) in samples.items():
        if sensor == REFERENCE_SENSOR:
            continue
        fits[sensor] = fit_clock(sensor, log, stamp, t_ref_ns=t_ref_ns, params=params,
                                 floor_assumed_ns=floor_ref,
                                 override=overrides.get(sensor, ClockOverride()))
    for sensor, ov in overrides.items():  # configured sensors with no samples still map stamps
        if sensor not in fits and ov.offset_ms is not None:
            fits[sensor] = fit_clock(sensor, np.empty(0, np.int64), np.empty(0, np.int64), t_ref_ns=t_ref_ns,
                                     override=ClockOverride(ov.offset_ms, ov.drift_ppm or 0.0))
    return ClockModel(mode, fits, contract, t_ref_ns)


def estimate_clock(source, *, mode: TimeMode = TimeMode.CORRECTED, contract: Contract | None = None,
                   overrides: Mapping[str, ClockOverride] | None = None, params: ClockParams = ClockParams(),
                   start_ns: int | None = None, end_ns: int | None = None,
                   t_ref_ns: int | None = None, cache: StampCache | bool | None = True) -> ClockModel:
    """Estimate every sensor's clock from a :class:`~uav_replay.replay.source.Source` (one pass,
    or none when the recording's stamps are held or cached: see
    :func:`~uav_replay.replay.stamp_index.stamp_index` for ``cache``).

    Reads only log times and serialized header stamps (no payload decoding). For ``log`` and
    ``header`` modes nothing is read.

    :param t_ref_ns: host time at which offsets are expressed; None = the first message's log time.
    :param start_ns: / :param end_ns: log-time window ``[start, end)``, ns; None = whole recording.
    """
    contract = contract or getattr(source, "contract", None) or DEFAULT_CONTRACT
    if mode is not TimeMode.CORRECTED:
        return ClockModel(mode, {}, contract, int(t_ref_ns or 0))
    topics = fit_topics(contract)
    arrays = stamp_index(source, cache, start_ns=start_ns, end_ns=end_ns).window(topics, start_ns, end_ns)
    samples, first = pooled_samples(arrays, topics)
    t_ref = int(t_ref_ns if t_ref_ns is not None else (first or 0))
    return clock_from_samples(samples, t_ref_ns=t_ref, mode=mode, contract=contract, overrides=overrides,
                              params=params)


def pooled_samples(arrays: Mapping[str, tuple[np.ndarray, np.ndarray]], topics: Mapping[str, str]
                   ) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], int | None]:
    """Per sensor, the ``(log_ns, stamp_ns)`` samples of its topics merged in log-time order
    (equal times: topic by topic), unreadable stamps (-1) left out; and the first log time of any
    of those topics' messages (None if none).

    :param arrays: topic -> ``(log_ns, stamp_ns)`` in arrival order (a :class:`StampIndex` window).
    :param topics: topic -> sensor (:func:`fit_topics`).
    """
    parts: dict[str, list] = {}
    first = None
    for topic, sensor in topics.items():
        if topic not in arrays:
            continue
        log, stamp = (np.asarray(a, np.int64) for a in arrays[topic])
        if len(log):
            lo = int(log.min())
            first = lo if first is None else min(first, lo)
        ok = stamp >= 0
        parts.setdefault(sensor, []).append((log[ok], stamp[ok]))
    samples = {}
    for sensor, ps in parts.items():
        log = np.concatenate([p[0] for p in ps])
        stamp = np.concatenate([p[1] for p in ps])
        order = np.argsort(log, kind="stable")
        samples[sensor] = (log[order], stamp[order])
    return samples, first
