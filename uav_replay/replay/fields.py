"""Records read by field path from message types that are not the standard ones.

Another rig's software writes the same sensors with its own types: ``rig_msgs/msg/CameraExposure``
(schema embedded, ROS 2 CDR), a Foxglove JSON channel ``{"timestamp": {...}, "iso": ...}``, a
protobuf type of its own. For the roles whose record has named fields (:data:`ROLE_FIELDS`:
exposure, calibration, VICON poses) such a message is decoded dynamically (mcap-ros2-support,
mcap-protobuf-support, ``json``) and each record field is taken from a path:

* configured: ``[fields.rgb_exposure] exposure_time_s = { path = "exposure.duration", unit = "ms" }``;
* else the first of :data:`DEFAULTS` that the message has (``iso``, ``exposure_time``, ...): zero
  configuration when the fields are named as ours or as ROS / Foxglove name them.

Paths are checked against the schema (ros2msg text, protobuf descriptors, a JSON schema's
``properties``; a JSON channel without a schema against its first message) when the source is
opened: a path that does not exist, a required field that nothing fits, a type without a schema
is one :class:`~uav_replay.errors.SchemaError` line naming the topic, the field and what the
message has (exit 2, before any work starts).

Time values are ``{sec, nanosec}`` (ROS), ``{seconds, nanos}`` (protobuf), ``{sec, nsec}``
(Foxglove JSON) objects, or numbers in the field's unit (default s).

The stamp helpers (:func:`pb_stamp_reader`, :func:`json_stamp_reader`, :func:`ros2_lead_stamp`)
serve :func:`uav_replay.replay.decode.stamp_reader`, which reads the sensor stamp without
decoding, from the first ``STAMP_HEAD_BYTES`` of a payload, for ``check`` and the clock fit.
"""

from __future__ import annotations

import json
import re
from typing import Any, Callable

import numpy as np

from uav_replay.errors import SchemaError
from uav_replay.schemas.contract import ROLE_FIELDS, UNITS, FieldPath, StreamSpec
from uav_replay.schemas.records import CameraInfoRecord, ExposureRecord, Record, TransformRecord

# A schema's field tree: name -> nested tree (a message), ``[tree]`` (a sequence of messages) or a
# leaf type string ("float64", "float64[9]", "number", ...).
Tree = dict[str, Any]

# record field -> paths tried in order when the config names none; a trailing ``|ms`` gives the unit.
DEFAULTS: dict[str, tuple[str, ...]] = {
    "stamp": ("header.stamp", "timestamp", "stamp", "header.timestamp", "time"),
    "frame_id": ("header.frame_id", "frame_id", "parent_frame_id"),
    "iso": ("iso", "iso_speed", "sensitivity", "gain_iso"),
    "exposure_time_s": ("exposure_time", "exposure_time_s", "exposure_s", "exposure.duration", "exposure",
                        "shutter_s", "exposure_time_ms|ms", "exposure_ms|ms", "exposure_time_us|us",
                        "exposure_us|us"),
    "width": ("width",), "height": ("height",),
    "k": ("k", "K", "camera_matrix", "intrinsics"),
    "d": ("d", "D", "distortion"),
    "distortion_model": ("distortion_model",),
    "child_frame_id": ("child_frame_id", "child_frame"),
    "translation_m": ("transform.translation", "translation", "pose.position", "position"),
    "rotation_xyzw": ("transform.rotation", "rotation", "pose.orientation", "orientation"),
}
# Record fields a message may lack (the record gets its default).
OPTIONAL = frozenset({"frame_id", "distortion_model", "d", "child_frame_id"})
# Record fields whose value is a structure (a message or a sequence), not one number or string.
_STRUCTURED = frozenset({"k", "d", "translation_m", "rotation_xyzw"})
_TIME_MEMBERS = ({"sec", "seconds", "secs"}, {"nanosec", "nsec", "nanos", "nsecs"})


def fits(name: str, dim: str, node: Any) -> bool:
    """Whether a schema node can hold a record field: a structure for :data:`_STRUCTURED`, a
    ``{sec, nanosec}``-like message or a number for a time, else a leaf."""
    if node is None:
        return False
    if name in _STRUCTURED:
        return isinstance(node, (dict, list)) or (isinstance(node, str) and (node.endswith("]") or "array" in node))
    if isinstance(node, dict):
        keys = set(node)
        return dim == "time" and bool(keys & _TIME_MEMBERS[0])
    return isinstance(node, str) and not node.endswith("]") and node != "array"


