"""``uav-replay frame RECORDING (--at S | --index N) [--stream rgb|thermal] -o DIR``: one frame, every stage.

Replays from the start (or ``--start``) with the same pipeline options as ``run``, so the numbers
written equal what ``run`` logged for that frame. Writes PNGs, ``frame.json`` and ``frame.rrd``,
each under a temporary name renamed when complete; the folder is locked (``frame.rrd.partial``)
against a second ``frame`` into it, and a failed write removes a folder this run created.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from uav_replay.cli.run import add_compare_arguments, add_pipeline_arguments
from uav_replay.errors import OutputExistsError, OutputWriteError
from uav_replay.outputs import PartialLock


def register(subparsers) -> None:
    p = subparsers.add_parser("frame", help="dump every intermediate of one frame (PNGs + JSON + rrd)",
                              description=__doc__.splitlines()[0])
    p.add_argument("recording", nargs="+", help="MCAP file(s) or a rosbag2 folder")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--at", type=float, help="first frame at/after this time, seconds from the recording's start")
    g.add_argument("--index", type=int, help="frame number of the stream (from 0)")
    p.add_argument("--stream", choices=("rgb", "thermal"), default="rgb")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--start", type=float, help="replay from here (seconds); use the same value as for run")
    add_pipeline_arguments(p)
    add_compare_arguments(p)
    p.add_argument("--force", action="store_true", help="overwrite files in an existing output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    new_dir = not out.exists()
    lock = PartialLock(out / "frame.rrd")  # first: a second `frame` into the same folder is refused
    try:
        if any(p != lock.partial for p in out.iterdir()) and not args.force:
            raise OutputExistsError(f"{out} exists and is not empty; pass --force to overwrite its files")
        files, fr, runner, fr_b, disagreement = _dump(args, out, lock)
    except BaseException as e:
        left = lock.discard()
        if new_dir and out.exists():  # everything in it is this run's: nothing half done stays
            shutil.rmtree(out, ignore_errors=True)
            left = f"{out} removed"
        if isinstance(e, OutputWriteError):
            raise OutputWriteError(f"{e}; {left}") from None
        raise
    t_s = (fr.t_ns - runner.t0_ns) / 1e9
    for who, r in (("", fr), ("B: ", fr_b)):
        if r is None:
            continue
        print(f"{who}{r.camera} frame {r.index} at {t_s:.3f} s: detection "
              f"{'none' if r.detection_xyxy_px is None else [round(float(v), 1) for v in r.detection_xyxy_px]}"
              f" (score {r.detection_score:.2f}), truth "
              f"{'none' if r.truth_xyxy_px is None else [round(float(v), 1) for v in r.truth_xyxy_px]}")
    if fr_b is not None:
        print(f"A/B: {'agree' if disagreement is None else disagreement.text()}")
    for name, path in sorted(files.items()):
        print(f"  {name:10s} {path}")
    return 0


def _still_ours(lock) -> None:
    gone = lock.gone()
    if gone is not None:
        raise OutputWriteError(f"cannot write {lock.path}: {gone}")


def _dump(args: argparse.Namespace, out: Path, lock):
    """Replay to the frame, write its artifacts, then ``frame.rrd`` through ``lock``'s ``.partial``.
    With ``--compare``: B's artifacts in ``out/<B's name>/``, both in ``frame.rrd``."""
    from uav_replay.cli.run import compare_from_args, params_from_args
    from uav_replay.replay.clock import estimate_clock
    from uav_replay.app.config import load_config
    from uav_replay.app.frame_dump import find_frame, write_frame_artifacts
    from uav_replay.app.runner import Runner
    from uav_replay.replay.source import open_source
    from uav_replay.viz import rrd
    from uav_replay.viz.blueprint import compare_blueprint, review_blueprint
    from uav_replay.viz.review import ReviewLogger

    ns = argparse.Namespace(**vars(args), end=None, every=1, passthrough=False)
    cams = set(ns.cameras.split(",")) | {args.stream}
    ns.cameras = ",".join(sorted(cams))
    params = params_from_args(ns)
    compare = compare_from_args(ns, params)
    config = load_config(args.config)
    paths = args.recording if len(args.recording) > 1 else args.recording[0]
    with open_source(paths, contract=config.contract) as src:
        clock = estimate_clock(src, mode=config.mode, contract=config.contract, overrides=config.clock_overrides,
                               params=config.clock_params)
        fr_b = disagreement = None
        if compare is None:
            runner = Runner(src, params=params, clock=clock)
            fr = find_frame(runner, camera=args.stream, index=args.index, at_s=args.at)
        else:
            from uav_replay.app.compare import SharedDecodes, compare_frames

            decodes = SharedDecodes()
            runner = Runner(src, params=params, clock=clock, decodes=decodes)
            runner_b = Runner(src, params=compare.params, clock=clock, decodes=decodes)
            pairs = compare_frames(runner, runner_b, thresholds=compare.thresholds)
            fr, fr_b, disagreement = find_frame(runner, camera=args.stream, index=args.index, at_s=args.at,
                                                results=pairs, key=lambda item: item[0])
        _still_ours(lock)  # the folder may have gone during the replay: never recreate it
        files = write_frame_artifacts(fr, runner, out)
        if fr_b is not None:  # B's intermediates in a folder named after B
            files.update({f"B {k}": v for k, v in write_frame_artifacts(fr_b, runner_b, out / compare.name).items()})
        _still_ours(lock)
        rec = rrd.new_recording(recording_id=f"uav-replay-frame:{fr.camera}:{fr.index}")
        blueprint = review_blueprint() if compare is None else compare_blueprint(compare.name, cameras=(fr.camera,))
        sink = rrd.save(rec, out / "frame.rrd", blueprint, lock=lock)
        try:
            logger = ReviewLogger(rec, runner, sink=sink)
            logger.log_frame(fr)
            if fr_b is not None:
                logger_b = ReviewLogger(rec, runner_b, variant=compare.name, cols=logger.cols)
                logger_b.log_frame(fr_b)
                if disagreement is not None:
                    logger.log_disagreement(disagreement)
                logger_b.finish()
            logger.finish()
            files["rrd"] = sink.close()  # bounded; raises OutputWriteError on a failed sink
        except BaseException:
            sink.abort()
            raise
    return files, fr, runner, fr_b, disagreement
