"""Field-path reading (replay/fields.py) and stamps without decoding (decode.stamp_reader), on
messages written by the libraries other rigs use: mcap-ros2 dynamic serialisation, the Foxglove
SDK's protobuf classes, JSON."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from uav_replay.errors import SchemaError
from uav_replay.replay.decode import STAMP_HEAD_BYTES, Decoders, stamp_reader
from uav_replay.replay.fields import FieldMap, field_names, json_schema_tree, ros2_tree, sample_tree
from uav_replay.schemas.contract import DEFAULT_CONTRACT, FieldPath, Role, with_fields
from uav_replay.schemas.records import CameraInfoRecord, ExposureRecord, TransformRecord

POSE = ("std_msgs/Header header\ngeometry_msgs/Pose pose\n" + "=" * 80 + "\nMSG: std_msgs/Header\n"
        "builtin_interfaces/Time stamp\nstring frame_id\n" + "=" * 80 + "\nMSG: builtin_interfaces/Time\n"
        "int32 sec\nuint32 nanosec\n" + "=" * 80 + "\nMSG: geometry_msgs/Pose\ngeometry_msgs/Point position\n"
        "geometry_msgs/Quaternion orientation\n" + "=" * 80 + "\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\n"
        "float64 z\n" + "=" * 80 + "\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\n"
        "float64 w 1\n")


def _schema(name, encoding, data):
    return SimpleNamespace(name=name, encoding=encoding, data=data, id=1)


def _spec(role, **fields):
    contract = with_fields(DEFAULT_CONTRACT, {role.value: {k: FieldPath(*v) if isinstance(v, tuple) else FieldPath(v)
                                                          for k, v in fields.items()}} if fields else {})
    return contract.spec(role)


def test_a_custom_pose_type_is_a_transform_with_zero_config():
    from mcap_ros2._dynamic import serialize_dynamic

    name = "geometry_msgs/msg/PoseStamped"
    data = serialize_dynamic(name, POSE)[name]({"header": {"stamp": {"sec": 5, "nanosec": 7}, "frame_id": "world"},
                                                "pose": {"position": {"x": 1.0, "y": 2.0, "z": 3.0},
                                                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
    schema = _schema(name, "ros2msg", POSE.encode())
    rec = Decoders().decoder_for(schema, "cdr", spec=_spec(Role.VICON_DRONE))(data)
    assert isinstance(rec, TransformRecord) and rec.stamp_ns == 5_000_000_007 and rec.parent_frame == "world"
    assert rec.translation_m.tolist() == [1.0, 2.0, 3.0] and rec.rotation_xyzw.tolist() == [0, 0, 0, 1]
    assert stamp_reader(schema, "cdr", None)(data[:STAMP_HEAD_BYTES]) == 5_000_000_007  # header first


def test_millimetres_and_a_configured_stamp_path():
    spec = _spec(Role.VICON_RIG, translation_m=("p", "mm"), stamp=("t", "ms"), rotation_xyzw="q")
    tree = {"t": "number", "p": "array", "q": "array"}
    rec = FieldMap(spec, tree, what="json").record({"t": 1500.0, "p": [1000, 20, 3], "q": [0, 0, 1, 0]})
    assert rec.stamp_ns == 1_500_000_000 and rec.translation_m.tolist() == [1.0, 0.02, 0.003]
    assert rec.rotation_xyzw.tolist() == [0, 0, 1, 0]


def test_calibration_from_a_json_schema_with_other_names():
    schema = {"type": "object", "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "width": {"type": "integer"}, "height": {"type": "integer"},
        "camera_matrix": {"type": "array", "items": {"type": "number"}}}}
    fmap = FieldMap(_spec(Role.RGB_INFO), json_schema_tree(schema), what="json")
    rec = fmap.record({"timestamp": {"sec": 1, "nsec": 2}, "width": 640, "height": 480,
                       "camera_matrix": [500, 0, 320, 0, 500, 240, 0, 0, 1]})
    assert isinstance(rec, CameraInfoRecord) and rec.k[0, 2] == 320 and rec.d.size == 0
    assert rec.distortion_model == "plumb_bob" and rec.stamp_ns == 1_000_000_002


def test_no_field_fits_names_the_fields_the_message_has():
    tree = sample_tree({"timestamp": {"sec": 1, "nsec": 2}, "gain": 3.0, "shutter": {"ms": 4}})
    with pytest.raises(SchemaError) as e:
        FieldMap(_spec(Role.RGB_EXPOSURE), tree, what="json")
    msg = str(e.value)
    assert msg.startswith("/iphone/exposure (json): no field for rgb_exposure.iso")
    assert "the message has: timestamp.sec, timestamp.nsec, gain, shutter.ms" in msg and "\n" not in msg


def test_a_configured_path_that_holds_a_message_is_refused():
    tree = ros2_tree("rig_msgs/E", "std_msgs/Header header\nfloat32 iso\nrig_msgs/T exposure\n" + "=" * 80
                     + "\nMSG: rig_msgs/T\nfloat64 ms\n")
    assert "exposure.ms" in field_names(tree)
    with pytest.raises(SchemaError, match=r"exposure_time_s = 'exposure' is a message with ms, which cannot hold"):
        FieldMap(_spec(Role.RGB_EXPOSURE, exposure_time_s="exposure"), tree, what="rig_msgs/E")


def test_foxglove_protobuf_stamps_are_read_on_the_wire_from_the_head():
    """(test_foreign.py reads the stamps of files the Foxglove SDK itself wrote.)"""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms as PbTransforms
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as PbRawImage
    from mcap_protobuf.schema import build_file_descriptor_set

    img = PbRawImage()
    img.timestamp.seconds, img.timestamp.nanos = 1_700_000_123, 456_789_012
    img.width, img.height, img.encoding, img.data = 640, 512, "mono8", bytes(640 * 512)
    schema = _schema("foxglove.RawImage", "protobuf", build_file_descriptor_set(PbRawImage).SerializeToString())
    read = stamp_reader(schema, "protobuf", None)
    assert read(img.SerializeToString()[:STAMP_HEAD_BYTES]) == 1_700_000_123_456_789_012
    tfs = PbTransforms()
    t = tfs.transforms.add()
    t.timestamp.seconds, t.timestamp.nanos, t.parent_frame_id = 9, 8, "world"
    schema = _schema("foxglove.FrameTransforms", "protobuf", build_file_descriptor_set(PbTransforms).SerializeToString())
    assert stamp_reader(schema, "protobuf", None)(tfs.SerializeToString()) == 9_000_000_008
    assert stamp_reader(schema, "protobuf", None)(b"") is None  # empty: no transform, no stamp


def test_json_stamps_with_a_cut_payload_and_a_configured_path():
    msg = json.dumps({"frame_id": "x" * 300, "timestamp": {"sec": 3, "nsec": 4}}).encode()
    read = stamp_reader(None, "json", None)
    assert read(msg) == 3_000_000_004
    assert read(msg[:STAMP_HEAD_BYTES]) is None  # the stamp lies past the head: not guessed
    assert read(json.dumps({"timestamp": {"sec": 3, "nsec": 4}, "pad": "y" * 500}).encode()[:STAMP_HEAD_BYTES]) \
        == 3_000_000_004
    spec = _spec(Role.RGB_EXPOSURE, stamp=("t_us", "us"))
    assert stamp_reader(None, "json", spec)(b'{"t_us": 1500}') == 1_500_000


def test_exposure_from_a_schemaless_json_channel():
    first = b'{"timestamp": {"sec": 1, "nsec": 0}, "iso": 800, "exposure_time": 0.02}'
    dec = Decoders().decoder_for(None, "json", spec=_spec(Role.RGB_EXPOSURE), first_message=lambda: first)
    rec = dec(first)
    assert isinstance(rec, ExposureRecord) and (rec.iso, rec.exposure_time_s, rec.stamp_ns) == (800.0, 0.02, 10**9)
    assert np.isclose(dec(b'{"timestamp": {"sec": 2, "nsec": 0}, "iso": 2304, "exposure_time": 0.033}').iso, 2304)


def _rig_exposure_protobuf():
    """A rig's own protobuf exposure type (Timestamp, double iso, Duration exposure), its
    FileDescriptorSet as an MCAP protobuf schema carries it, and one serialized message."""
    from google.protobuf import descriptor_pb2, descriptor_pool, duration_pb2, message_factory, timestamp_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    for dep in (timestamp_pb2, duration_pb2):
        dep.DESCRIPTOR.CopyToProto(fds.file.add())
    f = fds.file.add(name="rig/exposure.proto", package="rig", syntax="proto3",
                     dependency=["google/protobuf/timestamp.proto", "google/protobuf/duration.proto"])
    m = f.message_type.add(name="Exposure")
    m.field.add(name="timestamp", number=1, type=11, type_name=".google.protobuf.Timestamp", label=1)
    m.field.add(name="iso", number=2, type=1, label=1)
    m.field.add(name="exposure", number=3, type=11, type_name=".google.protobuf.Duration", label=1)
    pool = descriptor_pool.DescriptorPool()
    for fp in fds.file:
        pool.Add(fp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("rig.Exposure"))
    msg = cls()
    msg.timestamp.seconds, msg.timestamp.nanos, msg.iso = 1_700_000_000, 250_000_000, 1600.0
    msg.exposure.seconds, msg.exposure.nanos = 0, 33_000_000
    return _schema("rig.Exposure", "protobuf", fds.SerializeToString()), msg.SerializeToString()


def test_a_rig_protobuf_exposure_type_with_zero_config():
    schema, data = _rig_exposure_protobuf()
    rec = Decoders().decoder_for(schema, "protobuf", spec=_spec(Role.RGB_EXPOSURE))(data)
    assert isinstance(rec, ExposureRecord)
    assert (rec.stamp_ns, rec.iso, rec.exposure_time_s) == (1_700_000_000_250_000_000, 1600.0, pytest.approx(0.033))
    assert stamp_reader(schema, "protobuf", None)(data[:STAMP_HEAD_BYTES]) == 1_700_000_000_250_000_000


def test_a_foxglove_json_frame_transform_is_a_vicon_pose():
    msg = {"timestamp": {"sec": 4, "nsec": 5}, "parent_frame_id": "world", "child_frame_id": "phantom",
           "translation": {"x": 1.0, "y": 2.0, "z": 3.0}, "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    data = json.dumps(msg).encode()
    rec = Decoders().decoder_for(None, "json", spec=_spec(Role.VICON_DRONE), first_message=lambda: data)(data)
    assert (rec.stamp_ns, rec.parent_frame, rec.child_frame) == (4_000_000_005, "world", "phantom")
    assert rec.translation_m.tolist() == [1.0, 2.0, 3.0]
