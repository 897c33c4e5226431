"""The recording contract: the one table that maps topic -> role -> type -> nominal rate.

Everything that needs to know where a stream lives (simulator, reader, check, run) asks this
table by *role*, never by a literal topic, so a user's recording with other topic names works
after a ``[topics]`` section in the config file remaps roles (see :func:`with_topics`).

A role also names the fields of its record (:data:`ROLE_FIELDS`); a recording whose message type
is not one of the standard ones is read by field path (``[fields.<role>]`` in the config, see
:func:`with_fields`, else found by name: ``replay/fields.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum
from typing import Mapping

from uav_replay.errors import UsageError


class Role(str, Enum):
    """What a stream is for, independent of its topic name."""

    RGB_IMAGE = "rgb_image"
    RGB_INFO = "rgb_info"
    RGB_EXPOSURE = "rgb_exposure"
    THERMAL_IMAGE = "thermal_image"
    THERMAL_INFO = "thermal_info"
    LIDAR = "lidar"
    VICON_DRONE = "vicon_drone"
    VICON_RIG = "vicon_rig"
    TF_STATIC = "tf_static"
    TRUTH_RGB_BOXES = "truth_rgb_boxes"
    TRUTH_THERMAL_BOXES = "truth_thermal_boxes"


@dataclass(frozen=True, slots=True)
class FieldPath:
    """Where one field of a role's record is in a message of another type.

    :param path: dotted field names from the message root, e.g. ``"exposure.duration"``;
        ``"transforms.0.header.stamp"`` indexes a sequence.
    :param unit: the unit the message stores it in (:data:`UNITS`), None = the record's own.
    """

    path: str
    unit: str | None = None


# unit -> factor into the record's SI unit, per dimension
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9},
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
}

# role -> record field -> dimension of its unit ("" = no unit). ``stamp`` (every role) is the
# sensor stamp ``check`` and the clock fit read.
_STAMP = {"stamp": "time", "frame_id": ""}
ROLE_FIELDS: dict[str, dict[str, str]] = {
    "rgb_exposure": {**_STAMP, "iso": "", "exposure_time_s": "time"},
    "rgb_info": {**_STAMP, "width": "", "height": "", "k": "", "d": "", "distortion_model": ""},
    "thermal_info": {**_STAMP, "width": "", "height": "", "k": "", "d": "", "distortion_model": ""},
    "vicon_drone": {**_STAMP, "child_frame_id": "", "translation_m": "length", "rotation_xyzw": ""},
    "vicon_rig": {**_STAMP, "child_frame_id": "", "translation_m": "length", "rotation_xyzw": ""},
}


@dataclass(frozen=True, slots=True)
class StreamSpec:
    """One row of the contract.

    :param role: what the stream is for.
    :param topic: MCAP channel topic.
    :param ros_type: ROS 2 type, ``pkg/msg/Name``.
    :param nominal_hz: expected rate in Hz; 0 for latched / once-only streams.
    :param sensor: the physical device whose clock stamps the stream (offsets are per sensor).
    :param fields: ``(record field, FieldPath)`` pairs from the config's ``[fields.<role>]``;
        fields not named are found by name in the message (``replay/fields.py``).
    """

    role: Role
    topic: str
    ros_type: str
    nominal_hz: float
    sensor: str
    fields: tuple[tuple[str, FieldPath], ...] = ()

    def field(self, name: str) -> FieldPath | None:
        """The configured path of one record field, or None (found by name)."""
        for key, value in self.fields:
            if key == name:
                return value
        return None


# Sensor names double as the frame-id prefix and as the config section ``[clock.<sensor>]``.
SENSOR_IPHONE = "iphone"
SENSOR_FLIR = "flir"
SENSOR_HOKUYO = "hokuyo"
SENSOR_VICON = "vicon"
SENSOR_HOST = "host"

DEFAULT_STREAMS: tuple[StreamSpec, ...] = (
    StreamSpec(Role.RGB_IMAGE, "/iphone/image/compressed", "sensor_msgs/msg/CompressedImage", 60.0, SENSOR_IPHONE),
    StreamSpec(Role.RGB_INFO, "/iphone/camera_info", "sensor_msgs/msg/CameraInfo", 1.0, SENSOR_IPHONE),
    StreamSpec(Role.RGB_EXPOSURE, "/iphone/exposure", "uav_replay_msgs/msg/CameraExposure", 60.0, SENSOR_IPHONE),
    StreamSpec(Role.THERMAL_IMAGE, "/flir/image", "sensor_msgs/msg/Image", 30.0, SENSOR_FLIR),
    StreamSpec(Role.THERMAL_INFO, "/flir/camera_info", "sensor_msgs/msg/CameraInfo", 1.0, SENSOR_FLIR),
    StreamSpec(Role.LIDAR, "/hokuyo/scan", "sensor_msgs/msg/LaserScan", 40.0, SENSOR_HOKUYO),
    StreamSpec(Role.VICON_DRONE, "/vicon/phantom/phantom", "geometry_msgs/msg/TransformStamped", 100.0, SENSOR_VICON),
    StreamSpec(Role.VICON_RIG, "/vicon/rig/rig", "geometry_msgs/msg/TransformStamped", 100.0, SENSOR_VICON),
    StreamSpec(Role.TF_STATIC, "/tf_static", "tf2_msgs/msg/TFMessage", 0.0, SENSOR_HOST),
    StreamSpec(Role.TRUTH_RGB_BOXES, "/truth/iphone/boxes", "uav_replay_msgs/msg/TruthBoxArray", 60.0, SENSOR_IPHONE),
    StreamSpec(Role.TRUTH_THERMAL_BOXES, "/truth/flir/boxes", "uav_replay_msgs/msg/TruthBoxArray", 30.0, SENSOR_FLIR),
)

# Frame ids (tf tree): world (VICON, z up) -> rig -> {iphone_optical, flir_optical, hokuyo}.
FRAME_WORLD = "world"
FRAME_RIG = "rig"
FRAME_DRONE = "phantom"
FRAME_IPHONE = "iphone_optical"
FRAME_FLIR = "flir_optical"
FRAME_HOKUYO = "hokuyo"

TRUTH_METADATA_NAME = "uav_replay.truth"


@dataclass(frozen=True, slots=True)
class Contract:
    """A set of streams addressed by role. Immutable; remap with :func:`with_topics`."""

    streams: tuple[StreamSpec, ...] = DEFAULT_STREAMS

    def spec(self, role: Role) -> StreamSpec:
        for s in self.streams:
            if s.role == role:
                return s
        raise KeyError(role)

    def topic(self, role: Role) -> str:
        return self.spec(role).topic

    def role_of(self, topic: str) -> Role | None:
        for s in self.streams:
            if s.topic == topic:
                return s.role
        return None

    def by_topic(self) -> dict[str, StreamSpec]:
        return {s.topic: s for s in self.streams}


DEFAULT_CONTRACT = Contract()


def with_topics(contract: Contract, topics: Mapping[str, str]) -> Contract:
    """Return ``contract`` with topics remapped by role name (a config file's ``[topics]``).

    :param topics: ``{role_name: topic}``, e.g. ``{"rgb_image": "/camera/image/compressed"}``.
    :raises UsageError: for a role name that does not exist.
    """
    known = {r.value for r in Role}
    streams = list(contract.streams)
    for role_name, topic in topics.items():
        if role_name not in known:
            raise UsageError(
                f"unknown role {role_name!r} in [topics]; expected one of {', '.join(sorted(known))}"
            )
        streams = [replace(s, topic=topic) if s.role.value == role_name else s for s in streams]
    return Contract(tuple(streams))


def with_fields(contract: Contract, fields: Mapping[str, Mapping[str, FieldPath]]) -> Contract:
    """Return ``contract`` with field paths per role (a config file's ``[fields.<role>]``).

    :param fields: ``{role_name: {record_field: FieldPath}}``.
    :raises UsageError: an unknown role, a field its record does not have, or a unit that is not
        one of that field's dimension.
    """
    known = {r.value for r in Role}
    streams = list(contract.streams)
    for role_name, values in fields.items():
        if role_name not in known:
            raise UsageError(f"unknown role {role_name!r} in [fields.{role_name}]; expected one of "
                             f"{', '.join(sorted(known))}")
        allowed = ROLE_FIELDS.get(role_name, _STAMP)
        for name, fp in values.items():
            if name not in allowed:
                raise UsageError(f"fields.{role_name}: unknown field {name!r}; expected one of "
                                 f"{', '.join(sorted(allowed))}")
            dim = allowed[name]
            if fp.unit is not None and fp.unit not in UNITS.get(dim, {}):
                units = ", ".join(UNITS[dim]) if dim else "none (the field has no unit)"
                raise UsageError(f"fields.{role_name}.{name}: cannot read unit {fp.unit!r}; expected {units}")
        pairs = tuple(sorted(values.items()))
        streams = [replace(s, fields=pairs) if s.role.value == role_name else s for s in streams]
    return Contract(tuple(streams))
