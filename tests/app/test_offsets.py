"""Motion-based offsets on a short simulated recording with injected clock offsets."""

from dataclasses import replace

import numpy as np
import pytest

from uav_replay.app.offsets import collect_tracks, motion_offsets, reference_tracks
from uav_replay.replay.source import open_source
from uav_replay.sim.scenario import ClockParams, Clocks, Scenario

FLIR_OFFSET_MS = 30.0


@pytest.fixture(scope="session")
def offset_recording(tmp_path_factory):
    """2.5 s, seed 7, thermal stamps 30 ms ahead of capture (latency floor 8 ms, unobservable by check)."""
    from uav_replay.app.simulate import simulate_to_file

    sc = replace(Scenario(), clock=Clocks(flir=ClockParams(FLIR_OFFSET_MS, -15.0, 8.0, 1.5),
                                          hokuyo=ClockParams(-20.0, 5.0, 2.0, 0.4)))
    path = tmp_path_factory.mktemp("motion") / "offsets.mcap"
    simulate_to_file(path, sc, seed=7, duration_s=2.5)
    return path


def test_truth_boxes_recover_the_thermal_offset(offset_recording):
    with open_source(offset_recording) as src:
        res = motion_offsets(src, sensors=("thermal",), truth_boxes=True)
    r = res["thermal"]
    assert r.ok and r.samples >= 50
    # the truth box bounds the warm mesh, the reference a box of the drone's size: a few ms of
    # model error remain (measured 0.1-8 ms over 7 recordings); the thermal goal is +-6 ms
    assert abs(r.offset_ns / 1e6 - FLIR_OFFSET_MS) <= 6.0
    assert 0 < r.precision_ns < 3e6


def test_thermal_detections_recover_the_offset_within_6_ms(offset_recording):
    with open_source(offset_recording) as src:
        res = motion_offsets(src, sensors=("thermal", "lidar"))
    r = res["thermal"]
    assert r.ok and r.inliers >= 40
    assert abs(r.offset_ns / 1e6 - FLIR_OFFSET_MS) <= 6.0
    assert not res["lidar"].ok  # 2.5 s: too few scans with the drone in the lidar plane (CollectParams.lidar_min_scans)


def test_reference_is_on_the_vicon_clock_and_projects_into_the_image(offset_recording):
    with open_source(offset_recording) as src:
        tracks = collect_tracks(src, sensors=("thermal",), truth_boxes=True)
    refs = reference_tracks(tracks)
    t, uv = refs["thermal"]
    assert np.all(np.diff(t) > 0) and len(t) >= 200  # 100 Hz VICON over 2.5 s
    assert np.all((uv[:, 0] > -50) & (uv[:, 0] < 690) & (uv[:, 1] > -50) & (uv[:, 1] < 560))
    meas = np.asarray(tracks.meas["thermal"])
    assert meas.shape[1] == 2 and len(meas) == len(tracks.meas_t_ns["thermal"])


def test_unknown_sensor_is_refused(offset_recording):
    with open_source(offset_recording) as src, pytest.raises(ValueError):
        motion_offsets(src, sensors=("sonar",))


def test_motion_offsets_become_clock_overrides(offset_recording):
    from uav_replay.replay.clock import ClockOverride, estimate_clock
    from uav_replay.app.offsets import clock_overrides_from_motion

    with open_source(offset_recording) as src:
        res = motion_offsets(src, sensors=("thermal",), truth_boxes=True)
        plain = estimate_clock(src, contract=src.contract)
        ov = clock_overrides_from_motion(res)
        pinned = estimate_clock(src, contract=src.contract, overrides=ov)
    # the latency-floor estimate cannot see the 8 ms floor (VICON's is 1 ms): about 7 ms short
    assert plain.for_sensor("flir").offset_ms == pytest.approx(FLIR_OFFSET_MS - 7.0, abs=1.0)
    assert pinned.for_sensor("flir").offset_ms == pytest.approx(res["thermal"].offset_ns / 1e6, abs=0.01)
    assert set(ov) == {"flir"}
    # a configured offset wins over the estimate
    kept = clock_overrides_from_motion(res, {"flir": ClockOverride(offset_ms=1.0)})
    assert kept["flir"].offset_ms == 1.0


def test_check_motion_prints_each_offset(offset_recording, capsys):
    import json

    from uav_replay.cli.main import main

    main(["check", str(offset_recording), "--motion", "--json"])
    body = json.loads(capsys.readouterr().out)
    th = body["motion_offsets"]["thermal"]
    assert th["ok"] and abs(th["offset_ms"] - FLIR_OFFSET_MS) <= 6.0 and 0 < th["precision_ms"] < 3.0
    assert "lidar" in body["motion_offsets"]
    main(["check", str(offset_recording), "--motion"])
    text = capsys.readouterr().out
    assert "motion-based offset to VICON" in text and "thermal" in text and " ms +- " in text


