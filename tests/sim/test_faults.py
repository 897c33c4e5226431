import numpy as np

from uav_replay.sim.faults import NS, capture_times_ns, plan_stream, sensor_stamps_ns, written_latency_ns
from uav_replay.sim.scenario import ClockParams

T0 = 1_700_000_000_000_000_000


def _plan(clock, rate=100.0, duration=20.0, seed=1, **kw):
    return plan_stream(clock=clock, rate_hz=rate, duration_s=duration, t0_ns=T0, rng=np.random.default_rng(seed), **kw)


def test_capture_grid_and_count():
    c = capture_times_ns(60.0, 2.0, T0)
    assert len(c) == 120 and c[0] == T0 and c[1] - c[0] == 16_666_667


def test_stamp_offset_drift_and_jump_are_exact():
    clock = ClockParams(offset_ms=35.0, drift_ppm=20.0, jump_at_s=10.0, jump_ms=50.0)
    c = np.array([T0, T0 + 5 * NS, T0 + 10 * NS])
    s = sensor_stamps_ns(c, clock, T0)
    assert s[0] - c[0] == 35_000_000
    assert s[1] - c[1] == 35_000_000 + 100_000          # 20 ppm of 5 s = 100 us
    assert s[2] - c[2] == 35_000_000 + 200_000 + 50_000_000


def test_bookkeeping_balances_and_log_order():
    clock = ClockParams(drop_rate=0.02, duplicate_rate=0.01, reorder_rate=0.01, latency_floor_ms=3.0,
                        gap_start_s=5.0, gap_duration_s=2.0)
    p = _plan(clock)
    t = p.truth
    assert t["expected"] == 2000 and t["gap_lost"] == 200
    assert t["expected"] - len(t["dropped_stamps_ns"]) - t["gap_lost"] + len(t["duplicated_stamps_ns"]) == t["written"]
    assert t["written"] == len(p.index)
    assert np.all(np.diff(p.log_ns) >= 0)
    assert np.all(p.log_ns - p.capture_ns >= 3_000_000)     # latency floor
    assert len(t["reordered_stamps_ns"]) > 0
    # every reordered stamp really arrives after a later stamp
    for s in t["reordered_stamps_ns"]:
        k = int(np.nonzero(p.stamp_ns == s)[0][0])
        assert p.stamp_ns[:k].max() > s
    # nothing captured inside the gap is written
    rel = (p.capture_ns - T0) / NS
    assert not np.any((rel >= 5.0) & (rel < 7.0))
    assert t["gaps"] == [{"start_s": 5.0, "end_s": 7.0}]


def test_no_faults_writes_everything_once():
    p = _plan(ClockParams(), rate=1.0, duration=10.0, faults=False)
    assert list(p.index) == list(range(10)) and p.truth["written"] == 10


def test_mirror_writes_exactly_the_given_frames():
    src = _plan(ClockParams(drop_rate=0.05, duplicate_rate=0.02))
    idx, lat = written_latency_ns(src)
    m = _plan(ClockParams(drop_rate=0.05), seed=2, only_indices=idx, latency_ns=lat)
    assert sorted(m.index.tolist()) == idx.tolist()
    assert m.truth["dropped_stamps_ns"] == src.truth["dropped_stamps_ns"]
    assert m.truth["duplicated_stamps_ns"] == []


def test_same_rng_same_plan():
    a, b = _plan(ClockParams(drop_rate=0.05)), _plan(ClockParams(drop_rate=0.05))
    assert np.array_equal(a.log_ns, b.log_ns) and a.truth == b.truth
    c = _plan(ClockParams(drop_rate=0.05), seed=3)
    assert not np.array_equal(a.index, c.index)
