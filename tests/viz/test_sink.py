"""``viz.rrd.FileSink``: the watched file sink's healthy paths, in process (its fault paths end a
process with ``os._exit`` by design, so they run in subprocesses: tests/reliability/test_output_faults.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uav_replay.errors import OutputBusyError
from uav_replay.outputs import partial_path
from uav_replay.viz import readback, rrd
from uav_replay.viz.blueprint import review_blueprint


def _log_some(sink: rrd.FileSink) -> None:
    cols = rrd.Columns(sink.rec, max_rows=2, sink=sink)
    for k in range(5):
        cols.set_time(1_000_000_000 + k * 33_000_000, modality="thermal", frame=k)
        rrd.log_mono_image(cols, "thermal", np.full((8, 10), k, np.uint8))
    cols.close()


def test_close_writes_the_footer_then_renames(tmp_path) -> None:
    out = tmp_path / "a" / "x.rrd"
    sink = rrd.save(rrd.new_recording("t"), out, review_blueprint())
    assert partial_path(out).is_file() and not out.exists()
    _log_some(sink)
    assert sink.close() == out
    assert out.is_file() and not partial_path(out).exists()
    assert readback.has_blueprint(out) and readback.entity_paths(out)
    assert not rrd.abandoned()


def test_a_second_sink_on_the_same_output_is_refused_and_abort_leaves_nothing(tmp_path) -> None:
    out = tmp_path / "x.rrd"
    sink = rrd.save(rrd.new_recording("t"), out, review_blueprint())
    with pytest.raises(OutputBusyError, match="is locked"):
        rrd.save(rrd.new_recording("u"), out, review_blueprint())
    _log_some(sink)
    assert sink.abort().endswith("removed")
    assert list(tmp_path.iterdir()) == []
