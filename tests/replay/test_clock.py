"""Clock estimation: lower-envelope fits, jumps, overrides, modes, and a 60 s recording."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.replay.timing_data import DEFAULT_SENSORS, T0_NS, faulted_60s
from uav_replay.replay.clock import (ClockModel, ClockOverride, TimeMode, clock_from_samples, estimate_clock,
                                     fit_clock, fit_lower_envelope)
from uav_replay.replay.source import open_source


def synth(rate_hz, dur_s, off_ms, drift_ppm, floor_ms, *, jitter_ms=2.0, jump=None, seed=0):
    rng = np.random.default_rng(seed)
    c = T0_NS + (np.arange(int(rate_hz * dur_s)) * 1e9 / rate_hz).astype(np.int64)
    stamp = c + int(off_ms * 1e6) + np.round(drift_ppm * 1e-6 * (c - T0_NS)).astype(np.int64)
    if jump is not None:
        stamp[c >= T0_NS + int(jump[0] * 1e9)] += int(jump[1] * 1e6)
    log = c + int(floor_ms * 1e6) + rng.exponential(jitter_ms * 1e6, len(c)).astype(np.int64)
    return c, log, stamp


def test_lower_envelope_recovers_a_known_line():
    rng = np.random.default_rng(1)
    x = np.sort(rng.uniform(0, 50e9, 5000))
    y = 3e6 - 40e-6 * x + rng.exponential(1e6, len(x))
    fit = fit_lower_envelope(x, y, x_ref_ns=0.0, window_ns=0.5e9)
    assert fit.slope == pytest.approx(-40e-6, abs=0.2e-6)
    assert fit.intercept_ns == pytest.approx(3e6, abs=20e3)
    assert (y - (fit.intercept_ns + fit.slope * x) >= -1.0).all()  # every point on or above the line
    assert 0 < fit.slope_se < 1e-6


def test_lower_envelope_single_time_is_flat():
    fit = fit_lower_envelope(np.full(5, 7.0), np.array([5.0, 3.0, 4.0, 9.0, 3.5]), x_ref_ns=0.0, window_ns=1.0)
    assert (fit.slope, fit.intercept_ns) == (0.0, 3.0)


def test_fit_clock_offset_and_drift_over_60s():
    _, log, stamp = synth(60, 60, 35.0, 20.0, 12.0)
    fit = fit_clock("iphone", log, stamp, t_ref_ns=T0_NS, floor_assumed_ns=12e6)
    assert fit.offset_ms == pytest.approx(35.0, abs=0.1)
    assert fit.drift_ppm == pytest.approx(20.0, abs=1.0)
    assert fit.floor_ms == pytest.approx(12.0 - 35.0, abs=0.1)
    assert fit.jumps == () and len(fit.segments) == 1


def test_fit_clock_maps_stamps_back_to_capture():
    c, log, stamp = synth(40, 20, -8.0, 5.0, 2.0, jitter_ms=0.5)
    fit = fit_clock("hokuyo", log, stamp, t_ref_ns=T0_NS, floor_assumed_ns=2e6)
    host = fit.to_host_array(stamp, log)
    assert np.abs(host - c).max() < 0.1e6
    assert fit.to_host_ns(int(stamp[100])) == pytest.approx(int(c[100]), abs=0.1e6)


@pytest.mark.parametrize("jump_ms", [50.0, -50.0])
def test_clock_jump_is_segmented(jump_ms):
    c, log, stamp = synth(40, 20, -8.0, 5.0, 2.0, jitter_ms=0.5, jump=(7.0, jump_ms))
    fit = fit_clock("hokuyo", log, stamp, t_ref_ns=T0_NS, floor_assumed_ns=2e6)
    assert len(fit.jumps) == 1
    at_ns, size_ms = fit.jumps[0]
    assert abs(at_ns - (T0_NS + 7e9)) < 0.1e9
    assert size_ms == pytest.approx(jump_ms, abs=1.0)
    assert fit.segments[1].offset_ns * 1e-6 == pytest.approx(-8.0 + jump_ms, abs=0.5)
    assert np.abs(fit.to_host_array(stamp, log) - c).max() < 0.5e6  # log time picks the segment


def test_overrides_replace_estimates():
    _, log, stamp = synth(60, 10, 35.0, 20.0, 12.0)
    fixed = fit_clock("iphone", log, stamp, t_ref_ns=T0_NS, override=ClockOverride(offset_ms=30.0, drift_ppm=0.0))
    assert (fixed.offset_ms, fixed.drift_ppm, fixed.origin) == (30.0, 0.0, "config")
    floor = fit_clock("iphone", log, stamp, t_ref_ns=T0_NS, override=ClockOverride(latency_floor_ms=12.0))
    assert floor.offset_ms == pytest.approx(35.0, abs=0.1)
    drift_only = fit_clock("iphone", log, stamp, t_ref_ns=T0_NS, floor_assumed_ns=12e6,
                           override=ClockOverride(drift_ppm=20.0))
    assert drift_only.drift_ppm == 20.0 and drift_only.offset_ms == pytest.approx(35.0, abs=0.1)


def test_too_few_samples_gives_identity():
    fit = fit_clock("flir", np.array([1, 2]), np.array([1, 2]), t_ref_ns=0)
    assert fit.origin == "none" and math.isnan(fit.offset_ms) and fit.to_host_ns(123) == 123


def test_time_modes():
    _, log, stamp = synth(60, 5, 35.0, 0.0, 12.0)
    _, vlog, vstamp = synth(100, 5, 0.0, 0.0, 1.0, jitter_ms=0.3)
    model = clock_from_samples({"iphone": (log, stamp), "vicon": (vlog, vstamp)}, t_ref_ns=T0_NS)
    topic = "/iphone/image/compressed"
    s, lg = int(stamp[10]), int(log[10])
    assert model.time_ns(topic, s, lg) == pytest.approx(s - 24e6, abs=0.1e6)  # 35 - (12 - 1) ms
    assert model.for_sensor("vicon").offset_ms == 0.0 and model.sensors["vicon"].origin == "reference"
    assert ClockModel(TimeMode.LOG).time_ns(topic, s, lg) == lg
    assert ClockModel(TimeMode.HEADER).time_ns(topic, s, lg) == s
    assert model.time_ns(topic, None, lg) == lg
    assert model.time_ns("/unknown", s, lg) == s


def test_options_are_keyword_only():
    with pytest.raises(TypeError):
        fit_clock("x", np.zeros(3), np.zeros(3), 0)  # type: ignore[misc]
    with pytest.raises(TypeError):
        estimate_clock(None, TimeMode.LOG)  # type: ignore[misc]


@pytest.fixture(scope="module")
def rec60(tmp_path_factory):
    return faulted_60s(tmp_path_factory)


def test_estimate_clock_on_a_60s_recording(rec60):
    path, truth = rec60
    with open_source(path) as src:
        model = estimate_clock(src, t_ref_ns=T0_NS)
    floor_v = DEFAULT_SENSORS["vicon"].floor_ms
    for sensor in ("iphone", "flir", "hokuyo"):
        st = DEFAULT_SENSORS[sensor]
        fit = model.sensors[sensor]
        # identifiability: the estimate assumes VICON's latency floor
        assert fit.offset_ms == pytest.approx(st.offset_ms - (st.floor_ms - floor_v), abs=1.0), sensor
        assert fit.drift_ppm == pytest.approx(st.drift_ppm, abs=5.0), sensor
        assert fit.drift_se_ppm < 5.0
    with open_source(path) as src:
        known = estimate_clock(src, t_ref_ns=T0_NS, overrides={
            s: ClockOverride(latency_floor_ms=DEFAULT_SENSORS[s].floor_ms) for s in ("iphone", "flir", "hokuyo")})
    for sensor in ("iphone", "flir", "hokuyo"):
        assert known.sensors[sensor].offset_ms == pytest.approx(DEFAULT_SENSORS[sensor].offset_ms, abs=1.0)
    with open_source(path) as src:
        assert estimate_clock(src, mode=TimeMode.LOG).sensors == {}


def test_lower_hull_is_the_same_with_and_without_the_qhull_prefilter(monkeypatch):
    import uav_replay.replay.clock as clock

    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0, 60, 3000))
    y = 0.02 * x + rng.exponential(2.0, 3000)  # a latency floor under one-sided noise
    plain = clock._lower_hull(x, y)
    monkeypatch.setattr(clock, "_QHULL_ABOVE", 100)
    assert np.array_equal(plain, clock._lower_hull(x, y))
    # every point lies on or above each hull edge
    hx, hy = x[plain], y[plain]
    for a in range(len(plain) - 1):
        inside = (x >= hx[a]) & (x <= hx[a + 1])
        line = hy[a] + (hy[a + 1] - hy[a]) * (x[inside] - hx[a]) / (hx[a + 1] - hx[a])
        assert np.all(y[inside] >= line - 1e-9)
