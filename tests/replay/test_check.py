"""check: every injected fault is found, with exact counts and times; a clean recording passes."""

from __future__ import annotations

import pytest

from tests.replay.timing_data import DEFAULT_SENSORS, FAULTS_60S, RATES, T0_NS, faulted_60s, write_timed_recording
from uav_replay.errors import ReplayError
from uav_replay.replay.check import CheckParams, check_recording
from uav_replay.replay.source import open_source
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Role


@pytest.fixture(scope="module")
def faulted(tmp_path_factory):
    path, truth = faulted_60s(tmp_path_factory)
    with open_source(path) as src:
        return check_recording(src, recording=str(path)), truth


def test_drops_duplicates_and_backwards_match_the_truth(faulted):
    report, truth = faulted
    for role, info in truth["streams"].items():
        s = report.streams[DEFAULT_CONTRACT.topic(role)]
        missing = len(info["dropped"]) + info["gap_lost"]
        assert abs(s.drops - missing) <= max(0.1 * missing, 0), role
        assert s.duplicates == len(info["duplicated"]), role
        assert s.backwards == len(info["late"]), role
        assert s.count == info["written"]


def test_every_gap_is_reported_with_its_start_within_one_period(faulted):
    report, truth = faulted
    t0_s = (T0_NS - report.start_ns) * 1e-9
    for role, gaps in FAULTS_60S.gaps.items():
        period = 1.0 / RATES[role]
        found = report.streams[DEFAULT_CONTRACT.topic(role)].gaps
        for start_s, end_s in gaps:
            assert any(abs(g.start_s - (start_s + t0_s)) <= period and abs(g.end_s - (end_s + t0_s)) <= period
                       for g in found), (role, start_s, found)
        problems = [p for p in report.problems if p.kind == "gap" and p.topic == DEFAULT_CONTRACT.topic(role)]
        assert len(problems) == len(gaps)
        assert abs(problems[0].t_s - (gaps[0][0] + t0_s)) <= period


def test_offsets_and_drift_per_stream(faulted):
    report, _ = faulted
    floor_v = DEFAULT_SENSORS["vicon"].floor_ms
    for topic, s in report.streams.items():
        if s.sensor not in DEFAULT_SENSORS or s.role in ("rgb_info", "truth_rgb_boxes"):
            continue
        st = DEFAULT_SENSORS[s.sensor]
        assert s.offset_ms == pytest.approx(st.offset_ms - (st.floor_ms - floor_v), abs=1.0), topic
        assert s.drift_ppm == pytest.approx(st.drift_ppm, abs=5.0), topic
        # raw log - stamp is lowest where drift has pushed the stamp furthest ahead (t=0 or t=60 s)
        raw_min = st.floor_ms - st.offset_ms - max(0.0, st.drift_ppm * 60e-3)
        assert s.latency_ms[0] == pytest.approx(raw_min, abs=0.2), topic
        assert s.latency_corrected_ms[0] == pytest.approx(floor_v, abs=0.2), topic


def test_problems_fail_the_check_and_carry_times(faulted):
    report, truth = faulted
    assert not report.passed
    kinds = {p.kind for p in report.problems}
    assert {"gap", "duplicate", "backwards"} <= kinds
    dup = [p for p in report.problems if p.kind == "duplicate" and p.topic == "/iphone/exposure"]
    expected_s = sorted((s - T0_NS) * 1e-9 for s in truth["streams"][Role.RGB_EXPOSURE]["duplicated"])
    # problem times are on the host clock: stamp minus the (floor-biased) offset of 24 ms
    assert [p.t_s for p in dup] == pytest.approx([t - 0.024 for t in expected_s], abs=0.002)
    assert "drops" not in kinds  # 5 of 2400 lidar scans is under the 2 % default
    j = report.to_json()
    assert set(j) >= {"recording", "duration_s", "passed", "problems", "streams"}
    assert set(j["problems"][0]) >= {"topic", "kind", "t_s", "message"}
    stream = j["streams"]["/hokuyo/scan"]
    assert set(stream) >= {"role", "count", "nominal_hz", "rate_hz", "jitter_ms", "gaps", "drops", "duplicates",
                           "backwards", "latency_ms", "offset_ms", "drift_ppm"}
    assert set(stream["jitter_ms"]) == {"std", "p99"} and set(stream["latency_ms"]) == {"min", "median", "p99"}
    assert stream["nominal_hz"] == 40.0 and stream["rate_hz"] == pytest.approx(40.0, rel=0.005)
    assert len(report.series["/hokuyo/scan"].log_ns) == report.streams["/hokuyo/scan"].count



def test_clean_recording_passes(tmp_path):
    path = tmp_path / "clean.mcap"
    write_timed_recording(path, duration_s=3.0, seed=1)
    with open_source(path) as src:
        report = check_recording(src)
    assert report.passed, [p.line() for p in report.problems]
    assert all(s.drops == 0 and s.duplicates == 0 and s.backwards == 0 for s in report.streams.values())
    with open_source(path) as src:
        strict = check_recording(src, params=CheckParams(max_offset_ms=5.0))
    assert not strict.passed and {p.kind for p in strict.problems if p.fails} == {"offset"}
    with open_source(path) as src:
        lenient = check_recording(src, params=CheckParams(max_offset_ms=5.0, fail_on=("gap",)))
    assert lenient.passed and lenient.problems


def test_missing_streams_are_reported_not_failed(tmp_path):
    path = tmp_path / "lidar_only.mcap"
    write_timed_recording(path, duration_s=2.0, roles=(Role.LIDAR,))
    with open_source(path) as src:
        report = check_recording(src)
    assert report.passed
    assert {p.topic for p in report.problems if p.kind == "missing"} == {
        DEFAULT_CONTRACT.topic(r) for r in (Role.RGB_IMAGE, Role.RGB_EXPOSURE, Role.THERMAL_IMAGE, Role.VICON_DRONE,
                                            Role.VICON_RIG)}


def test_empty_recording_is_unusable(tmp_path):
    path = tmp_path / "empty.mcap"
    RecordingWriter(path).close()
    with open_source(path) as src, pytest.raises(ReplayError):
        check_recording(src)


def test_options_are_keyword_only(tmp_path):
    with pytest.raises(TypeError):
        check_recording(None, CheckParams())  # type: ignore[misc]