HOKUYO_OFFSET_MS = -20.0


@pytest.fixture(scope="session")
def lidar_recording(tmp_path_factory):
    """30 s of the default flight (small images: only the lidar is measured here), lidar stamps
    20 ms behind capture. The drone is in the scan plane in ~400 scans, in several passes."""
    from uav_replay.app.simulate import simulate_to_file

    base = Scenario()
    sc = replace(base, clock=Clocks(hokuyo=ClockParams(HOKUYO_OFFSET_MS, 5.0, 2.0, 0.4)),
                 rgb=replace(base.rgb, width_px=320, height_px=180),
                 thermal=replace(base.thermal, width_px=160, height_px=128))
    path = tmp_path_factory.mktemp("motion_lidar") / "lidar.mcap"
    simulate_to_file(path, sc, seed=21, duration_s=30.0)
    return path


def test_lidar_bearing_recovers_the_offset_within_6_ms(lidar_recording):
    with open_source(lidar_recording) as src:
        r = motion_offsets(src, sensors=("lidar",))["lidar"]
    assert r.ok and r.samples >= 300
    assert abs(r.offset_ns / 1e6 - HOKUYO_OFFSET_MS) <= 6.0  # measured 0.7-2.2 ms on three 30 s flights
    assert r.precision_ns < 3e6


def test_lidar_offset_needs_enough_scans_in_its_plane(lidar_recording):
    from uav_replay.app.offsets import CollectParams

    with open_source(lidar_recording) as src:
        r = motion_offsets(src, sensors=("lidar",), collect=CollectParams(lidar_min_scans=10_000))["lidar"]
    assert not r.ok and 50 < r.samples < 10_000 and "at least 10000 scans with the drone in the lidar plane" in r.reason


def test_lidar_gives_no_offset_from_a_flight_that_barely_reaches_its_plane(offset_recording):
    # 2.5 s: the drone is in the scan plane in a handful of scans; no estimate rather than a guess
    with open_source(offset_recording) as src:
        r = motion_offsets(src, sensors=("lidar",))["lidar"]
    assert not r.ok and r.samples < 10 and "at least 50 scans with the drone in the lidar plane" in r.reason
    assert r.precision_ns == float("inf")


def test_an_estimate_from_a_track_off_the_drone_is_refused(offset_recording):
    """The same motion 150 px beside the drone (a reflection): the bias fit alone would time it
    perfectly; it does not follow the projected truth, so it is no estimate. A lamp: none either."""
    from uav_replay.app.offsets import follow_fraction, offsets_from_tracks

    with open_source(offset_recording) as src:
        tracks = collect_tracks(src, sensors=("thermal",), truth_boxes=True)
    good = offsets_from_tracks(tracks, sensors=("thermal",))["thermal"]
    assert good.ok and good.follow_fraction > 0.9
    t, m = tracks.meas_t_ns["thermal"], np.asarray(tracks.meas["thermal"])
    assert follow_fraction(tracks, "thermal", t, m, offset_ns=good.offset_ns) == good.follow_fraction
    ghost = replace(tracks, meas={"thermal": list(m + [150.0, 0.0])})
    r = offsets_from_tracks(ghost, sensors=("thermal",))["thermal"]
    assert not r.ok and r.offset_ns == 0 and r.follow_fraction < 0.1
    assert "not on the drone" in r.reason and "no estimate" in r.reason
    rng = np.random.default_rng(0)
    lamp = replace(tracks, meas={"thermal": list(np.array([600.0, 40.0]) + rng.normal(0, 1.0, m.shape))})
    r = offsets_from_tracks(lamp, sensors=("thermal",))["thermal"]
    assert not r.ok and r.offset_ns == 0 and "no estimate" in r.reason


def test_an_optimum_at_the_search_bound_gives_no_offset(offset_recording):
    """A search range that excludes the true 30 ms: the optimum sits on its edge, and there is no estimate."""
    from uav_replay.pipeline.motion import MotionParams

    with open_source(offset_recording) as src:
        r = motion_offsets(src, sensors=("thermal",), truth_boxes=True,
                           params=MotionParams(min_lag_ms=-20.0, max_lag_ms=10.0))["thermal"]
    assert r.at_bound and not r.ok and r.offset_ns == 0 and "search bound (+10 ms)" in r.reason
