"""A corpus of broken and hostile recordings, generated from one small valid recording.

:func:`write_base` writes a short recording on every contract topic (small images so the corpus
stays a few MB); :func:`build_corpus` derives every case of :data:`CASES` from it by cutting,
flipping and rewriting bytes at places found by walking the file's records, plus a few files
written record by record with ``mcap``'s writer (unknown encodings, service schemas, duplicate
channel ids, extreme stamps) and a split bag with its middle file missing.

:func:`run_matrix` runs the real CLI (one subprocess per command and case) and returns what each
did; the tests assert on it and ``scripts/reliability_table.py`` renders it as the README table.
"""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas import ros2
from uav_replay.schemas.contract import FRAME_FLIR, FRAME_HOKUYO, FRAME_IPHONE, TRUTH_METADATA_NAME, Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        ScanRecord, TransformRecord, TransformsRecord)

T0_NS = 1_700_000_000_000_000_000
Q_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F
THERMAL_SHAPE = (128, 160)  # (H, W) px: a small thermal frame keeps the corpus small
COMMANDS = ("info", "check", "recover", "run")
# Exit codes each command may give (README "Exit codes"): 0 ok, 1 check failed / nothing
# recovered, 2 unusable input, 3 lossy recovery, 5 a stream `run` needs is missing.
ALLOWED_EXIT = {"info": {0, 2}, "check": {0, 1, 2}, "recover": {0, 1, 3}, "run": {0, 2, 5}}


# --------------------------------------------------------------------------------------------
# The valid recording everything derives from


def write_base(path: Path, *, duration_s: float = 1.0, t0_ns: int = T0_NS, chunk_size: int = 32 * 1024,
               seed: int = 0) -> Path:
    """A recording on every contract topic: RGB 60 Hz (64x48 JPEG), exposure 60 Hz, thermal
    30 Hz (160x128 mono8 with a warm blob), lidar 40 Hz, both VICON poses 100 Hz, intrinsics and
    tf_static once, truth metadata, and one attachment; zstd chunks of ``chunk_size`` bytes."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = THERMAL_SHAPE
    events: list[tuple[int, Role, int]] = []
    for role, hz in ((Role.VICON_DRONE, 100), (Role.VICON_RIG, 100), (Role.LIDAR, 40), (Role.RGB_IMAGE, 60),
                     (Role.RGB_EXPOSURE, 60), (Role.THERMAL_IMAGE, 30)):
        for k in range(int(duration_s * hz)):
            events.append((t0_ns + k * 1_000_000_000 // hz, role, k))
    events.sort(key=lambda e: (e[0], e[1].value))
    k_flir = np.array([[200.0, 0, w / 2], [0, 200.0, h / 2], [0, 0, 1]])
    k_iphone = np.array([[60.0, 0, 32], [0, 60.0, 24], [0, 0, 1]])
    with RecordingWriter(path, chunk_size=chunk_size, force=True) as wr:
        wr.write(Role.TF_STATIC, TransformsRecord((
            TransformRecord(t0_ns, "rig", FRAME_IPHONE, np.zeros(3), np.array([-0.5, 0.5, -0.5, 0.5])),
            TransformRecord(t0_ns, "rig", FRAME_FLIR, np.array([0.0, -0.1, 0.0]), np.array([-0.5, 0.5, -0.5, 0.5])),
            TransformRecord(t0_ns, "rig", FRAME_HOKUYO, np.array([0.0, 0.0, -0.2]), Q_IDENTITY),
        )), log_time_ns=t0_ns)
        wr.write(Role.RGB_INFO, CameraInfoRecord(t0_ns, FRAME_IPHONE, 64, 48, k_iphone, np.zeros(5)),
                 log_time_ns=t0_ns)
        wr.write(Role.THERMAL_INFO, CameraInfoRecord(t0_ns, FRAME_FLIR, w, h, k_flir, np.zeros(5)),
                 log_time_ns=t0_ns)
        for stamp, role, k in events:
            t_s = (stamp - t0_ns) / 1e9
            drone = np.array([4.0 + 0.5 * t_s, 0.3 * np.sin(t_s), 1.5])
            if role == Role.VICON_DRONE:
                rec = TransformRecord(stamp, "world", "phantom", drone, Q_IDENTITY)
            elif role == Role.VICON_RIG:
                rec = TransformRecord(stamp, "world", "rig", np.array([0.0, 0.0, 1.2]), Q_IDENTITY)
            elif role == Role.LIDAR:
                ranges = np.full(721, 8.0, np.float32)
                ranges[355:366] = np.float32(np.hypot(drone[0], drone[1]))
                rec = ScanRecord(stamp, FRAME_HOKUYO, -np.pi / 2, np.pi / 2, np.pi / 720, 0.0, 0.025, 0.02, 30.0,
                                 ranges)
            elif role == Role.RGB_IMAGE:
                img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
                rec = CompressedImageRecord(stamp, FRAME_IPHONE, "jpeg", cv2.imencode(".jpg", img)[1].tobytes())
            elif role == Role.RGB_EXPOSURE:
                rec = ExposureRecord(stamp, FRAME_IPHONE, 100.0 if k < 30 else 8000.0, 0.004)
            else:
                img = rng.integers(20, 40, THERMAL_SHAPE, dtype=np.uint8)
                cx = 40 + 2 * k
                img[60:68, cx:cx + 14] = 220
                rec = RawImageRecord.from_array(stamp, FRAME_FLIR, img)
            wr.write(role, rec, log_time_ns=stamp + int(rng.integers(1_000_000, 3_000_000)))
        wr.add_json_metadata(TRUTH_METADATA_NAME, {"seed": seed, "corpus": True})
        wr._writer._writer.add_attachment(  # noqa: SLF001 - RecordingWriter has no attachment API
            create_time=t0_ns, log_time=t0_ns, name="calibration.yaml", media_type="application/yaml",
            data=b"flir: {fx: 200}\n")
    return path


# --------------------------------------------------------------------------------------------
# Byte-level helpers


@dataclass(frozen=True, slots=True)
class Rec:
    """One top-level record: opcode, file offset of its opcode byte, offset just past it."""

    opcode: int
    start: int
    end: int


def walk(buf: bytes) -> list[Rec]:
    """Top-level records of a whole, valid MCAP file (after the magic, before the end magic)."""
    out, pos = [], 8
    while pos + 9 <= len(buf) - 8:
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        out.append(Rec(opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


def summary_start(buf: bytes) -> int:
    """The footer's summary_start (0 = no summary)."""
    return struct.unpack_from("<Q", buf, len(buf) - 8 - 20)[0]


