"""Property test: random byte mutations and truncations of a valid file never make the reader
raise anything but ``ReplayError``, and never hang."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.reliability.corpus import write_base
from uav_replay.errors import ReplayError
from uav_replay.replay.source import open_source

PER_EXAMPLE_S = 5


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> bytes:
    path = write_base(tmp_path_factory.mktemp("fuzz") / "small.mcap", duration_s=0.25, chunk_size=4096)
    return path.read_bytes()


def _alarm(signum, frame):
    raise TimeoutError("reader hung")


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_files_read_or_fail_cleanly(small, tmp_path, data) -> None:
    buf = bytearray(small)
    cut = data.draw(st.one_of(st.none(), st.integers(0, len(buf))), label="cut")
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(buf) - 1), st.integers(1, 255)), max_size=8),
                      label="flips")
    for at, x in flips:
        buf[at] ^= x
    if cut is not None:
        del buf[cut:]
    path = tmp_path / "m.mcap"
    path.write_bytes(bytes(buf))
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(PER_EXAMPLE_S)
    try:
        with open_source(path) as src:
            n = sum(1 for _ in src.iter_raw())
            n_dec = sum(1 for _ in src.iter_decoded())
            src.channels
            src.metadata("uav_replay.truth")
            assert n_dec <= n
            assert src.bytes_dropped <= len(buf)
    except ReplayError:
        pass
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