# -- schema trees ---------------------------------------------------------------------------------

ROS2_PRIMITIVES = frozenset({"bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
                    "uint64", "float32", "float64", "string", "wstring"})
ROS2_FIELD = re.compile(r"^([A-Za-z0-9_/]+)(\[[0-9<=]*\])?\s+([A-Za-z0-9_]+)")  # type[array] name


def ros2_sections(text: str) -> tuple[str, dict[str, str]]:
    """A ros2msg schema split into its top-level text and ``{"pkg/Name": text}`` of its dependencies."""
    parts = re.split(r"^={10,}\s*$", text, flags=re.M)
    deps: dict[str, str] = {}
    for part in parts[1:]:
        lines = part.strip("\n").split("\n", 1)
        head = lines[0].strip()
        if head.startswith("MSG:"):
            deps[head[4:].strip().replace("/msg/", "/")] = lines[1] if len(lines) > 1 else ""
    return parts[0], deps


def ros2_lead_stamp(text: str) -> str | None:
    """The stamp path a ros2msg type's first field puts at CDR body offset 0 (``header.stamp`` for
    a leading ``std_msgs/Header header``, ``stamp`` for a leading ``builtin_interfaces/Time stamp``)."""
    for line in ros2_sections(text)[0].splitlines():
        m = ROS2_FIELD.match(line.split("#", 1)[0].strip())
        if m:
            if m.group(2):
                return None
            return {("std_msgs/Header", "header"): "header.stamp", ("Header", "header"): "header.stamp",
                    ("builtin_interfaces/Time", "stamp"): "stamp"}.get((m.group(1).replace("/msg/", "/"), m.group(3)))
    return None


def ros2_tree(name: str, text: str) -> Tree:
    """The field tree of a ros2msg schema (top-level ``.msg`` plus its ``MSG:`` dependencies)."""
    top, deps = ros2_sections(text)
    deps.setdefault("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n")
    deps.setdefault("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n")
    deps.setdefault("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n")

    def walk(body: str, pkg: str, depth: int) -> Tree:
        if depth > 8:
            raise SchemaError(f"{name}: nesting deeper than 8")
        out: Tree = {}
        for line in body.splitlines():
            line = line.split("#", 1)[0].strip()
            m = ROS2_FIELD.match(line)
            if not m or re.match(r"^\S+\s+[A-Z0-9_]+\s*=", line):
                continue  # blank, comment or constant
            ftype, arr, fname = m.group(1), m.group(2) or "", m.group(3)
            if ftype in ROS2_PRIMITIVES:
                out[fname] = ftype + arr
                continue
            full = ftype.replace("/msg/", "/")
            if "/" not in full:
                full = "std_msgs/Header" if full == "Header" else f"{pkg}/{full}"
            if full not in deps:
                raise SchemaError(f"{name}: schema lacks the definition of {full}")
            sub = walk(deps[full], full.split("/")[0], depth + 1)
            out[fname] = [sub] if arr else sub
        return out

    return walk(top, name.split("/")[0], 0)


def _pb_pool(data: bytes, name: str):
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    msgs: dict[str, Any] = {}

    def add(prefix: str, m) -> None:
        full = f"{prefix}.{m.name}" if prefix else m.name
        msgs[full] = m
        for n in m.nested_type:
            add(full, n)

    for f in fds.file:
        for m in f.message_type:
            add(f.package, m)
    if name not in msgs:
        raise SchemaError(f"protobuf schema has no message {name!r}")
    return msgs


def protobuf_tree(name: str, data: bytes) -> Tree:
    """The field tree of a protobuf schema (a serialized ``FileDescriptorSet``); leaves are
    ``"pb:<number>:<type>"``, messages carry their number under ``"#number"``."""
    msgs = _pb_pool(data, name)

    def walk(full: str, depth: int) -> Tree:
        out: Tree = {}
        for f in msgs[full].field:
            if f.type == 11 and depth < 8:  # TYPE_MESSAGE
                sub = walk(f.type_name.lstrip("."), depth + 1)
                sub["#number"] = f.number
                out[f.name] = [sub] if f.label == 3 else sub
            else:
                out[f.name] = f"pb:{f.number}:{f.type}" + ("[]" if f.label == 3 else "")
        return out

    return walk(name, 0)


