"""Typed records of our own for every message kind the tool reads or writes.

Downstream code never sees a library's message class: the reader turns ROS 2 CDR and Foxglove
protobuf messages into these, and the simulator produces them. Conventions:

* time is integer nanoseconds (``*_ns``); ``stamp_ns`` is the sensor's ``header.stamp``;
* lengths in metres, angles in radians, pixels with the origin at the top-left corner;
* rotations are unit quaternions ``[x, y, z, w]`` (ROS order);
* a transform ``T_parent_child`` maps points in ``child`` coordinates into ``parent``.

``to_ros()`` / ``from_ros()`` sit next to the fields: they convert to and from the plain dicts
(or decoded objects) that ``mcap-ros2-support`` writes and reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np


def stamp_to_ros(stamp_ns: int) -> dict[str, int]:
    """Split nanoseconds into ``builtin_interfaces/Time`` (``sec`` may be negative)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def stamp_from_ros(stamp: Any) -> int:
    return int(_get(stamp, "sec")) * 1_000_000_000 + int(_get(stamp, "nanosec"))


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, dict) else getattr(obj, name)


def _header(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": stamp_to_ros(stamp_ns), "frame_id": frame_id}


@dataclass(frozen=True, slots=True)
class CompressedImageRecord:
    """A compressed camera frame (``sensor_msgs/CompressedImage``).

    :param format: ``"jpeg"`` or ``"png"`` (ROS allows e.g. ``"rgb8; jpeg compressed bgr8"``).
    :param data: the encoded bytes, never re-encoded by this tool (a read-only ``memoryview`` into
        the message when read from a recording: bytes-like, not copied).
    """

    stamp_ns: int
    frame_id: str
    format: str
    data: bytes | memoryview = field(repr=False)

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self.stamp_ns, self.frame_id), "format": self.format, "data": self.data}

    @staticmethod
    def from_ros(msg: Any) -> "CompressedImageRecord":
        h = _get(msg, "header")
        return CompressedImageRecord(
            stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), _get(msg, "format"), bytes(_get(msg, "data"))
        )

    def decode(self, reduce: int = 1) -> np.ndarray:
        """Decode to a BGR ``(H, W, 3) uint8`` array; ``reduce`` in {1, 2, 4, 8} decodes smaller."""
        import cv2

        flags = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                 8: cv2.IMREAD_REDUCED_COLOR_8}[reduce]
        img = cv2.imdecode(np.frombuffer(self.data, np.uint8), flags)
        if img is None:
            from uav_replay.errors import SchemaError

            raise SchemaError(f"cannot decode {self.format!r} image of {len(self.data)} bytes at {self.stamp_ns} ns")
        return img


@dataclass(frozen=True, slots=True)
class RawImageRecord:
    """An uncompressed frame (``sensor_msgs/Image``); ``data`` is row-major with ``step`` bytes per row.

    :param encoding: ROS encoding, e.g. ``"mono8"``, ``"mono16"``, ``"bgr8"``.
    :param data: the pixels (bytes-like; a read-only ``memoryview`` into the message when read from
        a recording).
    """

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    encoding: str
    step: int
    data: bytes | memoryview = field(repr=False)

    def to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp_ns, self.frame_id), "height": self.height, "width": self.width,
            "encoding": self.encoding, "is_bigendian": 0, "step": self.step, "data": self.data,
        }

    @staticmethod
    def from_ros(msg: Any) -> "RawImageRecord":
        h = _get(msg, "header")
        return RawImageRecord(
            stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), int(_get(msg, "width")),
            int(_get(msg, "height")), _get(msg, "encoding"), int(_get(msg, "step")), bytes(_get(msg, "data")),
        )

    @staticmethod
    def from_array(stamp_ns: int, frame_id: str, image: np.ndarray) -> "RawImageRecord":
        """From a ``(H, W) uint8`` (mono8) or ``(H, W, 3) uint8`` (bgr8) array."""
        image = np.ascontiguousarray(image)
        if image.dtype != np.uint8:
            raise TypeError(f"expected uint8 image, got {image.dtype}")
        encoding = "mono8" if image.ndim == 2 else "bgr8"
        h, w = image.shape[:2]
        return RawImageRecord(stamp_ns, frame_id, w, h, encoding, image.strides[0], image.tobytes())

    def to_array(self) -> np.ndarray:
        """``(H, W)`` for mono encodings, ``(H, W, C)`` otherwise; mono16 is returned as uint16."""
        channels = {"mono8": 1, "8UC1": 1, "mono16": 1, "16UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4}
        if self.encoding not in channels:
            from uav_replay.errors import SchemaError

            raise SchemaError(f"unsupported image encoding {self.encoding!r}")
        dtype = np.uint16 if "16" in self.encoding else np.uint8
        c = channels[self.encoding]
        row = np.frombuffer(self.data, np.uint8).reshape(self.height, self.step)
        px = row[:, : self.width * c * dtype().itemsize].copy().view(dtype)
        return px.reshape(self.height, self.width) if c == 1 else px.reshape(self.height, self.width, c)


@dataclass(frozen=True, slots=True)
class CameraInfoRecord:
    """Pinhole intrinsics (``sensor_msgs/CameraInfo``).

    :param k: ``(3, 3)`` camera matrix, px.
    :param d: distortion coefficients (plumb_bob: k1 k2 t1 t2 k3); empty or zeros = none.
    """

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    k: np.ndarray
    d: np.ndarray
    distortion_model: str = "plumb_bob"

    def to_ros(self) -> dict[str, Any]:
        p = np.zeros((3, 4))
        p[:, :3] = self.k
        return {
            "header": _header(self.stamp_ns, self.frame_id), "height": self.height, "width": self.width,
            "distortion_model": self.distortion_model, "d": [float(v) for v in self.d],
            "k": [float(v) for v in np.asarray(self.k).ravel()], "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
            "p": [float(v) for v in p.ravel()], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }

    @staticmethod
    def from_ros(msg: Any) -> "CameraInfoRecord":
        h = _get(msg, "header")
        return CameraInfoRecord(
            stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), int(_get(msg, "width")), int(_get(msg, "height")),
            np.asarray(list(_get(msg, "k")), np.float64).reshape(3, 3), np.asarray(list(_get(msg, "d")), np.float64),
            _get(msg, "distortion_model"),
        )


