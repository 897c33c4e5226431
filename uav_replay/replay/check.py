"""Timestamp-alignment report (DESIGN.md section 5): can this recording's times be trusted?

One streaming pass over raw messages: per topic it keeps two compact ``int64`` arrays (log time
and ``header.stamp`` read straight from the serialized bytes by ``decode.stamp_ns_of``; no image
is decoded), 16 bytes per message. Then, per stream:

* ``rate_hz``: ``(unique stamps - 1) / (last - first stamp)``; ``nominal_hz`` from the contract;
* ``period``: median step between sorted unique stamps (robust to drops);
* gaps: steps ``> gap_periods * period``, reported on the host clock (``t_s`` since the
  recording's first log time), each with how many messages it lost, ``round(step / period) - 1``;
  ``drops`` is the sum over all gaps (random single drops included);
* ``duplicates``: messages whose stamp was already seen (``count - unique``);
* ``backwards``: arrivals (log-time order) whose stamp is below the previous arrival's;
* jitter: std and p99 of ``|inter-arrival - period|`` over log times, steps that are gaps excluded;
* latency: ``log - stamp`` as recorded (min, median, p99; includes the sensor offset) and
  ``log - host(stamp)`` after the clock correction (``latency_corrected_ms``);
* clock: a lower-envelope fit of ``log - stamp`` per stream and per sensor
  (:mod:`uav_replay.replay.clock`); offsets are relative to VICON (see its identifiability note).

Problems carry ``topic``, ``kind``, ``t_s`` and a one-line ``message``; ``passed`` is False when
any problem's kind is in ``CheckParams.fail_on``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from uav_replay.errors import ReplayError
from uav_replay.replay.clock import (FIT_ROLES, REFERENCE_SENSOR, ClockFit, ClockOverride, ClockParams,
                                     clock_from_samples, fit_clock)
from uav_replay.replay.stamp_index import StampCache, stamp_index
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Contract, Role

PROBLEM_KINDS: tuple[str, ...] = ("rate", "gap", "drops", "duplicate", "backwards", "jitter", "latency",
                                  "offset", "drift", "clock_jump", "missing", "no_stamp", "latency_step")
DEFAULT_FAIL_ON: tuple[str, ...] = ("rate", "gap", "drops", "duplicate", "backwards", "jitter", "latency",
                                    "offset", "drift", "clock_jump")
# Streams that use their camera's pooled clock model (clock.FIT_ROLES) instead of a fit of their own:
# a 1 Hz calibration stream or a truth stream alone measures drift badly.
SHARED_CLOCK_ROLES = frozenset({Role.RGB_EXPOSURE, Role.RGB_INFO, Role.THERMAL_INFO, Role.TRUTH_RGB_BOXES,
                                Role.TRUTH_THERMAL_BOXES})
# Roles a complete recording has; truth boxes are optional (only simulated recordings carry them).
_EXPECTED_ROLES = (Role.RGB_IMAGE, Role.RGB_EXPOSURE, Role.THERMAL_IMAGE, Role.LIDAR, Role.VICON_DRONE,
                   Role.VICON_RIG)


@dataclass(frozen=True, slots=True)
class CheckParams:
    """Thresholds (a config file's ``[check]`` section overrides them, CLI flags override both).

    :param gap_periods: a step between stamps longer than this many periods is a gap.
    :param max_gap_s: a gap is a problem when longer than this and than ``max_gap_periods`` periods.
    :param max_gap_periods: see ``max_gap_s`` (3.5 = three or more consecutive messages lost).
    :param max_drop_fraction: lost / expected messages per stream above which ``drops`` fails.
    :param max_duplicates: duplicates per stream allowed. :param max_backwards: same for reorders.
    :param max_rate_error: allowed |rate / nominal - 1|.
    :param max_jitter_p99_ms: inter-arrival jitter p99 limit, ms.
    :param max_latency_p99_ms: corrected latency p99 limit, ms.
    :param max_offset_ms: |offset to VICON| limit, ms. :param max_drift_ppm: |drift| limit, ppm.
    :param min_drift_span_s: drift is judged only on streams at least this long (short ones are noise).
    :param min_drift_samples: ... and with at least this many stamped messages (a 1 Hz stream of 20
        messages crossing one latency step gave +687 ppm where its camera's 1188 frames gave -30).
    :param fail_on: problem kinds that make the check fail; the others are reported only.
    """

    gap_periods: float = 1.5
    max_gap_s: float = 0.2
    max_gap_periods: float = 3.5
    max_drop_fraction: float = 0.02
    max_duplicates: int = 0
    max_backwards: int = 0
    max_rate_error: float = 0.05
    max_jitter_p99_ms: float = 25.0
    max_latency_p99_ms: float = 250.0
    max_offset_ms: float = 100.0
    max_drift_ppm: float = 200.0
    min_drift_span_s: float = 10.0
    min_drift_samples: int = 100
    fail_on: tuple[str, ...] = DEFAULT_FAIL_ON
    clock: ClockParams = ClockParams()
    clock_overrides: Mapping[str, ClockOverride] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Problem:
    """One finding. ``t_s``: seconds since the recording's first log time (host clock)."""

    topic: str
    kind: str
    t_s: float
    message: str
    t_ns: int = 0
    fails: bool = True

    def to_json(self) -> dict[str, Any]:
        return {"topic": self.topic, "kind": self.kind, "t_s": _r(self.t_s, 6), "t_ns": self.t_ns,
                "message": self.message, "fails": self.fails}

    def line(self) -> str:
        tag = "FAIL" if self.fails else "warn"
        return f"{tag} {self.kind:<10} t={self.t_s:9.3f} s  {self.topic}: {self.message}"


@dataclass(frozen=True, slots=True)
class Gap:
    """A stretch without messages: from the last stamp before to the first after (host clock).

    :param start_s: / :param end_s: seconds since the recording start. :param lost: messages missing.
    """

    start_s: float
    end_s: float
    start_ns: int
    end_ns: int
    lost: int


@dataclass(frozen=True, slots=True)
class StreamSeries:
    """Per-stream arrays kept for plots: ``(N,) int64`` ns each, in log-time (arrival) order.

    ``stamp_ns`` holds -1 where a message had no readable stamp; ``host_ns`` is the stamp on the
    host clock (per-stream fit).
    """

    log_ns: np.ndarray
    stamp_ns: np.ndarray
    host_ns: np.ndarray


@dataclass(frozen=True, slots=True)
class StreamReport:
    """The figures of one topic; NaN where a figure cannot be computed (too few messages)."""

    topic: str
    role: str | None
    sensor: str | None
    count: int
    nominal_hz: float | None
    rate_hz: float
    period_ms: float
    jitter_std_ms: float
    jitter_p99_ms: float
    gaps: tuple[Gap, ...]
    drops: int
    duplicates: int
    backwards: int
    latency_ms: tuple[float, float, float]
    latency_corrected_ms: tuple[float, float, float]
    offset_ms: float
    drift_ppm: float
    drift_se_ppm: float
    floor_ms: float
    has_stamps: bool
    drift_note: str = ""

    def to_json(self) -> dict[str, Any]:
        return {
            "role": self.role, "sensor": self.sensor, "count": self.count, "nominal_hz": self.nominal_hz,
            "rate_hz": _r(self.rate_hz, 4), "period_ms": _r(self.period_ms, 4),
            "jitter_ms": {"std": _r(self.jitter_std_ms, 4), "p99": _r(self.jitter_p99_ms, 4)},
            "gaps": [{"start_s": _r(g.start_s, 6), "end_s": _r(g.end_s, 6), "start_ns": g.start_ns,
                      "end_ns": g.end_ns, "lost": g.lost} for g in self.gaps],
            "drops": self.drops, "duplicates": self.duplicates, "backwards": self.backwards,
            "latency_ms": dict(zip(("min", "median", "p99"), (_r(v, 4) for v in self.latency_ms))),
            "latency_corrected_ms": dict(zip(("min", "median", "p99"),
                                             (_r(v, 4) for v in self.latency_corrected_ms))),
            "offset_ms": _r(self.offset_ms, 4), "drift_ppm": _r(self.drift_ppm, 3),
            "drift_se_ppm": _r(self.drift_se_ppm, 3), "floor_ms": _r(self.floor_ms, 4),
            "drift_note": self.drift_note,
        }


@dataclass(frozen=True, slots=True)
class CheckReport:
    """Result of :func:`check_recording`. ``series`` keeps per-stream arrays for plotting."""

    recording: str
    start_ns: int
    end_ns: int
    passed: bool
    problems: tuple[Problem, ...]
    streams: Mapping[str, StreamReport]
    sensors: Mapping[str, ClockFit]
    series: Mapping[str, StreamSeries] = field(repr=False, default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    def to_json(self) -> dict[str, Any]:
        """The ``--json`` document (plain types only)."""
        return {
            "recording": self.recording, "duration_s": _r(self.duration_s, 6), "passed": self.passed,
            "start_ns": self.start_ns, "end_ns": self.end_ns,
            "problems": [p.to_json() for p in self.problems],
            "streams": {t: s.to_json() for t, s in self.streams.items()},
            "sensors": {n: {"offset_ms": _r(f.offset_ms, 4), "drift_ppm": _r(f.drift_ppm, 3),
                            "drift_se_ppm": _r(f.drift_se_ppm, 3), "floor_ms": _r(f.floor_ms, 4),
                            "origin": f.origin, "jumps": [{"t_ns": t, "jump_ms": _r(j, 4)} for t, j in f.jumps],
                            "latency_steps": [{"t_ns": t, "step_ms": _r(j, 4)} for t, j in f.latency_steps]}
                        for n, f in self.sensors.items()},
        }


def _r(v: float | None, nd: int) -> float | None:
    """Round for JSON; NaN / inf become None (JSON has no NaN)."""
    if v is None or not math.isfinite(v):
        return None
    return round(float(v), nd)


def check_recording(source, *, params: CheckParams = CheckParams(), contract: Contract | None = None,
                    recording: str | None = None, start_ns: int | None = None,
                    end_ns: int | None = None, cache: StampCache | bool | None = True) -> CheckReport:
    """Check every stream of ``source`` (a :class:`~uav_replay.replay.source.Source`) in one pass.

    :param recording: name shown in the report (default: the source's ``name`` or ``paths``).
    :param start_ns: / :param end_ns: log-time window ``[start, end)``, ns; None = everything.
    :param cache: where the recording's stamps may be kept between runs (see
        :func:`~uav_replay.replay.stamp_index.stamp_index`); the pass is skipped on a hit.
    :raises ReplayError: the source holds no message at all.
    """
    contract = contract or getattr(source, "contract", None) or DEFAULT_CONTRACT
    arrays = stamp_index(source, cache, start_ns=start_ns, end_ns=end_ns).window(None, start_ns, end_ns)
    if not arrays:
        raise ReplayError(f"{recording or 'recording'}: expected messages, found none")
    t_start = min(int(a[0].min()) for a in arrays.values())
    t_end = max(int(a[0].max()) for a in arrays.values())
    name = recording or str(getattr(source, "name", None) or getattr(source, "paths", "recording"))
    return analyse(arrays, contract=contract, params=params, start_ns=t_start, end_ns=t_end,
                   recording=name)


def analyse(arrays: Mapping[str, tuple[np.ndarray, np.ndarray]], *, contract: Contract, params: CheckParams,
            start_ns: int, end_ns: int, recording: str) -> CheckReport:
    """The report from per-topic ``(log_ns, stamp_ns)`` arrays in arrival order (stamp -1 = none)."""
    by_topic = contract.by_topic()
    fit_topics = {contract.topic(r) for r in FIT_ROLES}
    # pooled sensor clocks first: VICON's floor is every offset's reference
    pooled: dict[str, tuple[list, list]] = {}
    for topic, (log, stamp) in arrays.items():
        spec = by_topic.get(topic)
        if spec is None or topic not in fit_topics:
            continue
        ok = stamp >= 0
        pooled.setdefault(spec.sensor, ([], []))
        pooled[spec.sensor][0].append(log[ok])
        pooled[spec.sensor][1].append(stamp[ok])
    samples = {s: (np.concatenate(a), np.concatenate(b)) for s, (a, b) in pooled.items()}
    model = clock_from_samples(samples, t_ref_ns=start_ns, contract=contract, overrides=params.clock_overrides,
                               params=params.clock)
    ref = model.sensors.get(REFERENCE_SENSOR)
    floor_ref_ns = ref.floor_ms * 1e6 if ref is not None and math.isfinite(ref.floor_ms) else 0.0
    problems: list[Problem] = []
    streams: dict[str, StreamReport] = {}
    series: dict[str, StreamSeries] = {}
    for topic in sorted(arrays):
        log, stamp = arrays[topic]
        spec = by_topic.get(topic)
        shared = model.sensors.get(spec.sensor) if spec is not None and spec.role in SHARED_CLOCK_ROLES else None
        rep, ser, probs = _analyse_stream(topic, log, stamp, spec=spec, params=params, start_ns=start_ns,
                                          floor_ref_ns=floor_ref_ns,
                                          shared=shared if shared is not None and shared.origin != "none" else None)
        streams[topic], series[topic] = rep, ser
        problems.extend(probs)
    for role in _EXPECTED_ROLES:
        topic = contract.topic(role)
        if topic not in arrays:
            problems.append(Problem(topic, "missing", 0.0, f"no messages for {role.value}", start_ns,
                                    "missing" in params.fail_on))
    for sensor, fit in model.sensors.items():
        for at_ns, jump_ms in fit.jumps:
            problems.append(Problem(sensor, "clock_jump", (at_ns - start_ns) * 1e-9,
                                    f"{sensor} clock jumped {jump_ms:+.3f} ms", at_ns, "clock_jump" in params.fail_on))
        for at_ns, step_ms in fit.latency_steps:
            problems.append(Problem(sensor, "latency_step", (at_ns - start_ns) * 1e-9,
                                    f"{sensor} latency (log_time - stamp) stepped {step_ms:+.3f} ms; its stamps kept "
                                    f"their cadence, so a latency change (exposure, transport), not a clock jump",
                                    at_ns, "latency_step" in params.fail_on))
    problems.sort(key=lambda p: (p.t_ns, p.topic, p.kind))
    passed = not any(p.fails for p in problems)
    return CheckReport(recording, start_ns, end_ns, passed, tuple(problems), streams, dict(model.sensors), series)


def _q(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else math.nan


def _analyse_stream(topic: str, log: np.ndarray, stamp: np.ndarray, *, spec, params: CheckParams, start_ns: int,
                    floor_ref_ns: float, shared: ClockFit | None = None
                    ) -> tuple[StreamReport, StreamSeries, list[Problem]]:
    """One stream's figures and problems; ``shared``: its sensor's pooled clock, used instead of a
    fit of this stream alone (calibration, exposure and truth streams of a camera)."""
    fail_on = set(params.fail_on)
    probs: list[Problem] = []

    def problem(kind: str, t_ns: int, msg: str) -> None:
        probs.append(Problem(topic, kind, (int(t_ns) - start_ns) * 1e-9, msg, int(t_ns), kind in fail_on))

    n = len(log)
    nominal = spec.nominal_hz if spec is not None else None
    has = stamp >= 0
    has_stamps = bool(has.all()) and n > 0
    if not has_stamps and n:
        problem("no_stamp", int(log[0]), f"{int((~has).sum())} of {n} messages have no readable header stamp; "
                                         "using log time")
    st = np.where(has, stamp, log)
    periodic = nominal is None or nominal > 0
    override = params.clock_overrides.get(spec.sensor, ClockOverride()) if spec is not None else ClockOverride()
    if not has_stamps:
        fit = None
    elif shared is not None:
        fit = shared
    else:
        fit = fit_clock(topic, log, st, t_ref_ns=start_ns, params=params.clock, floor_assumed_ns=floor_ref_ns,
                        override=override)
    if fit is not None and spec is not None and spec.sensor == REFERENCE_SENSOR:
        host = st.copy()
    elif fit is not None and fit.origin != "none":
        host = fit.to_host_array(st, log)
    else:
        host = st.copy()
    ser = StreamSeries(log, st, host)
    nan3 = (math.nan, math.nan, math.nan)
    # uniqueness and ordering in the sensor's own stamps
    uniq = np.unique(st)
    duplicates = n - len(uniq)
    if duplicates > params.max_duplicates:
        order = np.argsort(st, kind="stable")
        dup_idx = order[1:][np.diff(st[order]) == 0]
        for i in np.sort(dup_idx)[:50]:
            problem("duplicate", int(host[i]), f"stamp {int(st[i])} ns seen again")
        if duplicates > 50:
            problem("duplicate", int(host[dup_idx.max()]), f"{duplicates} duplicates in all")
    back_idx = np.flatnonzero(np.diff(st) < 0) + 1
    backwards = len(back_idx)
    for i in (back_idx[:50] if backwards > params.max_backwards else ()):
        problem("backwards", int(host[i]),
                f"stamp {int(st[i])} ns arrived after {int(st[i - 1])} ns ({(st[i - 1] - st[i]) * 1e-6:.3f} ms later)")
    if backwards > max(50, params.max_backwards):
        problem("backwards", int(host[back_idx[-1]]), f"{backwards} out-of-order arrivals in all")
    rate_hz = period_ms = jit_std = jit_p99 = math.nan
    gaps: list[Gap] = []
    drops = 0
    if len(uniq) >= 3 and periodic:
        steps = np.diff(uniq)
        period = float(np.median(steps))
        span = float(uniq[-1] - uniq[0])
        rate_hz = (len(uniq) - 1) / (span * 1e-9) if span > 0 else math.nan
        period_ms = period * 1e-6
        # gaps on the host clock: map the unique stamps (segment chosen by stamp)
        host_u = fit.to_host_array(uniq) if fit is not None and fit.origin != "none" and spec is not None \
            and spec.sensor != REFERENCE_SENSOR else uniq
        big = np.flatnonzero(steps > params.gap_periods * period)
        for k in big:
            lost = int(round(steps[k] / period)) - 1
            drops += max(lost, 0)
            g0, g1 = int(host_u[k]), int(host_u[k + 1])
            gaps.append(Gap((g0 - start_ns) * 1e-9, (g1 - start_ns) * 1e-9, g0, g1, lost))
            if steps[k] * 1e-9 > params.max_gap_s and steps[k] > params.max_gap_periods * period:
                problem("gap", g0, f"no message for {steps[k] * 1e-6:.1f} ms ({lost} lost) until "
                                   f"t={(g1 - start_ns) * 1e-9:.3f} s")
        expected = len(uniq) + drops
        if drops / expected > params.max_drop_fraction:
            problem("drops", int(host_u[0]), f"{drops} of {expected} messages lost "
                                             f"({100 * drops / expected:.2f} % > {100 * params.max_drop_fraction:.2f} %)")
        if nominal and abs(rate_hz / nominal - 1) > params.max_rate_error:
            problem("rate", int(host_u[0]), f"rate {rate_hz:.3f} Hz, nominal {nominal:g} Hz")
        arr = np.diff(np.sort(log))
        arr = arr[(arr <= params.gap_periods * period) & (arr > 0.5 * period)]
        if len(arr) >= 2:
            e = np.abs(arr - period) * 1e-6
            jit_std = float(np.std(arr * 1e-6))
            jit_p99 = _q(e, 99)
            if jit_p99 > params.max_jitter_p99_ms:
                problem("jitter", int(log[0]), f"inter-arrival jitter p99 {jit_p99:.2f} ms > "
                                               f"{params.max_jitter_p99_ms:g} ms")
    lat = lat_c = nan3
    if has_stamps and n:
        d = (log - st) * 1e-6
        lat = (float(d.min()), _q(d, 50), _q(d, 99))
        dc = (log - host) * 1e-6
        lat_c = (float(dc.min()), _q(dc, 50), _q(dc, 99))
        if lat_c[2] > params.max_latency_p99_ms:
            problem("latency", int(log[0]), f"latency p99 {lat_c[2]:.2f} ms > {params.max_latency_p99_ms:g} ms")
    offset = drift = drift_se = floor = math.nan
    drift_note = ""
    if fit is not None and fit.origin != "none" and periodic:
        offset, drift, drift_se, floor = fit.offset_ms, fit.drift_ppm, fit.drift_se_ppm, fit.floor_ms
        if abs(offset) > params.max_offset_ms:
            problem("offset", int(log[0]), f"clock offset {offset:+.3f} ms to VICON exceeds {params.max_offset_ms:g} ms")
        span_s = (log[-1] - log[0]) * 1e-9
        if shared is not None:
            drift_note = (f"not judged here: shares the {spec.sensor} clock model (fitted on "
                          f"{shared.n} messages of its sensor streams)")
        elif span_s < params.min_drift_span_s:
            drift_note = f"not judged: {span_s:.1f} s of messages, too short (at least {params.min_drift_span_s:g} s)"
        elif n < params.min_drift_samples:
            drift_note = (f"not judged: {n} messages over {span_s:.1f} s, too sparse "
                          f"(at least {params.min_drift_samples})")
        elif abs(drift) > params.max_drift_ppm:
            problem("drift", int(log[0]), f"clock drift {drift:+.2f} ppm exceeds {params.max_drift_ppm:g} ppm")
    rep = StreamReport(
        topic=topic, role=spec.role.value if spec is not None else None, sensor=spec.sensor if spec else None,
        count=n, nominal_hz=nominal, rate_hz=rate_hz, period_ms=period_ms, jitter_std_ms=jit_std,
        jitter_p99_ms=jit_p99, gaps=tuple(gaps), drops=drops, duplicates=duplicates, backwards=backwards,
        latency_ms=lat, latency_corrected_ms=lat_c, offset_ms=offset, drift_ppm=drift, drift_se_ppm=drift_se,
        floor_ms=floor, has_stamps=has_stamps, drift_note=drift_note)
    return rep, ser, probs
