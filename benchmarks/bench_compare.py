#!/usr/bin/env python3
"""An A/B review's cost (issue #19): ``run --compare`` against a single ``run`` of the same recording.

    .venv/bin/python benchmarks/bench_compare.py [--duration 20] [--pairs 3] [--cameras rgb,thermal]

B raises the thermal detector's contrast floor (``[thermal] min_contrast``), so B runs every stage
A runs, both RGB detectors included: the costly case. Single and A/B runs alternate, each a fresh
process reading the recording cold (``UAV_REPLAY_CACHE=off``); ``ratio`` is A/B wall time over
the single run's of the same pair (this machine is shared: only ratios from one invocation count).
Writes ``benchmarks/results/compare.json``; goal: ratio <= 1.6.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_run import CLI, REPO, simulate, timed  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--cameras", default="rgb,thermal")
    ap.add_argument("--seed", type=int, default=61)
    args = ap.parse_args()
    rec = Path(tempfile.gettempdir()) / f"uav_bench_compare_{args.duration:g}s_s{args.seed}.mcap"
    simulate(rec, args.duration, seed=args.seed, small=False)
    work = Path(tempfile.mkdtemp(prefix="uav_bench_compare_"))
    b_toml = work / "B.toml"
    b_toml.write_text("[thermal]\nmin_contrast = 60.0\n")
    env = {**os.environ, "UAV_REPLAY_CACHE": "off", "HOME": str(work), "MPLBACKEND": "Agg"}
    base = CLI + ["run", str(rec), "--no-progress", "--force", "--cameras", args.cameras]
    pairs = []
    for i in range(args.pairs):
        single = timed(base + ["-o", str(work / f"single{i}.rrd")], env)
        ab = timed(base + ["-o", str(work / f"ab{i}.rrd"), "--compare", str(b_toml)], env)
        rep = json.loads((work / f"ab{i}_report" / "report.json").read_text())
        pairs.append({"single_wall_s": single["wall_s"], "ab_wall_s": ab["wall_s"], "ratio": ab["wall_s"] / single["wall_s"],
                      "single_cpu_s": single["cpu_s"], "ab_cpu_s": ab["cpu_s"],
                      "single_peak_rss_mb": single["peak_rss_mb"], "ab_peak_rss_mb": ab["peak_rss_mb"],
                      "disagreements": rep["compare"]["disagreements"]["count"]})
        print(f"pair {i + 1}: single {single['wall_s']:.1f} s, A/B {ab['wall_s']:.1f} s, "
              f"ratio {pairs[-1]['ratio']:.2f}", flush=True)
    out = {"recording_s": args.duration, "cameras": args.cameras, "b": "[thermal] min_contrast = 60.0",
           "pairs": pairs, "ratio_median": statistics.median(p["ratio"] for p in pairs),
           "loadavg": os.getloadavg(), "goal_ratio": 1.6}
    dest = REPO / "benchmarks" / "results" / "compare.json"
    dest.write_text(json.dumps(out, indent=2) + "\n")
    print(f"median ratio {out['ratio_median']:.2f} (goal <= 1.6); wrote {dest}")


if __name__ == "__main__":
    main()
