"""One simulated flight as other rigs write it: through the official Foxglove SDK, or with the rig's
own ROS 2 exposure type. Every message keeps its log time and stamp, so ``check`` and ``run`` must
give the same verdict and figures as on the ROS 2 CDR original.

The Foxglove copy is what a Foxglove user's logger writes (foxglove-sdk 0.30): protobuf
``foxglove.CompressedImage`` (RGB), ``RawImage`` (thermal mono8), ``LaserScan``,
``CameraCalibration``, ``FrameTransform`` (VICON) and ``FrameTransforms`` (``/tf_static``); the
exposure as a JSON channel (``{"timestamp": {"sec", "nsec"}, "frame_id", "iso", "exposure_time"}``,
a JSON schema or none); the simulator's truth boxes, which no other rig has, pass through the SDK
as their CDR bytes with their ros2msg schema; the truth metadata through ``write_metadata``.
"""

from __future__ import annotations

import json
from pathlib import Path

from uav_replay.replay.source import open_source
from uav_replay.schemas.contract import TRUTH_METADATA_NAME, Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        ScanRecord, TransformRecord, TransformsRecord)

EXPOSURE_JSON_SCHEMA = {"type": "object", "properties": {
    "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
    "frame_id": {"type": "string"}, "iso": {"type": "number"}, "exposure_time": {"type": "number"}}}


def _ts(stamp_ns: int):
    from foxglove.messages import Timestamp

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _frame_transform(t: TransformRecord):
    from foxglove.messages import FrameTransform, Quaternion, Vector3

    x, y, z = (float(v) for v in t.translation_m)
    qx, qy, qz, qw = (float(v) for v in t.rotation_xyzw)
    return FrameTransform(timestamp=_ts(t.stamp_ns), parent_frame_id=t.parent_frame, child_frame_id=t.child_frame,
                          translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _foxglove_message(rec):
    from foxglove import messages as m

    if isinstance(rec, CompressedImageRecord):
        return m.CompressedImage(timestamp=_ts(rec.stamp_ns), frame_id=rec.frame_id, data=bytes(rec.data),
                                 format=rec.format)
    if isinstance(rec, RawImageRecord):
        return m.RawImage(timestamp=_ts(rec.stamp_ns), frame_id=rec.frame_id, width=rec.width, height=rec.height,
                          encoding=rec.encoding, step=rec.step, data=bytes(rec.data))
    if isinstance(rec, CameraInfoRecord):
        p = [float(v) for row in rec.k for v in (*row, 0.0)]
        return m.CameraCalibration(timestamp=_ts(rec.stamp_ns), frame_id=rec.frame_id, width=rec.width,
                                   height=rec.height, distortion_model=rec.distortion_model,
                                   D=[float(v) for v in rec.d], K=[float(v) for v in rec.k.ravel()],
                                   R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], P=p)
    if isinstance(rec, ScanRecord):
        pose = m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        return m.LaserScan(timestamp=_ts(rec.stamp_ns), frame_id=rec.frame_id, pose=pose,
                           start_angle=float(rec.angle_min_rad), end_angle=float(rec.angle_max_rad),
                           ranges=[float(v) for v in rec.ranges_m], intensities=[float(v) for v in rec.intensities])
    if isinstance(rec, TransformsRecord):
        return m.FrameTransforms(transforms=[_frame_transform(t) for t in rec.transforms])
    if isinstance(rec, TransformRecord):
        return _frame_transform(rec)
    raise TypeError(type(rec))


def write_foxglove_copy(src_path: Path, dst_path: Path, *, exposure_schema: bool = True) -> Path:
    """Rewrite a simulated ROS 2 recording through the Foxglove SDK (same log times and stamps).

    :param exposure_schema: give the JSON exposure channel a JSON schema (False: schemaless JSON).
    """
    import foxglove
    from foxglove import channels

    kinds = {CompressedImageRecord: channels.CompressedImageChannel, RawImageRecord: channels.RawImageChannel,
             CameraInfoRecord: channels.CameraCalibrationChannel, ScanRecord: channels.LaserScanChannel,
             TransformRecord: channels.FrameTransformChannel, TransformsRecord: channels.FrameTransformsChannel}
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(dst_path), allow_overwrite=True, context=ctx)
    chans: dict[str, object] = {}
    try:
        with open_source(src_path) as src:
            meta = src.metadata(TRUTH_METADATA_NAME)
            if meta:
                writer.write_metadata(TRUTH_METADATA_NAME, meta)
            for raw, role, rec in src.iter_decoded():
                ch = chans.get(raw.topic)
                if role in (Role.TRUTH_RGB_BOXES, Role.TRUTH_THERMAL_BOXES):
                    if ch is None:
                        schema = src.schema_of(raw.file_index, raw.channel_id)
                        ch = chans[raw.topic] = foxglove.Channel(
                            raw.topic, schema=foxglove.Schema(name=schema.name, encoding="ros2msg", data=schema.data),
                            message_encoding="cdr", context=ctx)
                    ch.log(bytes(raw.data), log_time=raw.log_time_ns)
                elif isinstance(rec, ExposureRecord):
                    if ch is None:
                        ch = chans[raw.topic] = foxglove.Channel(
                            raw.topic, schema=EXPOSURE_JSON_SCHEMA if exposure_schema else None,
                            message_encoding="json", context=ctx)
                    sec, nsec = divmod(rec.stamp_ns, 1_000_000_000)
                    ch.log({"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": rec.frame_id, "iso": rec.iso,
                            "exposure_time": rec.exposure_time_s}, log_time=raw.log_time_ns)
                else:
                    if ch is None:
                        ch = chans[raw.topic] = kinds[type(rec)](raw.topic, context=ctx)
                    ch.log(_foxglove_message(rec), log_time=raw.log_time_ns)
    finally:
        writer.close()
    return dst_path


