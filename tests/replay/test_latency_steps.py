"""check tells latency from clock: a step in ``log_time - stamp`` whose stamps kept their cadence
is a latency warning with its size and time; a stamp jump still fails; sparse streams share
their camera's clock model and are not judged for drift on their own."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from uav_replay.app.simulate import load_scenario, simulate_to_file
from uav_replay.replay.check import check_recording
from uav_replay.replay.clock import fit_clock
from uav_replay.replay.source import open_source

T0 = 1_700_000_000_000_000_000


def _ms(message: str) -> float:
    return float(re.search(r"([+-][0-9.]+) ms", message).group(1))


def _clean(clock):
    return dataclasses.replace(clock, drop_rate=0.0, duplicate_rate=0.0, reorder_rate=0.0)


def _scenario(**iphone):
    sc = load_scenario("default", None)
    clocks = sc.clock
    clocks = dataclasses.replace(clocks, iphone=dataclasses.replace(_clean(clocks.iphone), **iphone),
                                 flir=_clean(clocks.flir), vicon=_clean(clocks.vicon),
                                 hokuyo=dataclasses.replace(_clean(clocks.hokuyo), latency_step_at_s=2.0,
                                                            latency_step_ms=7.0))
    return dataclasses.replace(sc, clock=clocks)


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    path = tmp_path_factory.mktemp("lat") / "steps.mcap"
    simulate_to_file(path, _scenario(latency_step_at_s=1.5, latency_step_ms=5.5), seed=4, duration_s=3.0)
    with open_source(path) as src:
        return path, check_recording(src, cache=False)


def test_latency_steps_pass_with_warnings_naming_them(stepped):
    _, stepped = stepped
    assert stepped.passed, [p.line() for p in stepped.problems if p.fails]
    steps = {p.topic: p for p in stepped.problems if p.kind == "latency_step"}
    assert set(steps) == {"iphone", "hokuyo"}
    assert not steps["iphone"].fails
    assert steps["iphone"].t_s == pytest.approx(1.5, abs=0.05) and _ms(steps["iphone"].message) == pytest.approx(5.5, abs=0.3)
    assert steps["hokuyo"].t_s == pytest.approx(2.0, abs=0.05) and _ms(steps["hokuyo"].message) == pytest.approx(7.0, abs=0.3)
    assert not any(p.kind == "clock_jump" for p in stepped.problems)
    assert stepped.sensors["iphone"].latency_steps and not stepped.sensors["iphone"].jumps


def test_a_real_clock_jump_still_fails(tmp_path):
    path = tmp_path / "jump.mcap"
    simulate_to_file(path, _scenario(jump_at_s=1.5, jump_ms=-5.5), seed=4, duration_s=3.0)
    with open_source(path) as src:
        report = check_recording(src, cache=False)
    assert not report.passed
    jumps = [p for p in report.problems if p.kind == "clock_jump"]
    assert [p.topic for p in jumps] == ["iphone"] and jumps[0].fails
    assert _ms(jumps[0].message) == pytest.approx(-5.5, abs=0.3)


def test_calibration_shares_its_camera_clock_and_is_not_judged_alone(stepped):
    _, stepped = stepped
    info = stepped.streams["/iphone/camera_info"]
    assert info.offset_ms == pytest.approx(stepped.sensors["iphone"].offset_ms)
    assert "shares the iphone clock model" in info.drift_note
    scan = stepped.streams["/hokuyo/scan"]
    assert "too short" in scan.drift_note  # 3 s < min_drift_span_s
    assert not any(p.kind == "drift" for p in stepped.problems)


def _synth(rate_hz, *, latency_ms=0.0, stamp_ms=0.0, at_s=7.0, seed=0):
    rng = np.random.default_rng(seed)
    c = T0 + np.round(np.arange(int(20 * rate_hz)) * 1e9 / rate_hz).astype(np.int64)
    after = c >= T0 + int(at_s * 1e9)
    stamp = c + int(30e6) + np.where(after, int(stamp_ms * 1e6), 0)
    log = c + np.round(2e6 + rng.exponential(0.5e6, len(c))).astype(np.int64) + np.where(after, int(latency_ms * 1e6), 0)
    return log, stamp


@pytest.mark.parametrize("rate_hz", [40.0, 60.0, 100.0])
@pytest.mark.parametrize("latency_ms", [3.5, -4.0])
def test_a_transport_latency_step_is_not_a_jump_and_keeps_the_offset(rate_hz, latency_ms):
    log, stamp = _synth(rate_hz, latency_ms=latency_ms)
    fit = fit_clock("s", log, stamp, t_ref_ns=T0)
    assert fit.jumps == () and len(fit.latency_steps) == 1
    assert fit.latency_steps[0][1] == pytest.approx(latency_ms, abs=0.5)
    # the host map stays continuous: stamps before and after the step map to capture + the floor
    # (2 ms: the offset is relative to a floor assumed 0 here), not shifted by the step
    for i in (0, -1):
        host = fit.to_host_ns(int(stamp[i]), log_time_ns=int(log[i]))
        assert host == pytest.approx(int(stamp[i]) - 30e6 + 2e6, abs=0.3e6)


def test_an_exposure_step_moves_both_and_is_latency():
    """Stamp mid-exposure, sent at its end: exposure +11.15 ms moves stamps +5.58 and logs +11.15."""
    log, stamp = _synth(60.0, latency_ms=11.15, stamp_ms=5.575)
    fit = fit_clock("iphone", log, stamp, t_ref_ns=T0)
    assert fit.jumps == () and fit.latency_steps[0][1] == pytest.approx(5.575, abs=0.5)


@pytest.mark.parametrize("jump_ms", [-5.577, 12.0, 50.0])
def test_stamp_jumps_stay_clock_jumps(jump_ms):
    log, stamp = _synth(40.0, stamp_ms=jump_ms)
    fit = fit_clock("s", log, stamp, t_ref_ns=T0)
    assert len(fit.jumps) == 1 and fit.latency_steps == ()
    assert fit.jumps[0][1] == pytest.approx(jump_ms, abs=0.5)


def test_auto_exposure_with_mid_exposure_stamps_is_latency_not_a_clock_jump(stepped):
    """The issue's rig: the iPhone stamps mid-exposure and sends at the exposure's end, so as the
    AE lengthens the exposure at lights-out, stamps move by half the growth and log times by all of
    it (applied here to the simulated flight's iPhone streams from its own exposure track)."""
    from uav_replay.replay.check import CheckParams, analyse
    from uav_replay.replay.stamp_index import read_stamp_index
    from uav_replay.schemas.contract import DEFAULT_CONTRACT

    path, _ = stepped
    with open_source(path) as src:
        arrays = dict(read_stamp_index(src).arrays)
        track = np.array([(r.record.stamp_ns, r.record.exposure_time_s) for r in src.iter_decoded(["/iphone/exposure"])])
    track = track[np.argsort(track[:, 0])]
    assert track[:, 1].max() - track[:, 1].min() > 5e-3  # the flight's lights-out: exposure grows > 5 ms
    for topic in ("/iphone/image/compressed", "/iphone/exposure", "/iphone/camera_info", "/truth/iphone/boxes"):
        log, stamp = arrays[topic]
        grown = np.interp(stamp, track[:, 0], track[:, 1]) * 1e9 - track[0, 1] * 1e9
        arrays[topic] = (log + np.round(grown).astype(np.int64), stamp + np.round(grown / 2).astype(np.int64))
    start = min(int(a[0].min()) for a in arrays.values())
    end = max(int(a[0].max()) for a in arrays.values())
    report = analyse(arrays, contract=DEFAULT_CONTRACT, params=CheckParams(), start_ns=start, end_ns=end,
                     recording=str(path))
    assert report.passed, [p.line() for p in report.problems if p.fails]
    assert report.sensors["iphone"].jumps == () and len(report.sensors["iphone"].latency_steps) >= 2


def test_options_are_keyword_only():
    from uav_replay.replay.clock import classify_step

    log, stamp = _synth(40.0)
    with pytest.raises(TypeError):
        classify_step(log, stamp, 10, 0.0, 5e8)  # window_ns must be named
    assert classify_step(log, stamp, 300, 0.0, window_ns=5e8) == "clock"  # no step moved the cadence
