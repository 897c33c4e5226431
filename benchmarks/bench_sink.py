"""Benchmark the Rerun file sink against the size of the image chunks ``viz.rrd.Columns`` sends.

Writes ``benchmarks/results/sink.json``: for each chunk size, the wall and CPU seconds that a fresh
subprocess takes to send ``--total-mb`` of 250 kB JPEG-sized random blobs as ``EncodedImage``
columns (through ``rrd._blob_column``, as a replay does) and flush them into an ``.rrd``. Each
size runs in its own process, sizes alternating over ``--repeat`` rounds; the median is reported.
This is what chose ``Columns.max_bytes`` (4 MB).

    .venv/bin/python benchmarks/bench_sink.py [--sizes-mb 1,2,4,8,16] [--total-mb 1000] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import os, sys, time
import numpy as np
import rerun as rr
from uav_replay.viz import rrd
chunk_mb, total_mb, out = float(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
rec = rr.RecordingStream("bench-sink")
rec.save(out)
blob = os.urandom(250_000)
per = max(1, int(chunk_mb * 1e6) // len(blob))
t0, c0 = time.perf_counter(), time.process_time()
i = 0
for _ in range(max(1, int(total_mb * 1e6) // (per * len(blob)))):
    ts = np.arange(i, i + per, dtype=np.int64).astype("datetime64[ns]")
    i += per
    rec.send_columns("camera/image", indexes=[rr.TimeColumn("time", timestamp=ts)],
                     columns=rr.EncodedImage.columns(blob=rrd._blob_column([blob] * per),
                                                     media_type=["image/jpeg"] * per))
rec.flush()
print(time.perf_counter() - t0, time.process_time() - c0, i * len(blob) / 1e6)
"""


def run_once(chunk_mb: float, total_mb: float) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as d:
        out = subprocess.run([sys.executable, "-c", _CHILD, str(chunk_mb), str(total_mb), str(Path(d) / "s.rrd")],
                             capture_output=True, text=True, check=True, cwd=ROOT)
        wall, cpu, mb = (float(x) for x in out.stdout.split())
    return {"wall_s": wall, "cpu_s": cpu, "mb": mb}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes-mb", default="1,2,4,8,16")
    ap.add_argument("--total-mb", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "sink.json"))
    a = ap.parse_args()
    sizes = [float(x) for x in a.sizes_mb.split(",") if x]
    runs: dict[str, list[dict[str, float]]] = {str(s): [] for s in sizes}
    for _ in range(a.repeat):
        for s in sizes:
            runs[str(s)].append(run_once(s, a.total_mb))
    result = {"total_mb": a.total_mb, "blob_bytes": 250_000, "cpus": os.cpu_count(), "loadavg": os.getloadavg(),
              "chunks": {}}
    for s, rs in runs.items():
        med = {k: sorted(r[k] for r in rs)[len(rs) // 2] for k in ("wall_s", "cpu_s")}
        result["chunks"][s] = {**med, "cpu_s_per_gb": med["cpu_s"] / (rs[0]["mb"] / 1000), "runs": rs}
        print(f"chunks of {s:>4} MB: wall {med['wall_s']:.2f} s  cpu {med['cpu_s']:.2f} s  "
              f"({result['chunks'][s]['cpu_s_per_gb']:.2f} CPU-s per GB)", flush=True)
    result["max_rss_children_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
