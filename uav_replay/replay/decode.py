"""Message decoding into :mod:`uav_replay.schemas.records`, and header stamps read from CDR bytes.

Two encodings are understood:

* ROS 2 CDR (``message_encoding == "cdr"``, schema encoding ``ros2msg``) through
  ``mcap_ros2.decoder.DecoderFactory``, for the types in ``records.ROS_RECORDS``;
* Foxglove protobuf (``"protobuf"``) through ``mcap_protobuf.decoder.DecoderFactory``, for
  ``foxglove.{CompressedImage, RawImage, LaserScan, PoseInFrame, PosesInFrame, FrameTransform,
  FrameTransforms, CameraCalibration}``.

:func:`stamp_ns_of` reads ``header.stamp`` without decoding the payload, so ``check`` runs at
disk speed.
"""

from __future__ import annotations

import struct
from typing import Any, Callable

import numpy as np
from mcap.records import Schema

from uav_replay.schemas.records import (
    ROS_RECORDS,
    CameraInfoRecord,
    CompressedImageRecord,
    RawImageRecord,
    Record,
    ScanRecord,
    TransformRecord,
    TransformsRecord,
)

CDR = "cdr"
PROTOBUF = "protobuf"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

# ROS 2 types whose first field is ``std_msgs/Header header`` (stamp at CDR body offset 0).
HEADER_FIRST_TYPES = frozenset({
    "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/LaserScan", "sensor_msgs/msg/Imu", "sensor_msgs/msg/PointCloud2",
    "sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/MagneticField", "sensor_msgs/msg/Range",
    "geometry_msgs/msg/TransformStamped", "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/TwistStamped",
    "nav_msgs/msg/Odometry", "uav_replay_msgs/msg/CameraExposure", "uav_replay_msgs/msg/TruthBoxArray",
})

_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")
_U32_LE = struct.Struct("<I")
_U32_BE = struct.Struct(">I")
# Encapsulation ids (second byte; first is 0): 0/1 CDR BE/LE, 2/3 PL_CDR BE/LE, 6/7 CDR2 BE/LE.
_PLAIN_ENCAPSULATIONS = frozenset({0, 1, 6, 7})


def cdr_stamp_ns(data: bytes, *, body_offset: int = 0) -> int | None:
    """``builtin_interfaces/Time`` at ``body_offset`` of a CDR payload, in ns.

    :param data: the serialized message including its 4-byte encapsulation header.
    :param body_offset: offset of the stamp after the encapsulation header, bytes (4-aligned).
    :returns: ``sec * 1e9 + nanosec``, or None for a payload too short or not plain CDR.
    """
    p = 4 + body_offset
    if len(data) < p + 8 or data[0] != 0 or data[1] not in _PLAIN_ENCAPSULATIONS:
        return None
    sec, nanosec = (_STAMP_LE if data[1] & 1 else _STAMP_BE).unpack_from(data, p)
    return sec * 1_000_000_000 + nanosec


def stamp_ns_of(raw: Any) -> int | None:
    """``header.stamp`` of a CDR message in ns, read straight from its bytes (no decoding).

    :param raw: a :class:`~uav_replay.replay.source.RawMessage` (uses ``data``, ``schema_name``,
        ``message_encoding``).
    :returns: the stamp; for ``tf2_msgs/msg/TFMessage`` the first transform's; None for other
        encodings, types without a leading header, an empty TFMessage or a short payload.
    """
    if raw.message_encoding != CDR:
        return None
    name = raw.schema_name
    if name in HEADER_FIRST_TYPES:
        return cdr_stamp_ns(raw.data)
    if name == TF_MESSAGE:
        data = raw.data
        if len(data) < 8 or data[0] != 0 or data[1] not in _PLAIN_ENCAPSULATIONS:
            return None
        (count,) = (_U32_LE if data[1] & 1 else _U32_BE).unpack_from(data, 4)
        return cdr_stamp_ns(data, body_offset=4) if count else None
    return None


def _pb_stamp(msg: Any) -> int:
    ts = msg.timestamp
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def _pb_pose(stamp_ns: int, parent: str, child: str, pose: Any) -> TransformRecord:
    p, q = pose.position, pose.orientation
    return TransformRecord(stamp_ns, parent, child, np.array([p.x, p.y, p.z], np.float64),
                           np.array([q.x, q.y, q.z, q.w], np.float64))


def _pb_frame_transform(m: Any) -> TransformRecord:
    t, q = m.translation, m.rotation
    return TransformRecord(_pb_stamp(m), m.parent_frame_id, m.child_frame_id,
                           np.array([t.x, t.y, t.z], np.float64), np.array([q.x, q.y, q.z, q.w], np.float64))


