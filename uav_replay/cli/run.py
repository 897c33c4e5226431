"""``uav-replay run RECORDING -o OUT.rrd``: replay through every stage into a Rerun recording + report.

The ``.rrd`` is written as ``OUT.rrd.partial`` and renamed when complete; on Ctrl-C / SIGTERM the
part done so far is still finished into a valid, readable ``.rrd`` (and report), then the command
exits 130.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uav_replay.errors import OutputExistsError, UsageError
from uav_replay.outputs import check_writable


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="replay a recording through perception into a Rerun .rrd + report",
                              description=__doc__.splitlines()[0])
    add_run_arguments(p)
    p.set_defaults(func=run)


def add_pipeline_arguments(p) -> None:
    """The options that decide what the pipeline computes; ``run``, ``frame`` and ``batch`` share
    them (``frame`` must see the same ones as ``run`` to reproduce its numbers)."""
    p.add_argument("--config", help="TOML config ([topics], [clock.<sensor>], [sync], [check])")
    p.add_argument("--cameras", default="rgb,thermal", help="cameras to process: rgb,thermal")
    p.add_argument("--method", choices=("geometric", "paper"), default="geometric",
                   help="localization reported as the headline (both are always computed)")
    p.add_argument("--lidar-length", choices=("geometric", "paper"), default="geometric",
                   help="object length L from N_p beams: geometric 2D tan((N_p-1) inc/2) or the paper's 2D tan(N_p/4)")
    p.add_argument("--iso-threshold", type=float, default=6400.0, help="ISO at or above which thermal is used")
    p.add_argument("--weights", help="RGB detector weights (default: shipped)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--thermal-verifier", default="shipped", metavar="W.pt",
                   help="crop verifier that gates the thermal track, drone or not (default: the shipped one, "
                        "made by `train --verifier`)")
    g.add_argument("--no-thermal-verifier", dest="thermal_verifier", action="store_const", const=None,
                   help="no verifier: every track the detector holds is reported")
    p.add_argument("--rgb-verifier", nargs="?", const="shipped", default=None, metavar="W.pt",
                   help="also gate each RGB box with a visible crop verifier (no value: the shipped one, trained on "
                        "real outdoor clips only; default: off)")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", nargs="+", help="MCAP file(s) or a rosbag2 folder")
    p.add_argument("-o", "--output", help="output .rrd (default: RECORDING with .rrd)")
    p.add_argument("--report", help="report folder (default: <output stem>_report next to the .rrd)")
    p.add_argument("--start", type=float, help="start, seconds from the recording's start")
    p.add_argument("--end", type=float, help="end, seconds from the recording's start")
    p.add_argument("--rate", type=float, default=0.0, help="1.0 paces in real time; 0 = as fast as possible")
    add_pipeline_arguments(p)
    p.add_argument("--every", type=int, default=1, help="process every N-th frame of each camera")
    p.add_argument("--rgb-detect-every", type=int, default=1, metavar="N",
                   help="while a track is held, run the RGB detector on every N-th frame only (the track "
                        "coasts in between; 2 = 30 Hz on a 60 fps camera)")
    p.add_argument("--workers", type=int, default=1, help="threads decoding frames ahead of the pipeline (0 = inline)")
    p.add_argument("--no-images", action="store_true", help="log boxes and trajectories only (tiny .rrd)")
    p.add_argument("--motion", action="store_true",
                   help="estimate clock offsets to VICON from motion (as check --motion) and apply them first")
    p.add_argument("--passthrough", action="store_true", help="replay and log without perception")
    add_compare_arguments(p)
    p.add_argument("--serve", action="store_true",
                   help="stream to a Rerun viewer on 127.0.0.1 over gRPC instead of writing a file "
                        "(start one with: rerun --bind 127.0.0.1)")
    p.add_argument("--serve-url", default="rerun+http://127.0.0.1:9876/proxy", help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def add_compare_arguments(p: argparse.ArgumentParser) -> None:
    """An A/B review: ``run`` and ``frame`` take the same two options."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--compare", metavar="B.toml",
                   help="also run B = these settings (a sweep set's keys, [compare] thresholds) on the same "
                        "frames, log both into one .rrd and mark where they disagree")
    g.add_argument("--compare-weights", metavar="W.pt", help="as --compare, B = other RGB detector weights")


