"""ROS 2 message definitions (``ros2msg`` text) as MCAP schemas carry them.

A ROS 2 MCAP schema is the top-level ``.msg`` followed by every dependency, each introduced by a
line of 80 ``=`` and ``MSG: pkg/Name`` (what ``ros2 bag record`` writes). The standard types are
transcribed from ROS 2 Humble's ``common_interfaces``; our own types are read from ``msg/``.
"""

from __future__ import annotations

from functools import cache
from importlib import resources

_SEP = "=" * 80

_STD: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "sensor_msgs/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n"
    ),
    "sensor_msgs/RegionOfInterest": (
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
    "sensor_msgs/CameraInfo": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
        "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
        "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n"
    ),
    "sensor_msgs/LaserScan": (
        "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
        "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
        "float32[] ranges\nfloat32[] intensities\n"
    ),
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}

_OWN = ("uav_replay_msgs/CameraExposure", "uav_replay_msgs/TruthBox", "uav_replay_msgs/TruthBoxArray")


def _own_text(name: str) -> str:
    pkg, msg = name.split("/")
    path = resources.files("uav_replay.schemas") / "msg" / pkg / "msg" / f"{msg}.msg"
    return path.read_text(encoding="utf-8")


def definition(name: str) -> str:
    """The bare ``.msg`` text of one type (``pkg/Name``, without ``/msg/``)."""
    name = name.replace("/msg/", "/")
    if name in _STD:
        return _STD[name]
    if name in _OWN:
        return _own_text(name)
    raise KeyError(f"no ROS 2 definition for {name!r}")


def _deps(text: str) -> list[str]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0].split("[")[0]
        if "/" in field_type:
            out.append(field_type)
    return out


@cache
def schema_text(name: str) -> str:
    """Full ``ros2msg`` schema for ``name``: its definition plus every dependency, once each."""
    name = name.replace("/msg/", "/")
    parts = [definition(name).rstrip("\n")]
    seen = {name}
    queue = _deps(definition(name))
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = definition(dep)
        parts.append(f"{_SEP}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue.extend(_deps(text))
    return "\n".join(parts) + "\n"


def schema_name(name: str) -> str:
    """The schema name as ROS 2 MCAP files spell it: ``pkg/msg/Name``."""
    pkg, msg = name.replace("/msg/", "/").split("/")
    return f"{pkg}/msg/{msg}"
