"""Clock and transport faults: which messages of a stream are written, with which stamps and
log times.

For capture time ``c`` (host ns) of message ``i`` (``c = t0 + round(i / rate)``):
``stamp = c + offset + drift_ppm * 1e-6 * (c - t0)`` (+ ``jump`` from ``jump_at_s`` on), and
``log_time = c + floor + Exp(jitter)`` (+ ``latency_step`` from ``latency_step_at_s`` on); a
reordered message gets 1.5-2.5 extra periods of delay, a duplicate is delivered a second time
0.2-2 ms after the first. Messages captured inside the gap are never sent; other messages are
dropped with ``drop_rate``. The plan lists
written messages in log-time order (ties by stamp) and keeps the bookkeeping the truth needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uav_replay.sim.scenario import ClockParams

NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class StreamPlan:
    """Messages to write on one stream, in log-time order.

    :param index: ``(M,) int64`` frame index of each written message (a duplicate repeats it).
    :param capture_ns: ``(M,) int64`` host capture time.
    :param stamp_ns: ``(M,) int64`` header.stamp (sensor clock).
    :param log_ns: ``(M,) int64`` MCAP log time.
    :param expected: messages the sensor would have produced in the duration.
    :param truth: the stream's entry of the truth JSON (without role/topic).
    """

    index: np.ndarray
    capture_ns: np.ndarray
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    expected: int
    truth: dict[str, Any] = field(repr=False)


def capture_times_ns(rate_hz: float, duration_s: float, t0_ns: int) -> np.ndarray:
    """``(N,) int64`` nominal capture times ``t0 + round(i / rate)`` for ``i / rate < duration``."""
    n = int(np.ceil(duration_s * rate_hz - 1e-9))
    return t0_ns + np.round(np.arange(n) * (NS / rate_hz)).astype(np.int64)


def sensor_stamps_ns(capture_ns: np.ndarray, clock: ClockParams, t0_ns: int) -> np.ndarray:
    """Sensor-clock stamps of host capture times (offset, drift and the optional jump)."""
    c = np.asarray(capture_ns, np.int64)
    rel = (c - t0_ns).astype(np.float64)
    stamp = c + np.round(clock.offset_ms * 1e6 + clock.drift_ppm * 1e-6 * rel).astype(np.int64)
    if clock.jump_ms != 0.0:
        stamp = stamp + np.where(rel >= clock.jump_at_s * NS, np.int64(round(clock.jump_ms * 1e6)), 0)
    return stamp


def plan_stream(*, clock: ClockParams, rate_hz: float, duration_s: float, t0_ns: int, rng: np.random.Generator,
                faults: bool = True, only_indices: np.ndarray | None = None,
                latency_ns: np.ndarray | None = None) -> StreamPlan:
    """Plan one stream.

    :param faults: apply drops, duplicates and reorders (camera_info streams do not).
    :param only_indices: write exactly these frame indices once each (truth boxes mirror the
        frames their camera actually wrote); ``latency_ns`` then gives their latencies.
    """
    capture = capture_times_ns(rate_hz, duration_s, t0_ns)
    n = len(capture)
    stamp = sensor_stamps_ns(capture, clock, t0_ns)
    period_ns = NS / rate_hz
    floor_ns = clock.latency_floor_ms * 1e6
    u = rng.random((n, 4))
    lat = floor_ns + rng.exponential(max(clock.latency_jitter_ms, 1e-9) * 1e6, n)
    rel = capture - t0_ns
    if clock.latency_step_ms != 0.0:
        lat = lat + np.where(rel >= clock.latency_step_at_s * NS, clock.latency_step_ms * 1e6, 0.0)
    in_gap = np.zeros(n, bool)
    gaps: list[dict[str, float]] = []
    if clock.gap_duration_s > 0:
        g0, g1 = clock.gap_start_s * NS, (clock.gap_start_s + clock.gap_duration_s) * NS
        in_gap = (rel >= g0) & (rel < g1)
        gaps.append({"start_s": clock.gap_start_s, "end_s": clock.gap_start_s + clock.gap_duration_s})
    if only_indices is not None:
        keep = np.zeros(n, bool)
        keep[only_indices] = True
        dropped = ~keep & ~in_gap
        dup = np.zeros(n, bool)
        reorder = np.zeros(n, bool)
        lat = np.zeros(n)
        lat[only_indices] = latency_ns
    elif faults:
        dropped = (u[:, 0] < clock.drop_rate) & ~in_gap
        dup = (u[:, 1] < clock.duplicate_rate) & ~dropped & ~in_gap
        reorder = (u[:, 2] < clock.reorder_rate) & ~dropped & ~in_gap
        lat = lat + np.where(reorder, (1.5 + u[:, 3]) * period_ns, 0.0)
    else:
        dropped = np.zeros(n, bool)
        dup = np.zeros(n, bool)
        reorder = np.zeros(n, bool)
    sent = ~dropped & ~in_gap
    idx = np.nonzero(sent)[0]
    log = capture[idx] + np.round(lat[idx]).astype(np.int64)
    didx = np.nonzero(dup)[0]
    dlog = capture[didx] + np.round(lat[didx] + 2e5 + u[didx, 3] * 1.8e6).astype(np.int64)
    all_idx = np.concatenate([idx, didx])
    all_log = np.concatenate([log, dlog])
    order = np.lexsort((stamp[all_idx], all_log))
    all_idx, all_log = all_idx[order], all_log[order]
    s = stamp[all_idx]
    # A message is out of order when an earlier-logged message carries a later stamp.
    prev_max = np.maximum.accumulate(np.concatenate([[np.iinfo(np.int64).min], s[:-1]]))
    late = s < prev_max
    lat_ms = (all_log - capture[all_idx]) / 1e6
    truth = {
        "offset_ms": clock.offset_ms, "drift_ppm": clock.drift_ppm,
        "latency_ms": {"floor": clock.latency_floor_ms, "mean": float(lat_ms.mean()) if len(lat_ms) else 0.0,
                       "std": float(lat_ms.std()) if len(lat_ms) else 0.0},
        "expected": int(n), "written": int(len(all_idx)), "gap_lost": int(in_gap.sum()),
        "dropped_stamps_ns": [int(v) for v in stamp[dropped]],
        "duplicated_stamps_ns": [int(v) for v in stamp[didx]],
        "reordered_stamps_ns": sorted({int(v) for v in s[late]}),
        "gaps": gaps,
        "clock_jumps": [{"at_s": clock.jump_at_s, "jump_ms": clock.jump_ms}] if clock.jump_ms != 0.0 else [],
    }
    if clock.latency_step_ms != 0.0:
        truth["latency_steps"] = [{"at_s": clock.latency_step_at_s, "step_ms": clock.latency_step_ms}]
    return StreamPlan(all_idx.astype(np.int64), capture[all_idx], s, all_log, int(n), truth)


def written_latency_ns(plan: StreamPlan) -> tuple[np.ndarray, np.ndarray]:
    """First-delivery ``(indices, latency_ns)`` of a plan (duplicates removed), for mirroring."""
    idx, first = np.unique(plan.index, return_index=True)
    return idx, (plan.log_ns[first] - plan.capture_ns[first]).astype(np.float64)
