"""Message decoding into :mod:`uav_replay.schemas.records`, and header stamps read from CDR bytes.

Three encodings are understood:

* ROS 2 CDR (``message_encoding == "cdr"``, schema encoding ``ros2msg``) through
  ``mcap_ros2.decoder.DecoderFactory``, for the types in ``records.ROS_RECORDS``;
* Foxglove protobuf (``"protobuf"``) through ``mcap_protobuf.decoder.DecoderFactory``, for
  ``foxglove.{CompressedImage, RawImage, LaserScan, PoseInFrame, PosesInFrame, FrameTransform,
  FrameTransforms, CameraCalibration}``;
* any type in any of these or in JSON (``"json"``, schema ``jsonschema`` or none, as the Foxglove
  SDK writes it) on a role whose record has named fields (exposure, calibration, VICON poses):
  decoded dynamically and read by field path (:mod:`uav_replay.replay.fields`).

:func:`stamp_ns_of` reads ``header.stamp`` without decoding the payload, so ``check`` runs at
disk speed.

:func:`fast_cdr_decoder` reads the high-rate fixed-layout types (LaserScan, Image, CompressedImage,
TransformStamped, CameraExposure, TruthBoxArray) straight from the bytes with ``struct`` and
``np.frombuffer`` at computed offsets: the dynamic decoder unpacks LaserScan's 721 + 721 floats
one Python call at a time (~1 ms a scan), the fast path takes ~15 us. It is used only when the
schema's flattened field layout equals the standard one, and any payload it cannot place (another
encapsulation, a length that does not add up) goes to the dynamic decoder instead.
"""

from __future__ import annotations

import struct
from typing import Any, Callable

import numpy as np
from mcap.records import Schema

from uav_replay.replay.fields import ROS2_FIELD, ROS2_PRIMITIVES, ros2_sections
from uav_replay.schemas.contract import StreamSpec
from uav_replay.schemas.records import (
    ROS_RECORDS,
    CameraInfoRecord,
    CompressedImageRecord,
    RawImageRecord,
    Record,
    ScanRecord,
    TransformRecord,
    TransformsRecord,
    TruthBox,
    TruthBoxesRecord,
    ExposureRecord,
)

CDR = "cdr"
PROTOBUF = "protobuf"
JSON = "json"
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


# Payload bytes a stamp is read from: CDR needs 16 (encapsulation 4, a TFMessage's count 4, the
# stamp 8), a protobuf ``timestamp`` ~14 (~20 nested in FrameTransforms), a JSON message's stamp key
# lies within its first ~100 (the Foxglove SDK's ``{"timestamp": {"sec": .., "nsec": ..}, ...}``).
STAMP_HEAD_BYTES = 256


def tf_stamp_ns(data: bytes) -> int | None:
    """The first transform's stamp of a CDR ``tf2_msgs/msg/TFMessage``, ns (None: empty or short)."""
    if len(data) < 8 or data[0] != 0 or data[1] not in _PLAIN_ENCAPSULATIONS:
        return None
    (count,) = (_U32_LE if data[1] & 1 else _U32_BE).unpack_from(data, 4)
    return cdr_stamp_ns(data, body_offset=4) if count else None


