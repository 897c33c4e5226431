"""Scans of another place: a Hokuyo UTM-30LX-like scanner in an office with people walking, the
drone nowhere in them - what a recording whose lidar stream came from elsewhere (or a lidar that
never sees the drone) gives the pipeline.

The scanner as its ROS driver (urg_node) publishes it: 1081 beams over 270 degrees (0.25 degree
steps, -135..+135), 40 Hz, ``range_min`` 0.023 m, ``range_max`` 60 m, intensities present, and
0.001 m for every beam without a valid echo (glass, dark surfaces, beyond 30 m). Range noise
+-10 mm under 10 m and +-30 mm beyond (the UTM-30LX data sheet), mixed pixels (a return between
foreground and background) at half the depth edges.

The room, in the lidar frame (x forward, y left): 14 x 9 m, a glass wall section, a pillar, a
desk, an open door; three people (torsos 0.45 x 0.3 m) walk back and forth at 1.0-1.4 m/s
through the sector in front of the scanner, 1.5 to 8 m away - where the cameras see the drone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic

from uav_replay.replay.source import open_source
from uav_replay.schemas.records import ScanRecord

N_BEAMS = 1081
ANGLE_MIN_RAD = float(np.deg2rad(-135.0))
INCREMENT_RAD = float(np.deg2rad(0.25))
ERROR_CODE_M = 0.001
_ROOM_X_M, _ROOM_Y_M = (-2.0, 12.0), (-4.5, 4.5)
_GLASS_X_M = (6.0, 9.0)  # on the +y wall: most beams there come back with no echo
_DOOR_Y_M = (-1.0, 0.2)  # on the -x wall: open, nothing within 30 m behind it
_BOXES = (((5.0, 2.0), (0.25, 0.25)), ((3.0, -3.2), (0.8, 0.4)))  # (centre, half size) m: pillar, desk
# people: (start, end) of a back-and-forth walk (m), speed (m/s); torso semi-axes 0.225 x 0.15 m
_WALKS = ((((2.0, -3.0), (2.0, 3.0)), 1.2), (((4.5, 3.0), (4.5, -3.0)), 1.0), (((1.0, 0.5), (9.0, 0.5)), 1.4))


def _ray_box(d: np.ndarray, c: tuple[float, float], h: tuple[float, float]) -> np.ndarray:
    """Distance along unit rays ``d`` (B, 2) from the origin to an axis-aligned box; inf on miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.array(c) - h - 0.0) / d
        t2 = (np.array(c) + h) / d
    lo, hi = np.minimum(t1, t2).max(axis=1), np.maximum(t1, t2).min(axis=1)
    return np.where((hi >= lo) & (lo > 0), lo, np.inf)


def _ray_ellipse(d: np.ndarray, c: np.ndarray, a: float, b: float, heading: float) -> np.ndarray:
    R = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]])
    o, dd = (R @ -c) / [a, b], (d @ R.T) / [a, b]
    A, B, C = (dd * dd).sum(1), 2 * dd @ o, o @ o - 1
    disc = B * B - 4 * A * C
    with np.errstate(invalid="ignore"):
        t = (-B - np.sqrt(disc)) / (2 * A)
    return np.where((disc > 0) & (t > 0), t, np.inf)


def scan_at(t_s: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(ranges (1081,), intensities (1081,))`` float32 of the office at ``t_s`` seconds."""
    ang = ANGLE_MIN_RAD + INCREMENT_RAD * np.arange(N_BEAMS)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(d[:, 0] > 0, _ROOM_X_M[1] / d[:, 0], _ROOM_X_M[0] / d[:, 0])
        ty = np.where(d[:, 1] > 0, _ROOM_Y_M[1] / d[:, 1], _ROOM_Y_M[0] / d[:, 1])
    r = np.minimum(np.abs(tx), np.abs(ty))
    hit = d * r[:, None]
    glass = (np.abs(hit[:, 1] - _ROOM_Y_M[1]) < 1e-6) & (hit[:, 0] > _GLASS_X_M[0]) & (hit[:, 0] < _GLASS_X_M[1])
    door = (np.abs(hit[:, 0] - _ROOM_X_M[0]) < 1e-6) & (hit[:, 1] > _DOOR_Y_M[0]) & (hit[:, 1] < _DOOR_Y_M[1])
    r[door] = 45.0
    fg = np.zeros(N_BEAMS, bool)
    for c, h in _BOXES:
        r = np.minimum(r, _ray_box(d, c, h))
    for (a, b), v in _WALKS:
        a, b = np.asarray(a), np.asarray(b)
        length = float(np.linalg.norm(b - a))
        u = (t_s * v / length) % 2.0
        u = u if u <= 1.0 else 2.0 - u
        heading = float(np.arctan2(*(b - a)[::-1]))
        tp = _ray_ellipse(d, a + u * (b - a), 0.15, 0.225, heading)  # walking: shoulders across the path
        fg |= tp < r
        r = np.minimum(r, tp)
    noisy = r + rng.normal(0.0, 1.0, N_BEAMS) * np.where(r < 10.0, 0.01, 0.03)
    edges = np.flatnonzero(np.abs(np.diff(r)) > 0.3)
    mixed = edges[rng.random(len(edges)) < 0.5]
    noisy[mixed] = (r[mixed] + r[mixed + 1]) / 2  # a return between the two surfaces
    no_echo = (r > 30.0) | (glass & (rng.random(N_BEAMS) < 0.6) & ~fg) | (rng.random(N_BEAMS) < 0.01)
    noisy[no_echo] = ERROR_CODE_M
    inten = np.where(no_echo, 0.0, 6000.0 / np.maximum(r, 0.5) ** 0.5 + rng.normal(0, 150, N_BEAMS))
    return noisy.astype(np.float32), inten.astype(np.float32)


def replace_scans(src: Path, dst: Path, *, seed: int = 0) -> Path:
    """Copy an MCAP recording with every LaserScan replaced by one of the office (same stamps,
    log times, topic and frame); everything else byte for byte."""
    with open_source(src) as s:
        scan_topics = {c.topic for c in s.channels if c.schema_name.endswith("LaserScan")}
        stamps = {(m.raw.topic, m.raw.log_time_ns): (m.record.stamp_ns, m.record.frame_id)
                  for m in s.iter_decoded(topics=sorted(scan_topics))}
    rng = np.random.default_rng(seed)
    t0 = min(v[0] for v in stamps.values())
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile=reader.get_header().profile, library="uav-replay tests")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        encoders: dict[int, object] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            if channel.id not in channel_ids:
                if schema is not None and schema.id not in schema_ids:
                    schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                channel_ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                             schema_ids.get(schema.id, 0) if schema else 0,
                                                             dict(channel.metadata))
                if channel.topic in scan_topics:
                    encoders[channel.id] = serialize_dynamic(schema.name, schema.data.decode())[schema.name]
            data = msg.data
            if channel.id in encoders:
                stamp, frame = stamps[(channel.topic, msg.log_time)]
                ranges, inten = scan_at((stamp - t0) / 1e9, rng)
                rec = ScanRecord(stamp, frame, ANGLE_MIN_RAD, ANGLE_MIN_RAD + INCREMENT_RAD * (N_BEAMS - 1),
                                 INCREMENT_RAD, 0.025 / 1440, 0.025, 0.023, 60.0, ranges, inten)
                data = encoders[channel.id](rec.to_ros())
            w.add_message(channel_ids[channel.id], msg.log_time, data, msg.publish_time, msg.sequence)
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()
    return dst
