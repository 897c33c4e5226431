from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from uav_replay.errors import OutputExistsError
from uav_replay.replay.writer import RecordingWriter, partial_path
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        ScanRecord, TransformRecord, TransformsRecord, TruthBox, TruthBoxesRecord)


def _records():
    img = (np.arange(64 * 48, dtype=np.uint32) % 251).astype(np.uint8).reshape(48, 64)
    q = np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])
    return [
        (Role.RGB_IMAGE, CompressedImageRecord(-5, "iphone_optical", "jpeg", b"\xff\xd8abc")),
        (Role.THERMAL_IMAGE, RawImageRecord.from_array(7, "flir_optical", img)),
        (Role.RGB_INFO, CameraInfoRecord(8, "iphone_optical", 1920, 1080, np.diag([1400.0, 1400.0, 1.0]), np.zeros(5))),
        (Role.RGB_EXPOSURE, ExposureRecord(9, "iphone_optical", 6400.0, 1 / 32)),
        (Role.LIDAR, ScanRecord(10, "hokuyo", -np.pi / 2, np.pi / 2, np.pi / 720, 0.0, 0.025, 0.02, 30.0,
                                np.array([1.0, np.nan, np.inf], np.float32))),
        (Role.VICON_DRONE, TransformRecord(11, "world", "phantom", np.array([1.0, 2.0, 3.0]), q)),
        (Role.TF_STATIC, TransformsRecord((TransformRecord(0, "rig", "hokuyo", np.zeros(3), q),))),
        (Role.TRUTH_RGB_BOXES, TruthBoxesRecord(9, "iphone_optical", (TruthBox(1.5, 2, 30, 40, True, 0.25),))),
    ]


def test_round_trip_every_record_type(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    recs = _records()
    with RecordingWriter(path) as w:
        for i, (role, rec) in enumerate(recs):
            w.write(role, rec, log_time_ns=100 + i)
        w.add_json_metadata("uav_replay.truth", {"seed": 3})
    assert not partial_path(path).exists()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        got = list(reader.iter_decoded_messages(log_time_order=True))
        meta = list(reader.iter_metadata())
    assert [m.log_time for _, _, m, _ in got] == [100 + i for i in range(len(recs))]
    for (role, rec), (_, _, _, msg) in zip(recs, got):
        back = type(rec).from_ros(msg)
        if isinstance(rec, RawImageRecord):
            assert np.array_equal(back.to_array(), rec.to_array())
        elif isinstance(rec, ScanRecord):
            np.testing.assert_array_equal(back.ranges_m, rec.ranges_m)
        elif isinstance(rec, TransformsRecord):
            (a,), (b,) = back.transforms, rec.transforms
            assert (a.parent_frame, a.child_frame, a.stamp_ns) == (b.parent_frame, b.child_frame, b.stamp_ns)
            np.testing.assert_allclose(a.rotation_xyzw, b.rotation_xyzw)
        elif isinstance(rec, TransformRecord):
            np.testing.assert_allclose(back.rotation_xyzw, rec.rotation_xyzw)
            np.testing.assert_allclose(back.translation_m, rec.translation_m)
        elif isinstance(rec, CameraInfoRecord):
            np.testing.assert_array_equal(back.k, rec.k)
        else:
            assert back == rec
    assert meta[0].name == "uav_replay.truth" and meta[0].metadata == {"json": '{"seed": 3}'}


def test_existing_output_is_refused_and_kept(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(OutputExistsError, match="--force"):
        RecordingWriter(path)
    assert path.read_bytes() == b"precious"


def test_abort_leaves_nothing(tmp_path) -> None:
    path = tmp_path / "r.mcap"
    with pytest.raises(RuntimeError):
        with RecordingWriter(path) as w:
            w.write(Role.RGB_EXPOSURE, ExposureRecord(1, "x", 100.0, 0.01), log_time_ns=1)
            raise RuntimeError("interrupted")
    assert not path.exists() and not partial_path(path).exists()


def test_an_interrupt_while_aborting_still_removes_the_partial(tmp_path) -> None:
    """The close in abort() flushes the buffered rest; a SIGTERM there (KeyboardInterrupt, as the
    CLI turns it) must neither be lost nor leave the .partial."""
    path = tmp_path / "r.mcap"
    w = RecordingWriter(path)
    w.write(Role.RGB_EXPOSURE, ExposureRecord(1, "x", 100.0, 0.01), log_time_ns=1)
    real_close = w._file.close

    def interrupted_close() -> None:
        real_close()
        raise KeyboardInterrupt

    w._file.close = interrupted_close
    with pytest.raises(KeyboardInterrupt):
        w.abort()
    assert not path.exists() and not partial_path(path).exists()
