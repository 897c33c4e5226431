"""``uav-replay batch RECORDINGS... -o OUTDIR``: every recording x parameter set as Ray tasks + one summary.

Without ``--ray`` a local Ray runtime starts on 127.0.0.1 (``--workers`` jobs at once); with
``--ray ADDRESS`` (``auto``, ``host:6379``, ``ray://host:10001``) the jobs go to that cluster,
which must see the recordings and OUTDIR at the same paths. Finished jobs are skipped on a re-run;
a failed job is retried once, then listed in ``OUTDIR/failed.json``.

Parameter precedence (lowest to highest): built-in defaults, the run options below, the sweep
set's keys. Exit codes: 0 all jobs finished; 1 some job failed; 2 bad arguments; 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uav_replay.cli.run import add_pipeline_arguments
from uav_replay.errors import EXIT_INTERRUPTED


def register(subparsers) -> None:
    p = subparsers.add_parser("batch", help="run many recordings x parameter sets on Ray; aggregate report",
                              description=__doc__.splitlines()[0])
    p.add_argument("recording", nargs="+", help="MCAP files or rosbag2 folders, one recording each")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder (OUTDIR/<recording>/<set>/run.rrd, summary.md)")
    p.add_argument("--ray", metavar="ADDRESS", help="existing Ray cluster: auto, host:6379 or ray://host:10001 "
                                                   "(default: a local runtime on 127.0.0.1)")
    p.add_argument("--sweep", metavar="FILE.toml", help="parameter sets: [[set]] name = ..., lidar_length, "
                                                       "iso_threshold, method, weights, every, [set.thermal] ...")
    p.add_argument("--cpus-per-job", type=float, default=1.0, metavar="N", help="Ray num_cpus of each job (default 1)")
    # dest differs from ``run --workers`` (decode threads), which params_from_args reads
    p.add_argument("--workers", type=int, dest="batch_workers", metavar="N",
                   help="jobs at once on the local runtime (default: CPU cores / cpus-per-job)")
    p.add_argument("--job-plots", action="store_true", help="also write each job's report plots (slower)")
    g = p.add_argument_group("run options (as for `uav-replay run`; a sweep set overrides them)")
    add_pipeline_arguments(g)
    g.add_argument("--start", type=float, help="start, seconds from each recording's start")
    g.add_argument("--end", type=float, help="end, seconds from each recording's start")
    g.add_argument("--every", type=int, default=1, help="process every N-th frame of each camera")
    g.add_argument("--no-images", action="store_true", help="log boxes and trajectories only (tiny .rrd files)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run, passthrough=False)


def run(args: argparse.Namespace) -> int:
    from uav_replay.cli.run import params_from_args
    from uav_replay.app.batch import load_sweep, run_batch

    base = params_from_args(args)
    sets = load_sweep(args.sweep, base=base) if args.sweep else None
    result = run_batch(args.recording, Path(args.output), sets=sets, base=base, address=args.ray,
                       workers=args.batch_workers, cpus_per_job=args.cpus_per_job, config_path=args.config,
                       images=not args.no_images, plots=args.job_plots, progress=not args.no_progress)
    print(result.summary_text())
    if result.interrupted:  # one line on stderr, as every other command's interrupt
        print(f"uav-replay batch: interrupted; {result.finished} of {result.jobs} jobs finished (kept), the others "
              f"stopped and not kept", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 1 if result.failed else 0