def json_schema_tree(schema: dict) -> Tree:
    """The field tree of a JSON schema (``properties``, ``items``)."""
    def walk(node: Any, depth: int) -> Any:
        if not isinstance(node, dict) or depth > 8:
            return "any"
        if node.get("type") == "array" or "items" in node:
            inner = walk(node.get("items", {}), depth + 1)
            return [inner] if isinstance(inner, dict) else f"{inner}[]"
        if "properties" in node:
            return {k: walk(v, depth + 1) for k, v in node["properties"].items()}
        return str(node.get("type", "any"))

    tree = walk(schema, 0)
    return tree if isinstance(tree, dict) else {}


def sample_tree(value: Any, depth: int = 0) -> Any:
    """The field tree of one decoded JSON message (a channel without a schema)."""
    if isinstance(value, dict) and depth < 8:
        return {k: sample_tree(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list):
        return [sample_tree(value[0], depth + 1)] if value and isinstance(value[0], dict) else "array"
    return type(value).__name__


def tree_node(tree: Tree, path: str) -> Any:
    """The node at a dotted path (an integer part indexes a sequence), or None."""
    node: Any = tree
    for part in path.split("."):
        if isinstance(node, list) and part.isdigit():
            node = node[0]
            continue
        if isinstance(node, str) and part.isdigit() and node.endswith("]"):
            return node  # an element of a primitive array
        if not isinstance(node, dict) or part not in node or part.startswith("#"):
            return None
        node = node[part]
    return node


def field_names(tree: Tree, prefix: str = "", limit: int = 40) -> list[str]:
    """Every leaf path of a tree (sequences shown as ``name.0``), at most ``limit``."""
    out: list[str] = []
    for k, v in tree.items():
        if k.startswith("#"):
            continue
        p = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(field_names(v, p + ".", limit))
        elif isinstance(v, list):
            out.extend(field_names(v[0], p + ".0.", limit))
        else:
            out.append(p)
    return out[:limit]


# -- values -----------------------------------------------------------------------------------

def get_path(obj: Any, path: str) -> Any:
    """The value at a dotted path of a decoded message (attributes, dict keys, sequence indices)."""
    for part in path.split("."):
        if part.isdigit() and not isinstance(obj, dict):
            obj = obj[int(part)]
        elif isinstance(obj, dict):
            obj = obj[part]
        else:
            obj = getattr(obj, part)
    return obj


def _member(obj: Any, *names: str) -> Any:
    for n in names:
        if isinstance(obj, dict):
            if n in obj:
                return obj[n]
        elif hasattr(obj, n):
            return getattr(obj, n)
    return None


def time_s(value: Any, unit: str | None) -> float:
    """A duration or time in s: a ``{sec, nanosec}``-like object, or a number in ``unit`` (s)."""
    sec = _member(value, "sec", "seconds", "secs")
    if sec is not None and not isinstance(value, (int, float)):
        nsec = _member(value, "nanosec", "nsec", "nanos", "nsecs")
        return float(sec) + float(nsec or 0) * 1e-9
    return float(value) * UNITS["time"][unit or "s"]


def time_ns(value: Any, unit: str | None) -> int:
    sec = _member(value, "sec", "seconds", "secs")
    if sec is not None and not isinstance(value, (int, float)):
        nsec = _member(value, "nanosec", "nsec", "nanos", "nsecs")
        return int(sec) * 1_000_000_000 + int(nsec or 0)
    if isinstance(value, int) and (unit or "s") == "ns":
        return value
    return int(round(float(value) * UNITS["time"][unit or "s"] * 1e9))


def _vec(value: Any, names: tuple[str, ...]) -> np.ndarray:
    if isinstance(value, (list, tuple, np.ndarray)) or (hasattr(value, "__len__") and not isinstance(value, dict)
                                                      and _member(value, names[0]) is None):
        return np.asarray([float(v) for v in value], np.float64)
    return np.asarray([float(_member(value, n)) for n in names], np.float64)


# -- extractors -------------------------------------------------------------------------------

def _describe(node: Any) -> str:
    if isinstance(node, dict):
        return "a message with " + ", ".join(k for k in node if not k.startswith("#"))
    if isinstance(node, list):
        return "a sequence of messages"
    return f"of type {node}"


class FieldMap:
    """The resolved path (and unit) of each record field of one channel.

    :raises SchemaError: a configured path the message does not have, or a required field that no
        default name fits; the line names the topic, the field and the message's fields.
    """

    def __init__(self, spec: StreamSpec, tree: Tree, *, what: str) -> None:
        role = spec.role.value
        self.spec = spec
        self.paths: dict[str, tuple[str, str | None]] = {}
        names = ROLE_FIELDS.get(role, {"stamp": "time"})
        for name in names:
            configured = spec.field(name)
            dim = names[name]
            if configured is not None:
                node = tree_node(tree, configured.path)
                if node is None:
                    raise SchemaError(f"{spec.topic} ({what}): fields.{role}.{name} = {configured.path!r} is not "
                                      f"a field of the message; it has: {', '.join(field_names(tree))}")
                if tree and not fits(name, dim, node):
                    raise SchemaError(f"{spec.topic} ({what}): fields.{role}.{name} = {configured.path!r} is "
                                      f"{_describe(node)}, which cannot hold {name}; the message has: "
                                      f"{', '.join(field_names(tree))}")
                self.paths[name] = (configured.path, configured.unit)
                continue
            for cand in DEFAULTS.get(name, (name,)):
                path, _, unit = cand.partition("|")
                if fits(name, dim, tree_node(tree, path)):
                    self.paths[name] = (path, unit or None)
                    break
            else:
                if name not in OPTIONAL:
                    tried = ", ".join(c.partition("|")[0] for c in DEFAULTS.get(name, (name,)))
                    raise SchemaError(f"{spec.topic} ({what}): no field for {role}.{name} (tried {tried}); the "
                                      f"message has: {', '.join(field_names(tree))}; name it with "
                                      f"[fields.{role}] {name} = \"<path>\"")

    def _value(self, msg: Any, name: str, default: Any = None) -> tuple[Any, str | None]:
        entry = self.paths.get(name)
        if entry is None:
            return default, None
        return get_path(msg, entry[0]), entry[1]

    def record(self, msg: Any) -> Record:
        """The role's record from one decoded message (attributes or dict keys)."""
        role = self.spec.role.value
        stamp_v, stamp_u = self._value(msg, "stamp")
        stamp = time_ns(stamp_v, stamp_u) if stamp_v is not None else -1
        frame = str(self._value(msg, "frame_id", "")[0] or "")
        if role == "rgb_exposure":
            exp_v, exp_u = self._value(msg, "exposure_time_s")
            return ExposureRecord(stamp, frame, float(self._value(msg, "iso")[0]), time_s(exp_v, exp_u))
        if role in ("rgb_info", "thermal_info"):
            k = np.asarray([float(v) for v in np.ravel(np.asarray(list(self._value(msg, "k")[0]), object))],
                           np.float64)
            d = np.asarray([float(v) for v in (self._value(msg, "d", [])[0] or [])], np.float64)
            model = str(self._value(msg, "distortion_model", "")[0] or "plumb_bob")
            return CameraInfoRecord(stamp, frame, int(self._value(msg, "width")[0]), int(self._value(msg, "height")[0]),
                                    k.reshape(3, 3), d, model)
        t_v, t_u = self._value(msg, "translation_m")
        scale = UNITS["length"][t_u or "m"]
        return TransformRecord(stamp, frame, str(self._value(msg, "child_frame_id", "")[0] or ""),
                               _vec(t_v, ("x", "y", "z")) * scale, _vec(self._value(msg, "rotation_xyzw")[0],
                                                                       ("x", "y", "z", "w")))


def schema_tree(schema: Any, message_encoding: str, *, topic: str, first_message: Callable[[], bytes | None]) -> Tree:
    """The field tree of a channel's schema (a JSON channel without one: of its first message).

    :raises SchemaError: no schema where one is needed, or one that cannot be parsed.
    """
    name = schema.name if schema is not None else ""
    enc = schema.encoding if schema is not None else ""
    try:
        if message_encoding == "cdr":
            if schema is None or enc != "ros2msg" or not schema.data:
                raise SchemaError(f"{topic}: type {name or '(none)'!r} has no ros2msg schema in the file "
                                  f"(found {enc or 'none'!r}); its fields cannot be read")
            return ros2_tree(name, schema.data.decode("utf-8"))
        if message_encoding == "protobuf":
            if schema is None or enc != "protobuf" or not schema.data:
                raise SchemaError(f"{topic}: protobuf type {name or '(none)'!r} has no descriptor in the file "
                                  f"(found {enc or 'none'!r}); its fields cannot be read")
            return protobuf_tree(name, schema.data)
        if message_encoding == "json":
            if schema is not None and schema.data:
                return json_schema_tree(json.loads(schema.data))
            data = first_message()
            if data is None:
                return {}
            return sample_tree(json.loads(data))
    except SchemaError:
        raise
    except Exception as e:  # noqa: BLE001 - parse errors of three libraries
        raise SchemaError(f"{topic}: cannot read the schema of {name or '(none)'!r} ({type(e).__name__}: {e})") from None
    raise SchemaError(f"{topic}: cannot read fields of message encoding {message_encoding!r} "
                      f"(expected cdr, protobuf or json)")


# -- stamps without decoding ----------------------------------------------------------------------

def _varint(b: bytes, p: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        if p >= len(b):
            raise IndexError
        c = b[p]
        p += 1
        v |= (c & 0x7F) << shift
        if not c & 0x80:
            return v, p
        shift += 7


def _pb_field(b: bytes, lo: int, hi: int, number: int, index: int = 0) -> tuple[int, int] | None:
    """``(start, end)`` of the ``index``-th length-delimited occurrence of field ``number`` in
    ``b[lo:hi]``; None when absent; IndexError when the bytes end first (a cut payload)."""
    p, seen = lo, 0
    while p < hi:
        key, p = _varint(b, p)
        wire = key & 7
        if wire == 0:
            _, p = _varint(b, p)
        elif wire == 1:
            p += 8
        elif wire == 5:
            p += 4
        elif wire == 2:
            n, p = _varint(b, p)
            if key >> 3 == number:
                if seen == index:
                    return p, p + n
                seen += 1
            p += n
        else:
            return None
    if p > hi:
        raise IndexError
    return None


def pb_stamp_reader(tree: Tree, path: str) -> Callable[[bytes], int | None] | None:
    hops: list[tuple[int, int]] = []
    node: Any = tree
    parts = path.split(".")
    i = 0
    while i < len(parts):
        child = node.get(parts[i]) if isinstance(node, dict) else None
        if child is None:
            return None
        index = 0
        if isinstance(child, list):
            child = child[0]
            if i + 1 < len(parts) and parts[i + 1].isdigit():
                index = int(parts[i + 1])
                i += 1
        if not isinstance(child, dict):
            return None
        hops.append((child["#number"], index))
        node = child
        i += 1
    sec = node.get("seconds") or node.get("sec")
    nsec = node.get("nanos") or node.get("nsec") or node.get("nanosec")
    if not isinstance(sec, str) or not isinstance(nsec, str):
        return None
    sec_no, nsec_no = int(sec.split(":")[1]), int(nsec.split(":")[1])

    def read(data: bytes) -> int | None:
        lo, hi = 0, len(data)
        try:
            for number, index in hops:
                span = _pb_field(data, lo, hi, number, index)
                if span is None:
                    return None
                lo, hi = span
            if hi > len(data):
                return None  # the stamp runs past the bytes read
            vals = {sec_no: 0, nsec_no: 0}
            p = lo
            while p < hi:
                key, p = _varint(data, p)
                if key & 7 != 0:
                    return None
                v, p = _varint(data, p)
                if key >> 3 in vals:
                    vals[key >> 3] = v - (1 << 64) if v >= 1 << 63 else v
            return vals[sec_no] * 1_000_000_000 + vals[nsec_no]
        except IndexError:
            return None

    return read


_JSON_STAMP = r'"{key}"\s*:\s*\{{\s*"(?:sec|seconds|secs)"\s*:\s*(-?\d+)\s*,\s*"(?:nsec|nanosec|nanos|nsecs)"\s*:\s*(\d+)'


def json_stamp_reader(paths: list[str], unit: str | None) -> Callable[[bytes], int | None]:
    """Tries each path on the parsed message; a payload cut to its head falls back to finding the
    last key of a path followed by a ``{sec, nsec}`` object in the bytes."""
    keys = [re.compile(_JSON_STAMP.format(key=re.escape(p.split(".")[-1])).encode()) for p in paths]

    def read(data: bytes) -> int | None:
        try:
            msg = json.loads(data)
        except ValueError:
            msg = None
        if isinstance(msg, dict):
            for p in paths:
                try:
                    return time_ns(get_path(msg, p), unit)
                except (KeyError, IndexError, TypeError, AttributeError, ValueError):
                    continue
            return None
        for k in keys:
            m = k.search(data)
            if m:
                return int(m.group(1)) * 1_000_000_000 + int(m.group(2))
        return None

    return read


__all__ = ["FieldMap", "FieldPath", "schema_tree", "pb_stamp_reader", "json_stamp_reader", "field_names",
           "tree_node", "get_path", "ros2_sections"]
