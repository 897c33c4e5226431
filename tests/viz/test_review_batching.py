"""``viz.review`` / ``viz.rrd`` / ``app.session`` cost cuts: every per-frame entity sent as columns, an
empty row only after something was shown, the clock fitted from the check's stamps. Read back with
the Rerun SDK."""

from __future__ import annotations

import gc
from collections import Counter

import numpy as np
import pytest

from uav_replay.app.runner import Runner, RunParams
from uav_replay.app.session import RunOutputs, run_recording
from uav_replay.replay.source import open_source
from uav_replay.viz import paths, readback, rrd

THERMAL_ONLY = RunParams(cameras=("thermal",))


def _latest(times: list[int], values: list, t: int):
    """What the viewer shows at ``t`` (latest-at): the last row at or before ``t``; None = nothing."""
    j = int(np.searchsorted(np.asarray(times), t, side="right")) - 1
    return values[j] if j >= 0 else None


@pytest.fixture(scope="module")
def batched_run(sim_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("batched")
    res = run_recording(sim_recording, params=THERMAL_ONLY, outputs=RunOutputs(out / "r.rrd", None), progress=False)
    with open_source(sim_recording) as src:
        frames = list(Runner(src, params=THERMAL_ONLY).frames_iter())
    return res, frames


def test_scalar_columns_round_trip(tmp_path) -> None:
    path = tmp_path / "s.rrd"
    rec = rrd.new_recording("test-scalars")
    rec.save(path)
    cols = rrd.Columns(rec, max_rows=3)  # the 4th row forces a second send
    t0 = 1_700_000_000_000_000_000
    for i, v in enumerate([1.5, -2.0, 3.25, 4.0]):
        cols.set_time(t0 + i * 33_000_000, modality="thermal", frame=10 + i)
        rrd.log_scalar(cols, "metrics/x", v)
    cols.set_time(t0 + 7)  # no frame: the time timeline only
    rrd.log_scalar(cols, "metrics/y", 9.0)
    cols.flush()
    rec.flush()
    del rec, cols
    gc.collect()
    times, values = readback.column(path, "metrics/x", "Scalars:scalars")
    assert times == [t0 + i * 33_000_000 for i in range(4)]
    assert [v[0] for v in values] == [1.5, -2.0, 3.25, 4.0]
    frames, _ = readback.column(path, "metrics/x", "Scalars:scalars", timeline=paths.TIMELINE_THERMAL_FRAME)
    assert frames == [10, 11, 12, 13]
    times, values = readback.column(path, "metrics/y", "Scalars:scalars")
    assert times == [t0 + 7] and values[0] == [9.0]


def test_errors_and_latencies_one_row_per_frame(batched_run) -> None:
    res, frames = batched_run
    want = {f.t_ns: float(f.position_m[0] - f.truth_m[0]) for f in frames
            if f.position_m is not None and f.truth_m is not None}
    times, values = readback.column(res.rrd, paths.error_path("thermal", "x"), "Scalars:scalars")
    assert len(want) > 20 and dict(zip(times, (v[0] for v in values))) == pytest.approx(want)
    times, _ = readback.column(res.rrd, paths.latency_path("detect_thermal"), "Scalars:scalars")
    assert times == [f.t_ns for f in frames]


def test_viewer_shows_exactly_the_pipeline_boxes_at_every_frame(batched_run) -> None:
    res, frames = batched_run
    for kind, attr in (("detection", "detection_xyxy_px"), ("truth", "truth_xyxy_px")):
        entity = paths.boxes_path("thermal", kind)
        times, values = readback.column(res.rrd, entity, "Boxes2D:half_sizes")
        rows = [(t, bool(v)) for t, v in zip(times, values)]  # a row of no boxes = nothing shown
        want = [getattr(f, attr) is not None for f in frames]
        # frames sharing one time (duplicated messages in the recording) are ordered by row, not by
        # time: compare the viewer's state at the times only one frame has
        count = Counter(f.t_ns for f in frames)
        single = [i for i, f in enumerate(frames) if count[f.t_ns] == 1]
        shown = [bool(_latest([r[0] for r in rows], [r[1] for r in rows], frames[i].t_ns)) for i in single]
        assert len(single) > 50 and shown == [want[i] for i in single], kind
        # an empty row only where something was shown just before: one per visible -> empty transition
        clears = [t for t, on in rows if not on]
        transitions = [f.t_ns for f, a, b in zip(frames[1:], want, want[1:]) if a and not b]
        assert clears == transitions, kind
    assert any(not f.truth_visible for f in frames) and any(f.truth_visible for f in frames)


def test_image_blobs_round_trip_and_the_sink_is_waited_for(tmp_path) -> None:
    path = tmp_path / "b.rrd"
    rec = rrd.new_recording("test-blobs")
    rec.save(path)
    # 64 kB frames, a send every 4 rows; a bound below one send's bytes: every send waits for the sink
    cols = rrd.Columns(rec, max_rows=4, max_pending_bytes=65536)
    t0 = 1_700_000_000_000_000_000
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, 256 * 256, dtype=np.uint8) for _ in range(24)]
    for i, px in enumerate(frames):
        cols.set_time(t0 + i * 33_000_000, modality="thermal", frame=i)
        data = memoryview(px.tobytes()).toreadonly() if i % 2 else px.tobytes()  # both kinds of buffer
        rrd.log_mono_pixels(cols, "thermal", data, width_px=256, height_px=256)
        assert cols._watch.sent - cols._watch.written <= 65536  # the backlog stays bounded
    cols.close()
    assert cols.sink_waits == 6  # one per send of 4 rows
    assert cols._watch.written == cols._watch.sent == 24 * 65536 and cols._watch._thread is None
    # an image entity reaching max_bytes is sent alone, before max_rows
    alone = rrd.Columns(rec, max_rows=1000, max_bytes=3 * 65536, max_pending_bytes=1 << 40)
    for i in range(7):
        alone.set_time(t0 + 10**10 + i, modality="thermal", frame=24 + i)
        rrd.log_mono_pixels(alone, "thermal", frames[i].tobytes(), width_px=256, height_px=256)
        rrd.log_scalar(alone, paths.latency_path("thermal"), 1.0)  # small rows stay buffered
    assert alone._watch.sent == 6 * 65536 and alone.sink_waits == 0  # two sends of 3 frames; the 7th is held
    alone.close()
    assert alone._watch.sent == 7 * 65536
    del rec, cols, alone
    gc.collect()
    times, values = readback.column(path, paths.image_path("thermal"), "Image:buffer")
    assert times == [t0 + i * 33_000_000 for i in range(24)] + [t0 + 10**10 + i for i in range(7)]
    for got, want in zip(values, frames + frames[:7]):
        np.testing.assert_array_equal(np.asarray(got[0], np.uint8), want)
    with pytest.raises(ValueError):
        rrd.log_mono_pixels(rrd.Columns(rrd.new_recording("x")), "thermal", b"123", width_px=2, height_px=2)