def chunks(buf: bytes) -> list[Rec]:
    return [r for r in walk(buf) if r.opcode == OP_CHUNK]


def chunk_messages(buf: bytes, rec: Rec) -> list[tuple[int, int, int]]:
    """``(channel_id, sequence, log_time)`` of each message in one chunk, in order."""
    import zstandard

    p = rec.start + 9 + 8 * 3 + 4
    (clen,) = struct.unpack_from("<I", buf, p)
    comp = buf[p + 4:p + 4 + clen].decode()
    (rlen,) = struct.unpack_from("<Q", buf, p + 4 + clen)
    data = buf[p + 12 + clen:p + 12 + clen + rlen]
    (usize,) = struct.unpack_from("<Q", buf, rec.start + 9 + 16)
    raw = zstandard.decompress(data, usize) if comp == "zstd" else data
    out, q = [], 0
    while q + 9 <= len(raw):
        op, ln = struct.unpack_from("<BQ", raw, q)
        if op == OP_MESSAGE:
            out.append(struct.unpack_from("<HIQ", raw, q + 9))
        q += 9 + ln
    return out


def _set(buf: bytes, offset: int, fmt: str, value) -> bytes:
    b = bytearray(buf)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def _flip_for_crc(buf: bytes, rec: Rec) -> bytes:
    """Flip one byte of a chunk's compressed records so it still decompresses (a raw zstd block)
    to the declared size but its CRC no longer matches."""
    import zstandard

    p = rec.start + 9 + 8 * 3 + 4
    (clen,) = struct.unpack_from("<I", buf, p)
    (rlen,) = struct.unpack_from("<Q", buf, p + 4 + clen)
    d0 = p + 12 + clen
    (usize,) = struct.unpack_from("<Q", buf, rec.start + 9 + 16)
    (crc,) = struct.unpack_from("<I", buf, rec.start + 9 + 24)
    for frac in np.linspace(0.9, 0.3, 61):
        at = d0 + int(frac * rlen)
        b = bytearray(buf)
        b[at] ^= 0x5A
        try:
            out = zstandard.ZstdDecompressor().decompress(bytes(b[d0:d0 + rlen]), max_output_size=usize)
        except zstandard.ZstdError:
            continue
        if len(out) == usize and zlib.crc32(out) != crc:
            return bytes(b)
    raise RuntimeError("no byte of the chunk flips into a CRC mismatch")


