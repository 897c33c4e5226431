"""``replay.decode``: ROS 2 CDR and Foxglove protobuf into records; stamps straight from CDR."""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.writer import Writer
from mcap_protobuf.writer import Writer as ProtobufWriter

from uav_replay.replay.decode import cdr_stamp_ns, stamp_ns_of
from uav_replay.replay.source import RawMessage, open_source
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas import ros2
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        ScanRecord, TransformRecord, TransformsRecord, TruthBox, TruthBoxesRecord)

Q = np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])


def _records():
    img = (np.arange(64 * 48) % 251).astype(np.uint8).reshape(48, 64)
    return [
        (Role.RGB_IMAGE, CompressedImageRecord(1_500_000_000_123, "iphone_optical", "jpeg", b"\xff\xd8abc")),
        (Role.THERMAL_IMAGE, RawImageRecord.from_array(-2_000_000_001, "flir_optical", img)),
        (Role.RGB_INFO, CameraInfoRecord(8, "iphone_optical", 1920, 1080, np.diag([1400.0, 1400.0, 1.0]),
                                         np.array([0.1, -0.2, 0.0, 0.0, 0.01]))),
        (Role.RGB_EXPOSURE, ExposureRecord(9, "iphone_optical", 6400.0, 1 / 32)),
        (Role.LIDAR, ScanRecord(10, "hokuyo", -np.pi / 2, np.pi / 2, np.pi / 720, 0.0, 0.025, 0.02, 30.0,
                                np.array([1.0, np.nan, np.inf], np.float32))),
        (Role.VICON_DRONE, TransformRecord(11, "world", "phantom", np.array([1.0, 2.0, 3.0]), Q)),
        (Role.TF_STATIC, TransformsRecord((TransformRecord(12, "rig", "hokuyo", np.zeros(3), Q),
                                           TransformRecord(13, "rig", "flir_optical", np.ones(3), Q)))),
        (Role.TRUTH_RGB_BOXES, TruthBoxesRecord(14, "iphone_optical", (TruthBox(1.5, 2, 30, 40, True, 0.25),))),
    ]


def _same(a, b) -> bool:
    for name in a.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            if not np.allclose(x, y, equal_nan=True, atol=1e-6):
                return False
        elif isinstance(x, tuple):
            if len(x) != len(y) or not all(_same(u, v) if hasattr(u, "__slots__") else u == v for u, v in zip(x, y)):
                return False
        elif isinstance(x, float):
            if not np.isclose(x, y, atol=1e-6):
                return False
        elif x != y:
            return False
    return True


def test_ros2_round_trip_and_stamps(tmp_path) -> None:
    path = tmp_path / "all.mcap"
    recs = _records()
    with RecordingWriter(path) as w:
        for i, (role, rec) in enumerate(recs):
            w.write(role, rec, log_time_ns=100 + i)
    with open_source(path) as src:
        decoded = list(src.iter_decoded())
        raws = list(src.iter_raw())
        assert src.warnings == []
    assert [d.role for d in decoded] == [r for r, _ in recs]
    for d, (_, rec) in zip(decoded, recs):
        assert type(d.record) is type(rec) and _same(d.record, rec), d.record
    # header.stamp read from the bytes equals the decoded stamp, for every type (TFMessage: first).
    assert [stamp_ns_of(r) for r in raws] == [rec.stamp_ns for _, rec in recs]
    assert stamp_ns_of(raws[6]) == 12


def test_cdr_stamp_big_and_little_endian() -> None:
    le = b"\x00\x01\x00\x00" + struct.pack("<iI", 7, 999_999_999) + b"rest"
    be = b"\x00\x00\x00\x00" + struct.pack(">iI", -3, 5)
    assert cdr_stamp_ns(le) == 7_999_999_999
    assert cdr_stamp_ns(be) == -3 * 1_000_000_000 + 5
    assert cdr_stamp_ns(b"\x00\x01\x00\x00\x01") is None  # too short
    assert cdr_stamp_ns(b"\x00\x02\x00\x00" + bytes(8)) is None  # parameter-list CDR: no fixed place

    def raw(data: bytes, schema: str, encoding: str = "cdr") -> RawMessage:
        return RawMessage("/t", 1, 0, 0, 0, data, schema, "ros2msg", encoding, 0)

    tf_be = b"\x00\x00\x00\x00" + struct.pack(">I", 1) + struct.pack(">iI", 4, 6)
    assert stamp_ns_of(raw(tf_be, "tf2_msgs/msg/TFMessage")) == 4_000_000_006
    assert stamp_ns_of(raw(b"\x00\x01\x00\x00" + struct.pack("<I", 0), "tf2_msgs/msg/TFMessage")) is None
    assert stamp_ns_of(raw(le, "std_msgs/msg/String")) is None
    assert stamp_ns_of(raw(le, "sensor_msgs/msg/Image", "protobuf")) is None