def stamp_ns_of(raw: Any) -> int | None:
    """``header.stamp`` of a CDR message of a standard type in ns, read straight from its bytes.

    ``Source.stamp_reader`` also reads custom ROS 2 types that lead with a header, Foxglove
    protobuf and JSON stamps (:func:`uav_replay.replay.fields.stamp_reader`).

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
        return tf_stamp_ns(raw.data)
    return None


def stamp_reader(schema: Any, message_encoding: str, spec: StreamSpec | None, *,
                 topic: str = "") -> Callable[[bytes], int | None] | None:
    """A function reading a channel's sensor stamp (ns) from the head of its payload
    (:data:`STAMP_HEAD_BYTES`): a leading ``header`` (ROS 2 CDR, custom types included: the ROS
    convention), a protobuf field walked on the wire by its field numbers (Foxglove's
    ``timestamp``, ``transforms.0.timestamp``), a JSON key; or None
    when this channel's stamp is not readable that way (then ``check`` uses log time, and says so).

    :param spec: the channel's contract row (its configured ``stamp`` path), None = defaults.
    """
    from uav_replay.errors import SchemaError
    from uav_replay.replay.fields import DEFAULTS, json_stamp_reader, pb_stamp_reader, ros2_lead_stamp, schema_tree, tree_node

    configured = spec.field("stamp") if spec is not None else None
    if message_encoding == CDR:
        if configured is None and schema is not None and schema.name == TF_MESSAGE:
            return tf_stamp_ns
        if configured is None and schema is not None and schema.name in HEADER_FIRST_TYPES:
            return cdr_stamp_ns
        if schema is None or schema.encoding != "ros2msg":
            return None
        try:
            lead = ros2_lead_stamp(schema.data.decode("utf-8"))
        except UnicodeDecodeError:
            return None
        if lead is None or (configured is not None and configured.path != lead):
            return None
        return cdr_stamp_ns
    paths = [configured.path] if configured is not None else list(DEFAULTS["stamp"])
    if message_encoding == JSON:
        return json_stamp_reader(paths, configured.unit if configured is not None else None)
    if message_encoding == PROTOBUF:
        try:
            tree = schema_tree(schema, message_encoding, topic=topic, first_message=lambda: None)
        except SchemaError:
            return None
        if isinstance(tree.get("transforms"), list) and configured is None:
            paths.insert(0, "transforms.0.timestamp")  # foxglove.FrameTransforms: the first one's
        for p in paths:
            fn = pb_stamp_reader(tree, p) if tree_node(tree, p) is not None else None
            if fn is not None:
                return fn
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
        from mcap_ros2.decoder import DecoderFactory as Ros2Factory

        self._ros2 = Ros2Factory()
        self._protobuf_factory = None  # imported on the first protobuf channel (google.protobuf: ~0.14 s)

    @property
    def _protobuf(self):
        if self._protobuf_factory is None:
            from mcap_protobuf.decoder import DecoderFactory as ProtobufFactory

            self._protobuf_factory = ProtobufFactory()
        return self._protobuf_factory

    def decoder_for(self, schema: Schema | None, message_encoding: str, *, spec=None,
                    first_message: Callable[[], bytes | None] = lambda: None) -> Callable[[bytes], Record | None] | None:
        """A function ``bytes -> Record | None`` for one channel.

        :param spec: the channel's contract row (:class:`~uav_replay.schemas.contract.StreamSpec`),
            None for a topic outside the contract. A role with named fields whose type is not one
            of ours, or whose fields are configured, is read by field path.
        :param first_message: the channel's first payload (a JSON channel without a schema).
        :returns: None when the channel's type has no record of ours (skip it quietly).
        :raises DecodeUnavailable: the type is ours but its schema or encoding cannot be decoded,
            or the message encoding is unknown.
        :raises SchemaError: a field path that the message does not have (see ``fields.FieldMap``).
        """
        name = schema.name if schema is not None else ""
        if spec is not None and by_field_path(spec, name, message_encoding):
            return self._by_fields(schema, message_encoding, spec, first_message)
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
            fast = fast_cdr_decoder(schema)
            if fast is None:
                return lambda data: from_ros(fn(data))

            def decode(data: bytes) -> Record | None:
                try:
                    return fast(data)
                except (_NotFast, struct.error, IndexError, ValueError):  # not plain CDR, or not this layout
                    return from_ros(fn(data))

            return decode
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
        raise DecodeUnavailable(f"unknown message encoding {message_encoding!r} (expected 'cdr', 'protobuf', or "
                                f"'json' on a role read by field path)")

    def _by_fields(self, schema: Schema | None, message_encoding: str, spec,
                   first_message: Callable[[], bytes | None]) -> Callable[[bytes], Record]:
        fmap = field_map(schema, message_encoding, spec, first_message)
        if message_encoding == JSON:
            import json

            return lambda data: fmap.record(json.loads(data))
        factory = self._ros2 if message_encoding == CDR else self._protobuf
        try:
            fn = factory.decoder_for(message_encoding, schema)
        except Exception as e:  # noqa: BLE001 - mcap-ros2 / protobuf raise assorted parse errors
            raise DecodeUnavailable(f"cannot load schema {schema.name!r}: {e}") from e
        if fn is None:
            raise DecodeUnavailable(f"no decoder for schema {schema.name!r} ({message_encoding})")
        return lambda data: fmap.record(fn(data))


def field_map(schema: Schema | None, message_encoding: str, spec, first_message: Callable[[], bytes | None]):
    """The resolved :class:`~uav_replay.replay.fields.FieldMap` of a channel read by field path.

    :raises SchemaError: see :class:`~uav_replay.replay.fields.FieldMap`.
    """
    from uav_replay.replay.fields import FieldMap, schema_tree

    tree = schema_tree(schema, message_encoding, topic=spec.topic, first_message=first_message)
    return FieldMap(spec, tree, what=schema.name if schema is not None and schema.name else message_encoding)


def by_field_path(spec, schema_name: str, message_encoding: str) -> bool:
    """Whether a channel on this contract row is read by field path rather than by its type:
    its role has named fields and they are configured, or its type is not one of ours."""
    from uav_replay.schemas.contract import ROLE_FIELDS

    if spec.role.value not in ROLE_FIELDS or message_encoding not in (CDR, PROTOBUF, JSON):
        return False
    return bool(spec.fields) or message_encoding == JSON or not has_record_type(schema_name)


# -- fast path for fixed-layout ROS 2 CDR types ------------------------------------------------------

class _NotFast(Exception):
    """The payload does not fit the fast path (the caller falls back to the dynamic decoder)."""


# the ros2msg grammar is shared with the field-path reader (replay/fields.py)
_PRIMITIVES = ROS2_PRIMITIVES
_FIELD = ROS2_FIELD
_sections = ros2_sections


def _flatten(text: str, deps: dict[str, str], pkg: str, depth: int = 0) -> tuple[str, ...]:
    """The wire layout of one message text: primitive types in order, nested types expanded."""
    if depth > 8:
        raise KeyError("nesting too deep")
    out: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        m = _FIELD.match(line)
        if not m or "=" in line:
            continue  # blank, comment or constant (a layout it cannot read simply misses the fast path)
        ftype, arr = m.group(1), m.group(2) or ""
        if ftype in _PRIMITIVES:
            out.append(ftype + arr)
            continue
        name = ftype.replace("/msg/", "/")
        if "/" not in name:
            name = "std_msgs/Header" if name == "Header" else f"{pkg}/{name}"
        inner = _flatten(deps[name], deps, name.split("/")[0], depth + 1)
        out.append(f"{arr or '.'}(" + ",".join(inner) + ")")
    return tuple(out)


def schema_layout(name: str, text: str) -> tuple[str, ...] | None:
    """Flattened wire layout of a ros2msg schema (None when a dependency is missing or unparsable)."""
    try:
        top, deps = _sections(text)
        return _flatten(top, deps, name.split("/")[0])
    except (KeyError, IndexError):
        return None


class _Cursor:
    """Reads plain CDR (encapsulation 0 = big, 1 = little endian); alignment is from the body start."""

    __slots__ = ("b", "p", "e", "u32", "f32", "f64")

    def __init__(self, data: bytes) -> None:
        if len(data) < 12 or data[0] != 0 or data[1] > 1:
            raise _NotFast
        self.b = data
        self.p = 4
        little = data[1] == 1
        self.e = "<" if little else ">"
        self.u32 = _U32_LE if little else _U32_BE
        self.f32 = "<f4" if little else ">f4"
        self.f64 = "<f8" if little else ">f8"

    def align(self, n: int) -> None:
        self.p += -(self.p - 4) % n

    def uint32(self) -> int:
        self.align(4)
        v = self.u32.unpack_from(self.b, self.p)[0]
        self.p += 4
        return v

    def uint8(self) -> int:
        v = self.b[self.p]
        self.p += 1
        return v

    def string(self) -> str:
        n = self.uint32()
        if self.p + n > len(self.b):
            raise _NotFast
        s = self.b[self.p:self.p + n - 1].decode("utf-8") if n > 1 else ""
        self.p += n
        return s

    def floats(self, n: int, *, f64: bool = False) -> np.ndarray:
        size = 8 if f64 else 4
        self.align(size)
        end = self.p + n * size
        if end > len(self.b):
            raise _NotFast
        a = np.frombuffer(self.b, self.f64 if f64 else self.f32, n, self.p).astype(np.float64 if f64 else np.float32)
        self.p = end
        return a

    def blob(self) -> memoryview:
        """A ``uint8[]`` as a read-only view into the message (no copy: a frame's pixels are most of
        the bytes a replay moves, and they are only ever read)."""
        n = self.uint32()
        end = self.p + n
        if end > len(self.b):
            raise _NotFast
        v = memoryview(self.b)[self.p:end].toreadonly()
        self.p = end
        return v

    def header(self) -> tuple[int, str]:
        sec, nsec = (_STAMP_LE if self.e == "<" else _STAMP_BE).unpack_from(self.b, 4)
        self.p = 12
        return sec * 1_000_000_000 + nsec, self.string()

    def done(self, rec):
        if len(self.b) - self.p > 7:  # bytes left over: not the layout we assumed
            raise _NotFast
        return rec


def _fast_scan(data: bytes) -> ScanRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    v = c.floats(7).tolist()
    ranges = c.floats(c.uint32())
    intens = c.floats(c.uint32())
    return c.done(ScanRecord(stamp, frame, *v, ranges, intens))


def _fast_transform(data: bytes) -> TransformRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    child = c.string()
    v = c.floats(7, f64=True)
    return c.done(TransformRecord(stamp, frame, child, v[:3].copy(), v[3:].copy()))


def _fast_image(data: bytes) -> RawImageRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    h, w = c.uint32(), c.uint32()
    enc = c.string()
    c.uint8()  # is_bigendian (the record keeps bytes as written)
    step = c.uint32()
    return c.done(RawImageRecord(stamp, frame, w, h, enc, step, c.blob()))


def _fast_compressed(data: bytes) -> CompressedImageRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    fmt = c.string()
    return c.done(CompressedImageRecord(stamp, frame, fmt, c.blob()))


def _fast_exposure(data: bytes) -> ExposureRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    iso, t = c.floats(2).tolist()
    return c.done(ExposureRecord(stamp, frame, iso, t))


def _fast_truth(data: bytes) -> TruthBoxesRecord:
    c = _Cursor(data)
    stamp, frame = c.header()
    boxes = []
    for _ in range(c.uint32()):
        x1, y1, x2, y2 = c.floats(4).tolist()
        visible = c.uint8() != 0
        (occ,) = c.floats(1).tolist()
        boxes.append(TruthBox(x1, y1, x2, y2, visible, occ))
    return c.done(TruthBoxesRecord(stamp, frame, tuple(boxes)))


_FAST: dict[str, Callable[[bytes], Record]] = {
    "sensor_msgs/msg/LaserScan": _fast_scan,
    "geometry_msgs/msg/TransformStamped": _fast_transform,
    "sensor_msgs/msg/Image": _fast_image,
    "sensor_msgs/msg/CompressedImage": _fast_compressed,
    "uav_replay_msgs/msg/CameraExposure": _fast_exposure,
    "uav_replay_msgs/msg/TruthBoxArray": _fast_truth,
}


def fast_cdr_decoder(schema: Schema) -> Callable[[bytes], Record] | None:
    """The fixed-layout decoder for a CDR channel, or None when its schema is not the standard layout.

    The returned function raises ``_NotFast`` for a payload it cannot place; :class:`Decoders`
    then uses the dynamic decoder for that message.
    """
    fn = _FAST.get(schema.name)
    if fn is None:
        return None
    from uav_replay.schemas import ros2

    try:
        text = schema.data.decode("utf-8")
    except UnicodeDecodeError:
        return None
    want = schema_layout(schema.name, ros2.schema_text(schema.name))
    return fn if want is not None and schema_layout(schema.name, text) == want else None