def compare_from_args(args: argparse.Namespace, params):
    """The :class:`~uav_replay.app.compare.CompareSpec` of ``--compare`` / ``--compare-weights``, or None."""
    if not (getattr(args, "compare", None) or getattr(args, "compare_weights", None)):
        return None
    if params.passthrough:
        raise UsageError("--compare: expected a pipeline to compare, found --passthrough (no perception)")
    from uav_replay.app.compare import compare_weights, load_compare

    if args.compare:
        return load_compare(args.compare, base=params)
    return compare_weights(args.compare_weights, base=params)


def params_from_args(args: argparse.Namespace):
    """Turn parsed arguments into :class:`~uav_replay.app.runner.RunParams`."""
    from dataclasses import replace

    from uav_replay.pipeline.lidar import LidarParams
    from uav_replay.pipeline.modality import ModalityParams
    from uav_replay.app.runner import RunParams

    cameras = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
    bad = [c for c in cameras if c not in ("rgb", "thermal")]
    if bad or not cameras:
        raise UsageError(f"--cameras: expected rgb and/or thermal, found {args.cameras!r}")
    if getattr(args, "workers", 1) < 0:
        raise UsageError(f"--workers: expected >= 0, found {args.workers}")
    if args.every < 1:
        raise UsageError(f"--every: expected >= 1, found {args.every}")
    if getattr(args, "rgb_detect_every", 1) < 1:
        raise UsageError(f"--rgb-detect-every: expected >= 1, found {args.rgb_detect_every}")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise UsageError(f"--end ({args.end} s) must be after --start ({args.start} s)")
    if args.iso_threshold <= 0:
        raise UsageError(f"--iso-threshold: expected > 0, found {args.iso_threshold}")
    base = RunParams()
    band = min(base.modality.band_iso, args.iso_threshold / 2)
    return replace(base, start_s=args.start, end_s=args.end, cameras=cameras, every=args.every, method=args.method,
                   weights=args.weights, thermal_verifier=getattr(args, "thermal_verifier", "shipped"),
                   rgb_verifier=getattr(args, "rgb_verifier", None),
                   passthrough=args.passthrough, workers=getattr(args, "workers", 1),
                   rgb_detect_every=getattr(args, "rgb_detect_every", 1),
                   lidar=replace(LidarParams(), length_formula=args.lidar_length),
                   modality=replace(ModalityParams(), iso_threshold=args.iso_threshold, band_iso=band))


def run(args: argparse.Namespace) -> int:
    from uav_replay.app.session import RunOutputs, run_recording

    rec_paths = args.recording if len(args.recording) > 1 else args.recording[0]
    first = Path(args.recording[0])
    out = Path(args.output) if args.output else first.with_suffix(".rrd")
    report_dir = Path(args.report) if args.report else out.with_name(out.stem + "_report")
    if not args.serve and out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    params = params_from_args(args)
    compare = compare_from_args(args, params)
    if not args.serve:
        check_writable(out)
    if report_dir is not None:
        check_writable(report_dir / "report.json")
    outputs = RunOutputs(rrd=None if args.serve else out, report_dir=report_dir,
                         serve_url=args.serve_url if args.serve else None, images=not args.no_images)
    result = run_recording(rec_paths, params=params, outputs=outputs, config_path=args.config, rate=args.rate,
                           progress=not args.no_progress, motion=args.motion, compare=compare)
    print(result.summary_text())
    return 130 if result.interrupted else 0
