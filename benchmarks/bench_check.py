"""Benchmark ``check``: throughput (MB/s of recording) and its ratio to raw ``mcap`` iteration.

Writes a recording with realistic payload sizes under /tmp (random-byte JPEG stand-ins at 60 Hz,
640x512 mono8 thermal at 30 Hz, 721-beam scans at 40 Hz, VICON at 2 x 100 Hz; random bytes do not
compress, so the file is as large as a real one), then times, in the same run and on the same file:
raw ``mcap.reader.make_reader(f).iter_messages(log_time_order=True)``, ``Source.iter_raw`` and
``check_recording``. Each is best of ``--repeat``. Result: ``benchmarks/results/check.json``.

    .venv/bin/python benchmarks/bench_check.py [--duration 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from uav_replay.replay.check import check_recording
from uav_replay.replay.source import open_source
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import CompressedImageRecord, RawImageRecord, ScanRecord, TransformRecord

T0_NS = 1_700_000_000_000_000_000


def write_recording(path: Path, *, duration_s: float, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.5, 10.0, 721).astype(np.float32)
    streams = [(Role.RGB_IMAGE, 60.0, 35e6, 12e6), (Role.THERMAL_IMAGE, 30.0, 12.5e6, 8e6),
               (Role.LIDAR, 40.0, -8e6, 2e6), (Role.VICON_DRONE, 100.0, 0.0, 1e6), (Role.VICON_RIG, 100.0, 0.0, 1e6)]
    msgs = []
    for k, (role, hz, off, floor) in enumerate(streams):
        n = int(duration_s * hz)
        lat = floor + rng.exponential(1e6, n)
        for i in range(n):
            c = T0_NS + int(i * 1e9 / hz)
            msgs.append((c + int(lat[i]), k, i, role, c + int(off)))
    msgs.sort()
    with RecordingWriter(path, force=True) as w:
        for log, _, i, role, stamp in msgs:
            if role is Role.RGB_IMAGE:
                rec = CompressedImageRecord(stamp, "iphone_optical", "jpeg", rng.bytes(250_000))
            elif role is Role.THERMAL_IMAGE:
                rec = RawImageRecord.from_array(stamp, "flir_optical", rng.integers(0, 256, (512, 640), dtype=np.uint8))
            elif role is Role.LIDAR:
                rec = ScanRecord(stamp, "hokuyo", -np.pi / 2, np.pi / 2, np.radians(0.25), 0.0, 0.025, 0.02, 30.0,
                                 ranges)
            else:
                rec = TransformRecord(stamp, "world", "phantom" if role is Role.VICON_DRONE else "rig",
                                      np.array([1.0, 0.0, 1.2]), np.array([0.0, 0.0, 0.0, 1.0]))
            w.write(role, rec, log_time_ns=log)


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def raw_mcap(path: Path) -> None:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages(log_time_order=True):
            pass


def source_iter(path: Path) -> None:
    with open_source(path) as src:
        for _ in src.iter_raw():
            pass


def check(path: Path) -> None:
    with open_source(path) as src:
        check_recording(src)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="recording length, s")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "check.json"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_check_") as d:
        path = Path(d) / "bench.mcap"
        t = time.perf_counter()
        write_recording(path, duration_s=args.duration)
        write_s = time.perf_counter() - t
        size_mb = path.stat().st_size / 1e6
        load_before = os.getloadavg()
        t_raw = best_of(lambda: raw_mcap(path), args.repeat)
        t_src = best_of(lambda: source_iter(path), args.repeat)
        t_chk = best_of(lambda: check(path), args.repeat)
        with open_source(path) as src:
            report = check_recording(src)
        n_msgs = sum(s.count for s in report.streams.values())
    result = {
        "recording_s": args.duration, "file_mb": round(size_mb, 1), "messages": n_msgs, "write_s": round(write_s, 2),
        "raw_mcap_s": round(t_raw, 3), "raw_mcap_mb_s": round(size_mb / t_raw, 1),
        "source_iter_s": round(t_src, 3), "source_iter_mb_s": round(size_mb / t_src, 1),
        "check_s": round(t_chk, 3), "check_mb_s": round(size_mb / t_chk, 1),
        "check_over_raw_mcap": round(t_chk / t_raw, 3), "check_over_source_iter": round(t_chk / t_src, 3),
        "goal_check_mb_s": 300, "repeat": args.repeat,
        "loadavg_before": [round(v, 2) for v in load_before], "loadavg_after": [round(v, 2) for v in os.getloadavg()],
        "machine": platform.machine(), "cpus": os.cpu_count(),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