@dataclass(frozen=True, slots=True)
class ExposureRecord:
    """Per-frame exposure (``uav_replay_msgs/CameraExposure``): ISO and shutter time in s."""

    stamp_ns: int
    frame_id: str
    iso: float
    exposure_time_s: float

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self.stamp_ns, self.frame_id), "iso": float(self.iso),
                "exposure_time": float(self.exposure_time_s)}

    @staticmethod
    def from_ros(msg: Any) -> "ExposureRecord":
        h = _get(msg, "header")
        return ExposureRecord(stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), float(_get(msg, "iso")),
                              float(_get(msg, "exposure_time")))


@lru_cache(maxsize=16)
def _beam_directions(angle_min_rad: float, increment_rad: float, n: int) -> np.ndarray:
    a = angle_min_rad + increment_rad * np.arange(n)
    d = np.stack([np.cos(a), np.sin(a), np.zeros(n)], axis=1)
    d.flags.writeable = False
    return d


@dataclass(frozen=True, slots=True)
class ScanRecord:
    """A planar lidar scan (``sensor_msgs/LaserScan``), beams counter-clockwise from ``angle_min_rad``.

    :param ranges_m: ``(N,) float32`` m; NaN = no return / invalid, +inf = nothing within range_max.
    :param intensities: ``(N,) float32`` or empty.
    """

    stamp_ns: int
    frame_id: str
    angle_min_rad: float
    angle_max_rad: float
    angle_increment_rad: float
    time_increment_s: float
    scan_time_s: float
    range_min_m: float
    range_max_m: float
    ranges_m: np.ndarray = field(repr=False)
    intensities: np.ndarray = field(repr=False, default_factory=lambda: np.empty(0, np.float32))

    @property
    def angles_rad(self) -> np.ndarray:
        """``(N,) float64`` beam angles in the lidar frame (0 = +x forward, CCW positive)."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(len(self.ranges_m))

    def beam_directions(self) -> np.ndarray:
        """``(N, 3) float64`` unit vector of each beam in the lidar frame (read-only; the same
        array for every scan of one lidar, so a replay does not take 1081 cosines 40 times a second)."""
        return _beam_directions(float(self.angle_min_rad), float(self.angle_increment_rad), len(self.ranges_m))

    def to_ros(self) -> dict[str, Any]:
        return {
            "header": _header(self.stamp_ns, self.frame_id), "angle_min": self.angle_min_rad,
            "angle_max": self.angle_max_rad, "angle_increment": self.angle_increment_rad,
            "time_increment": self.time_increment_s, "scan_time": self.scan_time_s,
            "range_min": self.range_min_m, "range_max": self.range_max_m,
            "ranges": np.asarray(self.ranges_m, np.float32).tolist(),
            "intensities": np.asarray(self.intensities, np.float32).tolist(),
        }

    @staticmethod
    def from_ros(msg: Any) -> "ScanRecord":
        h = _get(msg, "header")
        return ScanRecord(
            stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), float(_get(msg, "angle_min")),
            float(_get(msg, "angle_max")), float(_get(msg, "angle_increment")), float(_get(msg, "time_increment")),
            float(_get(msg, "scan_time")), float(_get(msg, "range_min")), float(_get(msg, "range_max")),
            np.asarray(_get(msg, "ranges"), np.float32), np.asarray(_get(msg, "intensities"), np.float32),
        )


@dataclass(frozen=True, slots=True)
class TransformRecord:
    """A stamped rigid transform ``T_parent_child`` (``geometry_msgs/TransformStamped``).

    :param translation_m: ``(3,) float64``, child origin in parent coordinates.
    :param rotation_xyzw: ``(4,) float64`` unit quaternion, child axes in parent coordinates.
    """

    stamp_ns: int
    parent_frame: str
    child_frame: str
    translation_m: np.ndarray
    rotation_xyzw: np.ndarray

    def to_ros(self) -> dict[str, Any]:
        t, q = self.translation_m, self.rotation_xyzw
        return {
            "header": _header(self.stamp_ns, self.parent_frame), "child_frame_id": self.child_frame,
            "transform": {"translation": {"x": float(t[0]), "y": float(t[1]), "z": float(t[2])},
                          "rotation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}},
        }

    @staticmethod
    def from_ros(msg: Any) -> "TransformRecord":
        h = _get(msg, "header")
        tf = _get(msg, "transform")
        t, q = _get(tf, "translation"), _get(tf, "rotation")
        return TransformRecord(
            stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), _get(msg, "child_frame_id"),
            np.array([_get(t, "x"), _get(t, "y"), _get(t, "z")], np.float64),
            np.array([_get(q, "x"), _get(q, "y"), _get(q, "z"), _get(q, "w")], np.float64),
        )


@dataclass(frozen=True, slots=True)
class TransformsRecord:
    """A batch of transforms (``tf2_msgs/TFMessage``), e.g. the rig's static extrinsics."""

    transforms: tuple[TransformRecord, ...]

    @property
    def stamp_ns(self) -> int:
        return self.transforms[0].stamp_ns if self.transforms else 0

    def to_ros(self) -> dict[str, Any]:
        return {"transforms": [t.to_ros() for t in self.transforms]}

    @staticmethod
    def from_ros(msg: Any) -> "TransformsRecord":
        return TransformsRecord(tuple(TransformRecord.from_ros(t) for t in _get(msg, "transforms")))


