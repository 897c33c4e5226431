"""Benchmark ``replay.source`` against raw ``mcap`` iteration, and peak RSS on a big file.

Writes ``benchmarks/results/source.json``: MB/s of ``Source.iter_raw`` and of
``make_reader(f).iter_messages(log_time_order=True)`` over the same file (best of ``--repeat``
alternating runs, page cache warm), their ratio (goal <= 1.2; ``Source`` checks chunk CRCs by
default, which raw ``mcap`` does not, so the ratio without CRCs is reported too), and the peak RSS of a fresh
subprocess that iterates the whole file with ``Source`` (goal < 200 MB for a >= 2 GB file).

The file is generated under ``/tmp`` from random-payload CompressedImage messages (60 Hz) plus
VICON poses (100 Hz), and deleted afterwards.

    .venv/bin/python benchmarks/bench_source.py [--size-gb 2.0] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_replay.replay.writer import RecordingWriter  # noqa: E402
from uav_replay.schemas.contract import Role  # noqa: E402
from uav_replay.schemas.records import CompressedImageRecord, TransformRecord  # noqa: E402

IMAGE_BYTES = 250_000  # about a 1080p JPEG


def make_file(path: Path, size_bytes: int, *, seed: int = 0) -> int:
    """Write a recording of about ``size_bytes``; returns its message count."""
    rng = np.random.default_rng(seed)
    t0 = 1_700_000_000_000_000_000
    n_images = max(1, size_bytes // IMAGE_BYTES)
    count = 0
    with RecordingWriter(path, force=True) as w:
        for i in range(n_images):
            t = t0 + i * 16_666_667
            w.write(Role.RGB_IMAGE, CompressedImageRecord(t, "iphone_optical", "jpeg", rng.bytes(IMAGE_BYTES)),
                    log_time_ns=t + 3_000_000)
            count += 1
            # VICON at 100 Hz: 5 poses per 3 frames.
            for k in range((i * 5) // 3, ((i + 1) * 5) // 3):
                tv = t0 + k * 10_000_000
                w.write(Role.VICON_DRONE, TransformRecord(tv, "world", "phantom", rng.normal(size=3),
                                                          np.array([0.0, 0.0, 0.0, 1.0])), log_time_ns=tv + 500_000)
                count += 1
    return count


def _cpu_s() -> float:
    """User + system CPU seconds of this process so far (all threads)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def time_mcap(path: Path) -> tuple[float, int, float]:
    """(wall s, payload bytes, CPU s) of raw ``mcap`` iteration in log-time order."""
    from mcap.reader import make_reader

    n = 0
    c = _cpu_s()
    t = time.perf_counter()
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(log_time_order=True):
            n += len(message.data)
    return time.perf_counter() - t, n, _cpu_s() - c


def time_source(path: Path, *, validate_crcs: bool = True) -> tuple[float, int, float]:
    """(wall s, payload bytes, CPU s) of ``Source.iter_raw`` (its prefetch thread included)."""
    from uav_replay.replay.source import open_source

    n = 0
    c = _cpu_s()
    t = time.perf_counter()
    with open_source(path, validate_crcs=validate_crcs) as src:
        for m in src.iter_raw():
            n += len(m.data)
    return time.perf_counter() - t, n, _cpu_s() - c


_RSS_CHILD = """
import resource, sys
sys.path.insert(0, {root!r})
from uav_replay.replay.source import open_source
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
n = 0
with open_source({path!r}) as src:
    for m in src.iter_raw():
        n += 1
print(base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, n)
"""


def peak_rss_mb(path: Path) -> tuple[float, float, int]:
    """(RSS after imports, peak RSS after the full iteration) in MB, and the message count."""
    out = subprocess.run([sys.executable, "-c", _RSS_CHILD.format(root=str(ROOT), path=str(path))],
                         check=True, capture_output=True, text=True).stdout.split()
    return int(out[0]) / 1024, int(out[1]) / 1024, int(out[2])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size-gb", type=float, default=0.3, help="size of the generated file, GB (default 0.3)")
    ap.add_argument("--repeat", type=int, default=2, help="timed runs of each reader (best is kept)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "source.json")
    args = ap.parse_args(argv)

    fd, name = tempfile.mkstemp(prefix="uav_replay_bench_", suffix=".mcap", dir="/tmp")
    os.close(fd)
    path = Path(name)
    try:
        t = time.perf_counter()
        n_messages = make_file(path, int(args.size_gb * 1e9))
        write_s = time.perf_counter() - t
        size = path.stat().st_size
        time_mcap(path)  # warm the page cache
        mcap_s, source_s, nocrc_s = [], [], []
        cpu: dict[str, list[float]] = {"mcap": [], "source": [], "source_no_crc": []}
        load_during = []
        for _ in range(args.repeat):
            s, n_ref, c = time_mcap(path)
            mcap_s.append(s)
            cpu["mcap"].append(c)
            s, n_src, c = time_source(path)
            source_s.append(s)
            cpu["source"].append(c)
            s, _, c = time_source(path, validate_crcs=False)
            nocrc_s.append(s)
            cpu["source_no_crc"].append(c)
            load_during.append(os.getloadavg()[0])
        if n_src != n_ref:
            raise SystemExit(f"payload bytes differ: source {n_src}, mcap {n_ref}")
        rss_base, rss_peak, n_rss = peak_rss_mb(path)
        result = {
            "file_bytes": size,
            "messages": n_messages,
            "write_s": round(write_s, 2),
            "mcap_s": round(min(mcap_s), 3),
            "source_s": round(min(source_s), 3),
            "mcap_MBps": round(size / 1e6 / min(mcap_s), 1),
            "source_MBps": round(size / 1e6 / min(source_s), 1),
            "ratio_source_over_mcap": round(min(source_s) / min(mcap_s), 3),
            "ratio_goal": 1.2,
            "source_no_crc_s": round(min(nocrc_s), 3),
            "ratio_source_no_crc_over_mcap": round(min(nocrc_s) / min(mcap_s), 3),
            "cpu_s": {k: round(min(v), 3) for k, v in cpu.items()},
            "cpu_ratio_source_over_mcap": round(min(cpu["source"]) / min(cpu["mcap"]), 3),
            "note": ("Source reads, decompresses and CRC-checks the next chunk in a background thread (zstd, "
                     "crc32 and pread release the GIL), so its wall time hides the CRC only when a second core "
                     "is free; cpu_s counts all threads. CRC validation stays on by default (a flipped byte in "
                     "an incompressible zstd block is otherwise undetected); open_source(validate_crcs=False) "
                     "is the fast path."),
            "loadavg_1min_during_runs": [round(v, 2) for v in load_during],
            "peak_rss_MB": round(rss_peak, 1),
            "rss_after_import_MB": round(rss_base, 1),
            "peak_rss_goal_MB": 200,
            "rss_messages": n_rss,
            "loadavg": [round(v, 2) for v in os.getloadavg()],
            "command": f"benchmarks/bench_source.py --size-gb {args.size_gb} --repeat {args.repeat}",
        }
    finally:
        path.unlink(missing_ok=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