def _pb_scan(m: Any) -> ScanRecord:
    ranges = np.asarray(m.ranges, np.float32)
    n = len(ranges)
    inc = (m.end_angle - m.start_angle) / (n - 1) if n > 1 else 0.0
    return ScanRecord(_pb_stamp(m), m.frame_id, float(m.start_angle), float(m.end_angle), float(inc), 0.0, 0.0,
                      0.0, float("inf"), ranges, np.asarray(m.intensities, np.float32))


def _pb_calibration(m: Any) -> CameraInfoRecord:
    return CameraInfoRecord(_pb_stamp(m), m.frame_id, int(m.width), int(m.height),
                            np.asarray(list(m.K), np.float64).reshape(3, 3), np.asarray(list(m.D), np.float64),
                            m.distortion_model or "plumb_bob")


# Foxglove protobuf schema name -> converter into our record (None = skip this message).
# PoseInFrame / PosesInFrame carry no child frame: ``child_frame`` is left empty.
FOXGLOVE_RECORDS: dict[str, Callable[[Any], Record | None]] = {
    "foxglove.CompressedImage": lambda m: CompressedImageRecord(_pb_stamp(m), m.frame_id, m.format, bytes(m.data)),
    "foxglove.RawImage": lambda m: RawImageRecord(_pb_stamp(m), m.frame_id, int(m.width), int(m.height),
                                                  m.encoding, int(m.step), bytes(m.data)),
    "foxglove.LaserScan": _pb_scan,
    "foxglove.PoseInFrame": lambda m: _pb_pose(_pb_stamp(m), m.frame_id, "", m.pose),
    "foxglove.PosesInFrame": lambda m: _pb_pose(_pb_stamp(m), m.frame_id, "", m.poses[0]) if len(m.poses) else None,
    "foxglove.FrameTransform": _pb_frame_transform,
    "foxglove.FrameTransforms": lambda m: TransformsRecord(tuple(_pb_frame_transform(t) for t in m.transforms)),
    "foxglove.CameraCalibration": _pb_calibration,
}


def has_record_type(schema_name: str) -> bool:
    """True when a schema name is one we decode into a record (ROS 2 or Foxglove)."""
    return schema_name in ROS_RECORDS or schema_name in FOXGLOVE_RECORDS


class DecodeUnavailable(Exception):
    """A channel's schema or encoding cannot be decoded; the message says why."""


class Decoders:
    """Builds one decode function per channel; one instance per source file (schema ids are
    per file, and the ``mcap`` decoder factories cache by schema id)."""

    def __init__(self) -> None:
        from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        self._ros2 = Ros2Factory()
        self._protobuf = ProtobufFactory()

    def decoder_for(self, schema: Schema | None, message_encoding: str) -> Callable[[bytes], Record | None] | None:
        """A function ``bytes -> Record | None`` for one channel.

        :returns: None when the channel's type has no record of ours (skip it quietly).
        :raises DecodeUnavailable: the type is ours but its schema or encoding cannot be decoded,
            or the message encoding is unknown.
        """
        name = schema.name if schema is not None else ""
        if message_encoding == CDR:
            if name not in ROS_RECORDS:
                return None
            if schema is None or schema.encoding != "ros2msg":
                raise DecodeUnavailable(f"expected schema encoding 'ros2msg' for CDR, found "
                                        f"{schema.encoding if schema else 'no schema'!r}")
            try:
                fn = self._ros2.decoder_for(message_encoding, schema)
            except Exception as e:  # noqa: BLE001 - mcap-ros2 raises assorted parse errors
                raise DecodeUnavailable(f"cannot parse ros2msg schema {name!r}: {e}") from e
            if fn is None:
                raise DecodeUnavailable(f"no ROS 2 decoder for schema {name!r}")
            from_ros = ROS_RECORDS[name].from_ros
            return lambda data: from_ros(fn(data))
        if message_encoding == PROTOBUF:
            if name not in FOXGLOVE_RECORDS:
                return None
            if schema is None or schema.encoding != "protobuf":
                raise DecodeUnavailable(f"expected schema encoding 'protobuf', found "
                                        f"{schema.encoding if schema else 'no schema'!r}")
            try:
                fn = self._protobuf.decoder_for(message_encoding, schema)
            except Exception as e:  # noqa: BLE001
                raise DecodeUnavailable(f"cannot load protobuf schema {name!r}: {e}") from e
            if fn is None:
                raise DecodeUnavailable(f"no protobuf decoder for schema {name!r}")
            convert = FOXGLOVE_RECORDS[name]
            return lambda data: convert(fn(data))
        raise DecodeUnavailable(f"unknown message encoding {message_encoding!r} (expected 'cdr' or 'protobuf')")
