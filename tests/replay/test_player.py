"""Player pacing and windows; FrameCursor next / previous / seek."""

from __future__ import annotations

import pytest

from tests.replay.timing_data import T0_NS, write_timed_recording
from uav_replay.errors import UsageError
from uav_replay.replay.clock import estimate_clock
from uav_replay.replay.player import FrameCursor, Player, parse_time, resolve_window
from uav_replay.replay.source import open_source


class FakeClock:
    """Injected wall clock: sleeping advances it; records every sleep."""

    def __init__(self):
        self.now, self.sleeps = 100.0, []

    def sleep(self, d):
        self.sleeps.append(d)
        self.now += d

    def monotonic(self):
        return self.now


class CountingSource:
    """A real source that counts the raw messages it hands out (to prove seeks read little)."""

    def __init__(self, src):
        self.src, self.read = src, 0
        self.start_ns, self.contract = src.start_ns, src.contract

    def iter_raw(self, *a, **k):
        for m in self.src.iter_raw(*a, **k):
            self.read += 1
            yield m

    def iter_decoded(self, *a, **k):
        for m in self.src.iter_decoded(*a, **k):
            self.read += 1
            yield m


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("player") / "p.mcap"
    write_timed_recording(path, duration_s=4.0, seed=4)
    with open_source(path) as src:
        return path, estimate_clock(src)


def test_rate_paces_by_log_time(rec):
    path, clock = rec
    with open_source(path) as src:
        fc = FakeClock()
        msgs = list(Player(src, rate=2.0, sleep=fc.sleep, monotonic=fc.monotonic).messages())
        span_s = (msgs[-1].log_time_ns - msgs[0].log_time_ns) * 1e-9
        assert fc.now - 100.0 == pytest.approx(span_s / 2.0, abs=1e-6)
        assert [m.log_time_ns for m in msgs] == sorted(m.log_time_ns for m in msgs)
        fast = FakeClock()
        n = sum(1 for _ in Player(src, rate=0, sleep=fast.sleep, monotonic=fast.monotonic).messages())
        assert n == len(msgs) and fast.sleeps == []


def test_window_and_topics(rec):
    path, clock = rec
    with open_source(path) as src:
        lo, hi = resolve_window(src, start_s=1.0, end_s=2.0)
        assert (lo, hi) == (src.start_ns + 1_000_000_000, src.start_ns + 2_000_000_000)
        msgs = list(Player(src, start_ns=lo, end_ns=hi, topics=["/hokuyo/scan"]).messages())
        assert len(msgs) == 40 and all(lo <= m.log_time_ns < hi and m.topic == "/hokuyo/scan" for m in msgs)
        bundles = list(Player(src, clock=clock, start_ns=lo, end_ns=hi).bundles(cameras=("thermal",)))
        assert len(bundles) == 30 and all(b.camera == "thermal" for b in bundles)
        assert resolve_window(src, start_ns=5, end_s=1.0)[0] == 5
        with pytest.raises(UsageError):
            resolve_window(src, start_s=2.0, end_s=1.0)
    with pytest.raises(ValueError):
        Player(None, rate=-1)


def test_parse_time():
    assert parse_time("12.5") == ("s", 12.5) and parse_time("3s") == ("s", 3.0)
    assert parse_time("1700000000000000000") == ("ns", 1700000000000000000)
    assert parse_time("42ns") == ("ns", 42)
    with pytest.raises(UsageError):
        parse_time("soon")


def test_cursor_steps_back_and_forth_consistently(rec):
    path, clock = rec
    with open_source(path) as src:
        cur = FrameCursor(src, clock=clock, history=8, backstep_ns=200_000_000)
        forward = [cur.next() for _ in range(30)]
        key = lambda b: (b.log_time_ns, b.topic)  # noqa: E731
        back = [cur.previous() for _ in range(29)]
        assert [key(b) for b in back] == [key(b) for b in forward[-2::-1]]  # past the 8-frame history too
        assert cur.previous() is None and key(cur.current) == key(forward[0])
        again = [cur.next() for _ in range(29)]
        assert [key(b) for b in again] == [key(b) for b in forward[1:]]


def test_seek_uses_the_time_window(rec):
    path, clock = rec
    with open_source(path) as raw_src:
        src = CountingSource(raw_src)
        cur = FrameCursor(src, clock=clock)
        target = T0_NS + 3_000_000_000
        b = cur.seek(target)
        assert b.t_ns >= target and b.t_ns - target < 1e9 / 30
        assert src.read < 0.6 * sum(1 for _ in raw_src.iter_raw())  # did not read from the start
        prev = cur.previous()
        assert prev.t_ns < b.t_ns and cur.next().log_time_ns == b.log_time_ns
        assert cur.seek(T0_NS + 10_000_000_000) is None