@dataclass(frozen=True, slots=True)
class TruthBox:
    """Projected truth box, ``[x_min, y_min, x_max, y_max]`` px, with visibility flags."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float
    visible: bool
    occlusion: float

    @property
    def xyxy(self) -> np.ndarray:
        return np.array([self.x_min, self.y_min, self.x_max, self.y_max], np.float64)


@dataclass(frozen=True, slots=True)
class TruthBoxesRecord:
    """Truth boxes of one camera frame (``uav_replay_msgs/TruthBoxArray``)."""

    stamp_ns: int
    frame_id: str
    boxes: tuple[TruthBox, ...]

    def to_ros(self) -> dict[str, Any]:
        return {"header": _header(self.stamp_ns, self.frame_id), "boxes": [
            {"x_min": b.x_min, "y_min": b.y_min, "x_max": b.x_max, "y_max": b.y_max,
             "visible": bool(b.visible), "occlusion": b.occlusion} for b in self.boxes]}

    @staticmethod
    def from_ros(msg: Any) -> "TruthBoxesRecord":
        h = _get(msg, "header")
        return TruthBoxesRecord(stamp_from_ros(_get(h, "stamp")), _get(h, "frame_id"), tuple(
            TruthBox(float(_get(b, "x_min")), float(_get(b, "y_min")), float(_get(b, "x_max")),
                     float(_get(b, "y_max")), bool(_get(b, "visible")), float(_get(b, "occlusion")))
            for b in _get(msg, "boxes")))


Record = (CompressedImageRecord | RawImageRecord | CameraInfoRecord | ExposureRecord | ScanRecord
          | TransformRecord | TransformsRecord | TruthBoxesRecord)

# ROS 2 type -> record class, used by the writer and the CDR decoder.
ROS_RECORDS: dict[str, type] = {
    "sensor_msgs/msg/CompressedImage": CompressedImageRecord,
    "sensor_msgs/msg/Image": RawImageRecord,
    "sensor_msgs/msg/CameraInfo": CameraInfoRecord,
    "uav_replay_msgs/msg/CameraExposure": ExposureRecord,
    "sensor_msgs/msg/LaserScan": ScanRecord,
    "geometry_msgs/msg/TransformStamped": TransformRecord,
    "tf2_msgs/msg/TFMessage": TransformsRecord,
    "uav_replay_msgs/msg/TruthBoxArray": TruthBoxesRecord,
}