def _stamp(msg, ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(ns, 1_000_000_000)


def test_foxglove_protobuf(tmp_path) -> None:
    path = tmp_path / "fox.mcap"
    img = CompressedImage(frame_id="cam", format="jpeg", data=b"\xff\xd8xyz")
    _stamp(img, 1_000_000_001)
    raw_img = RawImage(frame_id="th", width=2, height=1, encoding="mono8", step=2, data=b"\x01\x02")
    _stamp(raw_img, 2)
    scan = LaserScan(frame_id="hokuyo", start_angle=-1.0, end_angle=1.0, ranges=[1.0, 2.0, 3.0], intensities=[])
    _stamp(scan, 3)
    poses = PosesInFrame(frame_id="world")
    poses.poses.add().position.x = 4.0
    poses.poses[0].orientation.w = 1.0
    _stamp(poses, 4)
    ft = FrameTransform(parent_frame_id="world", child_frame_id="phantom")
    ft.translation.z = 1.5
    ft.rotation.w = 1.0
    _stamp(ft, 5)
    fts = FrameTransforms()
    fts.transforms.append(ft)
    cal = CameraCalibration(frame_id="cam", width=640, height=512, distortion_model="plumb_bob",
                            D=[0.0] * 5, K=[500.0, 0, 320, 0, 500.0, 256, 0, 0, 1])
    _stamp(cal, 6)
    with open(path, "wb") as f:
        w = ProtobufWriter(f)
        for i, (topic, msg) in enumerate([("/img", img), ("/raw", raw_img), ("/scan", scan), ("/poses", poses),
                                          ("/tf", ft), ("/tfs", fts), ("/cal", cal)]):
            w.write_message(topic, msg, log_time=10 + i, publish_time=10 + i)
        w.finish()
    with open_source(path) as src:
        recs = {d.raw.topic: d.record for d in src.iter_decoded()}
        assert src.warnings == []
    assert recs["/img"] == CompressedImageRecord(1_000_000_001, "cam", "jpeg", b"\xff\xd8xyz")
    assert recs["/raw"].to_array().tolist() == [[1, 2]]
    s = recs["/scan"]
    assert (s.stamp_ns, s.angle_min_rad, s.angle_max_rad, s.angle_increment_rad) == (3, -1.0, 1.0, 1.0)
    assert s.ranges_m.tolist() == [1.0, 2.0, 3.0]
    assert recs["/poses"].translation_m.tolist() == [4.0, 0.0, 0.0] and recs["/poses"].parent_frame == "world"
    assert recs["/tf"].child_frame == "phantom" and recs["/tf"].translation_m[2] == 1.5
    assert recs["/tfs"].transforms[0].stamp_ns == 5
    assert recs["/cal"].k[0, 2] == 320 and recs["/cal"].width == 640


def test_undecodable_channels_warn_once_and_never_crash(tmp_path, caplog) -> None:
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        good = w.register_schema("geometry_msgs/msg/TransformStamped", "ros2msg",
                                 ros2.schema_text("geometry_msgs/msg/TransformStamped").encode())
        broken = w.register_schema("sensor_msgs/msg/CompressedImage", "ros2msg", b"int32 a\n---\nint32 b\n!!\n")
        other = w.register_schema("my/msg/Thing", "ros2msg", b"int32 a\n")
        c_good = w.register_channel("/vicon/phantom/phantom", "cdr", good)
        c_broken = w.register_channel("/iphone/image/compressed", "cdr", broken)
        c_json = w.register_channel("/json", "json", 0)
        c_other = w.register_channel("/thing", "cdr", other)
        payload = _transform_cdr()
        for i in range(5):
            w.add_message(c_good, log_time=i, data=payload, publish_time=i)
            w.add_message(c_broken, log_time=i, data=b"\x00\x01\x00\x00junk", publish_time=i)
            w.add_message(c_json, log_time=i, data=b"{}", publish_time=i)
            w.add_message(c_other, log_time=i, data=b"\x00\x01\x00\x00\x01\x00\x00\x00", publish_time=i)
        w.finish()
    with caplog.at_level(logging.WARNING, logger="uav_replay"), open_source(path) as src:
        got = list(src.iter_decoded())
        assert [d.raw.topic for d in got] == ["/vicon/phantom/phantom"] * 5
        assert len(src.warnings) == 2
        assert "/iphone/image/compressed" in src.warnings[0] and "/json" in src.warnings[1]
        assert "unknown message encoding 'json'" in src.warnings[1]
    assert sum("skipped" in r.message for r in caplog.records) == 2
    with open_source(path) as src:  # asked for by name: a type without a record is reported
        assert list(src.iter_decoded(topics=["/thing"])) == []
        assert len(src.warnings) == 1 and "/thing" in src.warnings[0]


def _transform_cdr() -> bytes:
    from mcap_ros2._dynamic import serialize_dynamic

    enc = serialize_dynamic("geometry_msgs/msg/TransformStamped",
                            ros2.schema_text("geometry_msgs/msg/TransformStamped"))
    rec = TransformRecord(42, "world", "phantom", np.array([1.0, 2.0, 3.0]), Q)
    return enc["geometry_msgs/msg/TransformStamped"](rec.to_ros())