# --------------------------------------------------------------------------------------------
# Files written record by record


def _ros2_writer(f, *, chunked: bool = True):
    from mcap.writer import CompressionType, Writer

    w = Writer(f, chunk_size=16 * 1024, compression=CompressionType.ZSTD if chunked else CompressionType.NONE,
               use_chunking=chunked)
    w.start(profile="ros2", library="uav-replay corpus")
    return w


def _encoders():
    """``ros_type -> (schema text, encode(dict) -> bytes)`` for the contract's types."""
    from mcap_ros2._dynamic import serialize_dynamic

    out = {}
    for ros_type in ("geometry_msgs/msg/TransformStamped", "sensor_msgs/msg/LaserScan", "sensor_msgs/msg/Image"):
        name = ros2.schema_name(ros_type)
        text = ros2.schema_text(name)
        out[ros_type] = (name, text, serialize_dynamic(name, text)[name])
    return out


def write_custom(path: Path, *, kind: str, t0_ns: int = T0_NS, n: int = 50) -> Path:
    """Files the valid writer cannot produce; ``kind`` picks one:

    ``unknown_encodings`` (a lidar channel in message encoding ``flatbuffer-x``, VICON with
    schema encoding ``idl-x``), ``service_schema`` (a ``std_srvs/srv/SetBool`` and a LaserScan
    whose schema text has ``---``), ``duplicate_channel_ids`` (two Channel records with id 1 and
    different topics, unchunked), ``stamps_1970`` / ``stamps_far_future`` (log times at 0 ns /
    near the int64 limit, header stamps likewise)."""
    enc = _encoders()
    tf_name, tf_text, tf_enc = enc["geometry_msgs/msg/TransformStamped"]
    sc_name, sc_text, sc_enc = enc["sensor_msgs/msg/LaserScan"]

    def pose(stamp_ns: int, child: str = "phantom") -> bytes:
        return tf_enc(TransformRecord(stamp_ns, "world", child, np.array([4.0, 0.0, 1.5]), Q_IDENTITY).to_ros())

    def scan(stamp_ns: int) -> bytes:
        return sc_enc(ScanRecord(stamp_ns, FRAME_HOKUYO, -1.57, 1.57, 0.5, 0.0, 0.025, 0.02, 30.0,
                                 np.full(7, 5.0, np.float32)).to_ros())

    with open(path, "wb") as f:
        w = _ros2_writer(f, chunked=kind != "duplicate_channel_ids")
        if kind == "unknown_encodings":
            s_tf = w.register_schema(tf_name, "idl-x", tf_text.encode())
            s_sc = w.register_schema(sc_name, "ros2msg", sc_text.encode())
            c_tf = w.register_channel("/vicon/phantom/phantom", "cdr", s_tf)
            c_sc = w.register_channel("/hokuyo/scan", "flatbuffer-x", s_sc)
            c_ok = w.register_channel("/vicon/rig/rig", "cdr", w.register_schema(tf_name, "ros2msg", tf_text.encode()))
            for k in range(n):
                t = t0_ns + k * 10_000_000
                w.add_message(c_tf, t, pose(t), t, k)
                w.add_message(c_sc, t, b"\x01\x02\x03", t, k)
                w.add_message(c_ok, t, pose(t, "rig"), t, k)
        elif kind == "service_schema":
            s_srv = w.register_schema("std_srvs/srv/SetBool", "ros2msg", b"bool data\n---\nbool success\nstring message\n")
            s_sc = w.register_schema(sc_name, "ros2msg", (sc_text + "\n---\nbool ok\n").encode())
            c_srv = w.register_channel("/set_bool", "cdr", s_srv)
            c_sc = w.register_channel("/hokuyo/scan", "cdr", s_sc)
            c_tf = w.register_channel("/vicon/phantom/phantom", "cdr", w.register_schema(tf_name, "ros2msg",
                                                                                          tf_text.encode()))
            for k in range(n):
                t = t0_ns + k * 10_000_000
                w.add_message(c_srv, t, b"\x00\x01\x00\x00\x01", t, k)
                w.add_message(c_sc, t, scan(t), t, k)
                w.add_message(c_tf, t, pose(t), t, k)
        elif kind == "duplicate_channel_ids":
            s_tf = w.register_schema(tf_name, "ros2msg", tf_text.encode())
            s_sc = w.register_schema(sc_name, "ros2msg", sc_text.encode())
            c1 = w.register_channel("/vicon/phantom/phantom", "cdr", s_tf)
            c2 = w.register_channel("/hokuyo/scan", "cdr", s_sc)
            for k in range(n):
                t = t0_ns + k * 10_000_000
                w.add_message(c1, t, pose(t), t, k)
                w.add_message(c2, t + 1, scan(t), t + 1, k)
        elif kind in ("stamps_1970", "stamps_far_future"):
            t_start = 0 if kind == "stamps_1970" else (1 << 63) - 2_000_000_000  # year 2262, int64 edge
            s_tf = w.register_schema(tf_name, "ros2msg", tf_text.encode())
            s_sc = w.register_schema(sc_name, "ros2msg", sc_text.encode())
            c_tf = w.register_channel("/vicon/phantom/phantom", "cdr", s_tf)
            c_rig = w.register_channel("/vicon/rig/rig", "cdr", s_tf)
            c_sc = w.register_channel("/hokuyo/scan", "cdr", s_sc)
            # header stamps: sec is int32 in ROS 2, so the far future saturates at 2038
            stamp0 = 0 if kind == "stamps_1970" else ((1 << 31) - 3) * 1_000_000_000
            for k in range(n):
                dt = k * 10_000_000
                w.add_message(c_tf, t_start + dt, pose(stamp0 + dt), t_start + dt, k)
                w.add_message(c_rig, t_start + dt, pose(stamp0 + dt, "rig"), t_start + dt, k)
                if k % 4 == 0:
                    w.add_message(c_sc, t_start + dt + 1, scan(stamp0 + dt), t_start + dt + 1, k // 4)
        else:
            raise ValueError(f"unknown custom kind {kind!r}")
        w.finish()
    if kind == "duplicate_channel_ids":
        buf = path.read_bytes()
        b = bytearray(buf)
        for r in walk(buf):
            if r.opcode == OP_CHANNEL and struct.unpack_from("<H", buf, r.start + 9)[0] == 2:
                struct.pack_into("<H", b, r.start + 9, 1)
            elif r.opcode == OP_MESSAGE and struct.unpack_from("<H", buf, r.start + 9)[0] == 2:
                struct.pack_into("<H", b, r.start + 9, 1)
        # walk() covers the summary too, which repeats the channel records
        path.write_bytes(bytes(b))
    return path


# --------------------------------------------------------------------------------------------
# The corpus


@dataclass(frozen=True, slots=True)
class Case:
    """One corpus entry. ``cut``: for truncations, the byte offset the file was cut at."""

    name: str
    description: str
    path: Path
    cut: int | None = None


def _derive(base: bytes) -> list[tuple[str, str, bytes, int | None]]:
    """``(name, description, bytes, cut)`` of every case made by rewriting the base file."""
    recs = walk(base)
    chs = [r for r in recs if r.opcode == OP_CHUNK]
    data_end = next(r for r in recs if r.opcode == OP_DATA_END)
    s0 = summary_start(base)
    mid = chs[len(chs) // 2]
    out: list[tuple[str, str, bytes, int | None]] = []
    for pct in (30, 60, 90):
        at = 8 + (data_end.start - 8) * pct // 100
        out.append((f"truncated_{pct}pct", f"cut at {pct} % of the data section (inside a chunk)", base[:at], at))
    at = mid.start + 4
    out.append(("truncated_record_header", "cut 4 bytes into a chunk's 9-byte record header", base[:at], at))
    at = mid.start + 9 + 20
    out.append(("truncated_chunk_header", "cut inside a chunk's header fields", base[:at], at))
    at = s0 + (len(base) - s0) // 2
    out.append(("truncated_summary", "cut in the middle of the summary section", base[:at], at))
    out.append(("truncated_footer", "cut 10 bytes before the end (footer / end magic)", base[:-10], len(base) - 10))
    out.append(("truncated_after_magic", "only the magic and 3 bytes of the header record", base[:11], 11))
    out.append(("crc_mismatch", "one flipped byte in a chunk's payload (CRC mismatch)", _flip_for_crc(base, mid), None))
    p = mid.start + 9 + 8 * 3 + 4 + 4
    out.append(("compression_unknown", "a chunk's compression field says 'zstx'",
                base[:p] + b"zstx" + base[p + 4:], None))
    out.append(("compression_mislabelled", "a chunk's compression field rewritten to 'lz4' (3 bytes: fields shift)",
                _set(base[:p] + b"lz4" + base[p + 3:], p - 4, "<I", 3), None))
    out.append(("huge_chunk_length", "a chunk's record length set to 2^62 bytes, summary cut off",
                _set(base[:s0 + 5], mid.start + 1, "<Q", 1 << 62), None))
    out.append(("huge_records_length", "a chunk's compressed-records length set to 2^62 bytes",
                _set(base, p + 4, "<Q", 1 << 62), None))
    out.append(("huge_uncompressed_size", "a chunk's uncompressed size set to 2^40 bytes",
                _set(base, mid.start + 9 + 16, "<Q", 1 << 40), None))
    first_schema = next(r for r in walk(base[:]) if r.opcode == OP_SCHEMA and r.start >= s0) if any(
        r.opcode == OP_SCHEMA and r.start >= s0 for r in recs) else None
    if first_schema is not None:
        out.append(("huge_string_length", "a summary schema's name length set to 2^31 bytes",
                    _set(base, first_schema.start + 9 + 2, "<I", (1 << 31) - 1), None))
    out.append(("zero_bytes", "an empty file", b"", None))
    out.append(("not_mcap", "a text file named .mcap", b"this is not an MCAP file\n" * 40, None))
    out.append(("magic_only", "just the 8-byte magic", base[:8], None))
    return out


def build_corpus(root: Path) -> dict[str, Case]:
    """Write every case under ``root``; returns them by name (the intact base is ``intact``)."""
    root.mkdir(parents=True, exist_ok=True)
    base_path = write_base(root / "intact.mcap")
    base = base_path.read_bytes()
    cases = {"intact": Case("intact", "valid recording, every contract topic, zstd chunks", base_path)}
    for name, desc, data, cut in _derive(base):
        p = root / f"{name}.mcap"
        p.write_bytes(data)
        cases[name] = Case(name, desc, p, cut)
    for kind, desc in (("unknown_encodings", "unknown schema and message encodings on contract topics"),
                       ("service_schema", "service schema (text with ---) and a LaserScan schema with ---"),
                       ("duplicate_channel_ids", "two channel records with id 1 and different topics"),
                       ("stamps_1970", "log times and header stamps at 0 ns (1970)"),
                       ("stamps_far_future", "log times at the int64 limit (2262), header stamps in 2038")):
        cases[kind] = Case(kind, desc, write_custom(root / f"{kind}.mcap", kind=kind))
    p = root / "empty_channels.mcap"
    with RecordingWriter(p, force=True) as wr:
        for role in (Role.THERMAL_IMAGE, Role.LIDAR, Role.RGB_IMAGE):  # channels without messages
            wr._writer._writer.register_channel(  # noqa: SLF001
                topic=wr.contract.topic(role), message_encoding="cdr",
                schema_id=wr._schema(wr.contract.spec(role).ros_type).id)
        for k in range(20):
            t = T0_NS + k * 10_000_000
            wr.write(Role.VICON_DRONE, TransformRecord(t, "world", "phantom", np.array([4.0, 0, 1.5]), Q_IDENTITY),
                     log_time_ns=t)
    cases["empty_channels"] = Case("empty_channels", "camera and lidar channels with 0 messages", p)
    bag = root / "split_missing_middle"
    bag.mkdir()
    for i in (0, 1, 2):
        write_base(bag / f"split_{i}.mcap", duration_s=0.5, t0_ns=T0_NS + i * 500_000_000, seed=i)
    (bag / "split_1.mcap").unlink()
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n"
        "    - split_0.mcap\n    - split_1.mcap\n    - split_2.mcap\n", encoding="utf-8")
    cases["split_missing_middle"] = Case("split_missing_middle", "rosbag2 folder whose middle file is missing", bag)
    return cases


# --------------------------------------------------------------------------------------------
# Running the CLI over the corpus


@dataclass(frozen=True, slots=True)
class Outcome:
    """What one command did on one case. ``max_rss_mb``: peak resident memory of the process."""

    case: str
    command: str
    exit_code: int
    stdout: str
    stderr: str
    wall_s: float
    max_rss_mb: float
    timed_out: bool = False

    @property
    def traceback(self) -> bool:
        return "Traceback" in self.stderr or "Traceback" in self.stdout

    @property
    def first_error(self) -> str:
        for line in self.stderr.splitlines():
            if ": error: " in line or ": warning: " in line or line.startswith("WARNING:"):
                return line
        return ""


def command_args(command: str, case: Case, out_dir: Path) -> list[str]:
    """The CLI arguments for ``command`` on ``case``, outputs under ``out_dir``."""
    if command == "info":
        return ["info", str(case.path)]
    if command == "check":
        return ["check", str(case.path)]
    if command == "recover":
        return ["recover", str(case.path), "-o", str(out_dir / f"{case.name}.recovered.mcap"), "--force"]
    if command == "run":
        return ["run", str(case.path), "-o", str(out_dir / f"{case.name}.rrd"), "--cameras", "thermal", "--no-images",
                "--no-progress", "--force"]
    raise ValueError(f"unknown command {command!r}")


def run_cli(args: list[str], *, timeout_s: float = 120.0, env: dict[str, str] | None = None,
                name: tuple[str, str] = ("", "")) -> Outcome:
    """Run ``python -m uav_replay.cli.main ARGS`` in a subprocess; its wall time, and its own peak
    RSS after ``exec``.

    The peak comes from polling ``/proc/PID/status`` (``VmHWM``, the high-water mark of the
    process's own address space): ``wait4``'s ``ru_maxrss`` also counts the pages the child shared
    with this (large, torch-loaded) pytest process between ``fork`` and ``exec``.
    """
    import tempfile

    e = dict(os.environ if env is None else env)
    e.setdefault("PYTHONUNBUFFERED", "1")
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:
        t = time.perf_counter()
        proc = subprocess.Popen([sys.executable, "-m", "uav_replay.cli.main", *args], stdout=fo, stderr=fe, env=e,
                                text=True)
        deadline = time.monotonic() + timeout_s
        timed_out = False
        hwm_kb = 0
        while True:
            hwm_kb = max(hwm_kb, _vm_hwm_kb(proc.pid))
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                proc.kill()
                timed_out = True
                pid, status, ru = os.wait4(proc.pid, 0)
                break
            time.sleep(0.01)
        proc.returncode = os.waitstatus_to_exitcode(status)
        wall = time.perf_counter() - t
        fo.seek(0)
        fe.seek(0)
        peak_kb = hwm_kb if hwm_kb else ru.ru_maxrss
        return Outcome(name[0], name[1], proc.returncode, fo.read(), fe.read(), wall, peak_kb / 1024, timed_out)


def _vm_hwm_kb(pid: int) -> int:
    """``VmHWM`` of a running process in kB (0 if it is gone or not yet exec'd into our CLI)."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            if b"uav_replay.cli.main" not in f.read():  # still the forked pytest image
                return 0
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def cli_env(home: Path) -> dict[str, str]:
    """Environment for CLI subprocesses: a temporary HOME (rerun writes config there), the
    repository on ``PYTHONPATH``."""
    env = dict(os.environ)
    env["HOME"] = str(home)
    env["MPLCONFIGDIR"] = str(home / "mpl")  # matplotlib's font cache, built once
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_matrix(cases: dict[str, Case], out_dir: Path, *, commands: tuple[str, ...] = COMMANDS,
               only: Callable[[str, str], bool] | None = None, env: dict[str, str] | None = None,
               timeout_s: float = 120.0) -> list[Outcome]:
    """Every command on every case (filtered by ``only(case, command)``), one subprocess each."""
    out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for name, case in cases.items():
        for command in commands:
            if only is not None and not only(name, command):
                continue
            results.append(run_cli(command_args(command, case, out_dir), timeout_s=timeout_s, env=env,
                                       name=(name, command)))
    return results


def outcomes_json(results: list[Outcome]) -> str:
    """The matrix as JSON (what the table script reads)."""
    return json.dumps([{"case": r.case, "command": r.command, "exit_code": r.exit_code, "wall_s": round(r.wall_s, 2),
                        "max_rss_mb": round(r.max_rss_mb, 1), "traceback": r.traceback, "first_line": r.first_error}
                       for r in results], indent=1)


def main_in_process(argv: list[str], capsys) -> tuple[int, str, str]:
    """``uav-replay ARGV`` in this process, ``(exit code, stdout, stderr)``; any exception escaping
    ``main`` is a traceback. ``main`` installs a SIGTERM handler: the test's own is restored."""
    from uav_replay.cli.main import main

    old = signal.getsignal(signal.SIGTERM)
    try:
        rc = main(argv)
    finally:
        signal.signal(signal.SIGTERM, old)
    out, err = capsys.readouterr()
    return rc, out, err
