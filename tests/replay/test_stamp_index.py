"""The recording's stamps, read once: kept on the source and in the on-disk cache."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

import uav_replay.replay.stamp_index as stamp_mod
from uav_replay.replay.check import check_recording
from uav_replay.replay.clock import estimate_clock
from uav_replay.replay.source import open_source
from uav_replay.replay.stamp_index import ENV, StampCache, read_stamp_index, stamp_index


@pytest.fixture()
def passes(monkeypatch):
    """Counts the passes over a recording (calls of ``iter_stamps``)."""
    n = [0]
    real = stamp_mod.iter_stamps

    def counted(*a, **k):
        n[0] += 1
        return real(*a, **k)

    monkeypatch.setattr(stamp_mod, "iter_stamps", counted)
    return n


@pytest.fixture()
def rec(sim_recording, tmp_path):
    """A private copy of the session's recording (tests here touch and cut it)."""
    path = tmp_path / "rec.mcap"
    shutil.copyfile(sim_recording, path)
    return path


def _same(a, b) -> None:
    assert set(a) == set(b)
    for t in a:
        np.testing.assert_array_equal(a[t][0], b[t][0])
        np.testing.assert_array_equal(a[t][1], b[t][1])


def test_a_second_check_reads_nothing_and_reports_the_same(rec, tmp_path, passes) -> None:
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        first = check_recording(src, cache=cache)
        fresh = read_stamp_index(src).arrays
    assert passes[0] == 2
    assert len(list((tmp_path / "cache" / "stamps").glob("*.npz"))) == 1
    with open_source(rec) as src:
        idx = stamp_index(src, cache)
        again = check_recording(src, cache=cache)
    assert passes[0] == 2  # no third pass
    assert idx.from_cache
    _same(idx.arrays, fresh)
    assert again.to_json() == first.to_json()
    assert sum(len(a[0]) for a in idx.arrays.values()) > 500


def test_check_and_clock_fit_share_one_pass(rec, passes) -> None:
    with open_source(rec) as src:
        check_recording(src, cache=False)
        clock = estimate_clock(src, cache=False)
    assert passes[0] == 1
    with open_source(rec) as src:
        alone = estimate_clock(src, cache=False)
    assert passes[0] == 2
    assert clock.t_ref_ns == alone.t_ref_ns and set(clock.sensors) == {"vicon", "hokuyo", "flir", "iphone"}
    for k in alone.sensors:
        assert clock.sensors[k] == alone.sensors[k], k


def test_a_changed_file_is_read_again(rec, tmp_path, passes) -> None:
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        stamp_index(src, cache)
    st = os.stat(rec)
    os.utime(rec, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # rewritten: a new modification time
    with open_source(rec) as src:
        assert not stamp_index(src, cache).from_cache
    assert passes[0] == 2
    assert len(list((tmp_path / "cache" / "stamps").glob("*.npz"))) == 2


def test_a_damaged_cache_entry_is_ignored_and_replaced(rec, tmp_path, passes) -> None:
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        want = stamp_index(src, cache).arrays
    (entry,) = (tmp_path / "cache" / "stamps").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])  # cut in half
    with open_source(rec) as src:
        got = stamp_index(src, cache)
    assert not got.from_cache and passes[0] == 2
    _same(got.arrays, want)
    with open_source(rec) as src:
        assert stamp_index(src, cache).from_cache  # rewritten whole


def test_an_index_read_from_damaged_chunks_is_not_stored(rec, tmp_path) -> None:
    data = rec.read_bytes()
    rec.write_bytes(data[: len(data) * 2 // 3])  # cut mid-chunk: the reader warns and recovers
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        report = check_recording(src, cache=cache)
        assert src.warnings
    assert report.streams
    assert not list((tmp_path / "cache").rglob("*.npz"))


def test_the_environment_chooses_the_folder_or_none(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv(ENV, "off")
    assert StampCache.from_env() is None
    monkeypatch.setenv(ENV, str(tmp_path / "c"))
    assert StampCache.from_env().root == tmp_path / "c"
    monkeypatch.delenv(ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert StampCache.from_env().root == tmp_path / "xdg" / "uav-replay"


def test_the_least_recently_used_entries_go_past_the_bound(rec, tmp_path) -> None:
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        idx = stamp_index(src, False)
    one = None
    for i in range(4):
        cache.store(f"{i:032x}", idx)
        p = tmp_path / "cache" / "stamps" / f"{i:032x}.npz"
        os.utime(p, ns=(1_000_000_000 * (i + 1),) * 2)  # distinct ages, oldest first
        one = p.stat().st_size
    cache.max_bytes = int(2.5 * one)
    cache.store(f"{9:032x}", idx)
    left = sorted(p.stem for p in (tmp_path / "cache" / "stamps").glob("*.npz"))
    assert left == [f"{3:032x}", f"{9:032x}"]


def test_a_window_is_read_alone_unless_the_whole_index_is_at_hand(rec, tmp_path, passes) -> None:
    with open_source(rec) as src:
        whole = read_stamp_index(src)
        t0 = min(int(a[0][0]) for a in whole.arrays.values())
        w = (t0 + 500_000_000, t0 + 1_500_000_000)
        part = read_stamp_index(src, *w)
    assert passes[0] == 2
    cache = StampCache(tmp_path / "cache")
    with open_source(rec) as src:
        got = stamp_index(src, cache, start_ns=w[0], end_ns=w[1])
    assert passes[0] == 3 and not list((tmp_path / "cache").rglob("*.npz"))  # only the window, not kept
    _same(got.arrays, part.arrays)
    _same(whole.window(None, *w), part.arrays)
    with open_source(rec) as src:
        stamp_index(src, cache)  # the whole index, stored
    n = passes[0]
    with open_source(rec) as src:
        served = check_recording(src, cache=cache, start_ns=w[0], end_ns=w[1])
    assert passes[0] == n  # served from the cache
    with open_source(rec) as src:
        direct = check_recording(src, cache=False, start_ns=w[0], end_ns=w[1])
    assert passes[0] == n + 1  # (served read nothing)
    assert served.to_json() == direct.to_json()


def test_a_second_run_says_its_stamps_came_from_the_cache(rec, tmp_path, monkeypatch, passes) -> None:
    from uav_replay.app.runner import RunParams
    from uav_replay.app.session import RunOutputs, run_recording

    monkeypatch.setenv(ENV, str(tmp_path / "cache"))
    runs = [run_recording(rec, params=RunParams(passthrough=True), outputs=RunOutputs(rrd=None, report_dir=None),
                          progress=False) for _ in range(2)]
    assert passes[0] == 1  # the check and the clock fit of both runs: one pass
    assert [r.summary["check"]["stamps_from_cache"] for r in runs] == [False, True]
    assert runs[0].summary["check"] | {"stamps_from_cache": True} == runs[1].summary["check"]
    assert runs[0].summary["frames"] == runs[1].summary["frames"] and runs[0].summary["frames"]["thermal"] > 50
    assert "stamps from the cache" in runs[1].summary_text() and "cache" not in runs[0].summary_text()