RIG_EXPOSURE = "rig_msgs/msg/CameraExposure"
RIG_EXPOSURE_MSG = "std_msgs/Header header\nfloat32 iso\nfloat32 exposure_time\n"
# another rig's naming: the shutter time in ms, nested, needs one config line
RIG_SHUTTER = "rig_msgs/msg/Shutter"
RIG_SHUTTER_MSG = ("std_msgs/Header header\nrig_msgs/ShutterTime exposure\nfloat64 sensitivity\n"
                   "================================================================================\n"
                   "MSG: rig_msgs/ShutterTime\nfloat64 duration_ms\nuint8 mode\n")


def write_custom_exposure_copy(src_path: Path, dst_path: Path, *, shutter: bool = False) -> Path:
    """The recording with its exposure in a rig's own ROS 2 type (schema embedded, CDR), every
    other message as it was: ``rig_msgs/msg/CameraExposure`` (``header, iso, exposure_time``: found
    by name) or, with ``shutter``, ``rig_msgs/msg/Shutter`` (``exposure.duration_ms`` in ms and
    ``sensitivity``: one config line each)."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from uav_replay.schemas import ros2

    name, text = (RIG_SHUTTER, RIG_SHUTTER_MSG) if shutter else (RIG_EXPOSURE, RIG_EXPOSURE_MSG)
    header_deps = ("\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" + ros2.definition("std_msgs/Header")
                   + "=" * 80 + "\nMSG: builtin_interfaces/Time\n" + ros2.definition("builtin_interfaces/Time"))
    full = text + header_deps
    encode = serialize_dynamic(name, full)[name]
    with open(dst_path, "wb") as f, open_source(src_path) as src:
        w = Writer(f)
        w.start(profile="ros2", library="tests/replay/foreign.py")
        schema_ids: dict[tuple[int, int], int] = {}
        chan_ids: dict[tuple[int, int], int] = {}
        meta = src.metadata(TRUTH_METADATA_NAME)
        if meta:
            w.add_metadata(TRUTH_METADATA_NAME, meta)
        for raw, role, rec in src.iter_decoded():
            key = (raw.file_index, raw.channel_id)
            custom = role is Role.RGB_EXPOSURE
            if key not in chan_ids:
                schema = src.schema_of(raw.file_index, raw.channel_id)
                sid = (w.register_schema(name, "ros2msg", full.encode()) if custom
                       else w.register_schema(schema.name, schema.encoding, schema.data))
                schema_ids[key] = sid
                chan_ids[key] = w.register_channel(raw.topic, "cdr", sid)
            data = bytes(raw.data)
            if custom:
                sec, nsec = divmod(rec.stamp_ns, 1_000_000_000)
                header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": rec.frame_id}
                msg = ({"header": header, "exposure": {"duration_ms": rec.exposure_time_s * 1e3, "mode": 1},
                        "sensitivity": rec.iso} if shutter
                       else {"header": header, "iso": rec.iso, "exposure_time": rec.exposure_time_s})
                data = encode(msg)
            w.add_message(chan_ids[key], log_time=raw.log_time_ns, data=data, publish_time=raw.publish_time_ns,
                          sequence=raw.sequence)
        w.finish()
    return dst_path


def shutter_config(path: Path) -> Path:
    """The config lines ``rig_msgs/msg/Shutter`` needs."""
    path.write_text('[fields.rgb_exposure]\niso = "sensitivity"\n'
                    'exposure_time_s = { path = "exposure.duration_ms", unit = "ms" }\n')
    return path


def dumps(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=str)
