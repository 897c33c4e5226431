"""One whole review run as a library call: source -> check -> runner -> Rerun sink -> report.

``run_recording`` is what ``uav-replay run``, ``demo`` and ``batch`` call. It writes the ``.rrd``
under a temporary name (locked: a second writer of the same output is refused) and renames it
when complete; an interrupt (KeyboardInterrupt, which the CLI also raises on SIGTERM) stops the
replay, but the part done so far is still finished into a valid ``.rrd`` and report. A write that
fails (the Rerun sink's included, whose errors the SDK does not raise: ``viz.rrd.FileSink``
watches it) ends the run within seconds with :class:`~uav_replay.errors.OutputWriteError`, and
what it leaves is removed or named in the message.
"""

from __future__ import annotations

import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uav_replay.app.runner import Runner, RunParams
from uav_replay.errors import OutputWriteError
from uav_replay.outputs import PartialLock


@dataclass(frozen=True, slots=True)
class RunOutputs:
    """:param rrd: output ``.rrd`` (None with ``serve_url``). :param report_dir: None = no report.
    :param serve_url: stream to a viewer at this gRPC URL instead of a file.
    :param images: log camera images (False = a tiny ``.rrd`` of boxes and trajectories)."""

    rrd: Path | None
    report_dir: Path | None
    serve_url: str | None = None
    images: bool = True


@dataclass
class RunResult:
    summary: dict[str, Any]
    rrd: Path | None
    report_files: dict[str, Path] = field(default_factory=dict)
    wall_s: float = 0.0
    recording_s: float = 0.0
    interrupted: bool = False
    warnings: list[str] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        return self.recording_s / self.wall_s if self.wall_s > 0 else float("nan")

    def summary_text(self) -> str:
        """The short summary printed at the end of a run."""
        s = self.summary
        lines = []
        if self.interrupted:
            lines.append("interrupted: the outputs hold everything processed until then")
        fr = s.get("frames", {})
        lines.append(f"processed {fr.get('rgb', 0)} RGB + {fr.get('thermal', 0)} thermal frames of "
                     f"{self.recording_s:.1f} s in {self.wall_s:.1f} s ({self.realtime_factor:.2f}x real time)")
        for m in ("rgb", "thermal"):
            d = s.get("detection", {}).get(m, {})
            if d.get("correct_rate") is not None:
                lines.append(f"  {m:8s} correct rate {100 * d['correct_rate']:.1f} %   avg score "
                             f"{(d.get('avg_score') or 0):.3f}   detector {d.get('fps') or 0:.0f} fps")
        for m in ("rgb", "thermal", "fused"):
            e = s.get("position_mae_mm", {}).get(m, {})
            if e.get("x") is not None:
                lines.append(f"  {m:8s} position MAE x {e['x']:.0f}  y {e['y']:.0f}  z {e['z']:.0f} mm")
        if s.get("evaluation", "").startswith("skipped"):
            lines.append(f"  evaluation {s['evaluation']}")
        cmp_ = s.get("compare")
        if cmp_:
            lines.append(f"  B = {cmp_['b']['name']} ({'; '.join(cmp_['b']['changed']) or 'the same settings'})")
            for m in ("rgb", "thermal"):
                row = cmp_["a_vs_b"].get(f"detection.{m}.correct_rate", {})
                if row.get("a") is not None or row.get("b") is not None:
                    lines.append(f"  {m:8s} correct rate A {_pct(row.get('a'))}  B {_pct(row.get('b'))}")
            dis = cmp_["disagreements"]
            kinds = ", ".join(f"{k} {n}" for k, n in dis["by_kind"].items() if n)
            lines.append(f"  A/B disagree on {dis['count']} of {sum(dis['frames_compared'].values())} frames"
                         + (f" ({kinds})" if kinds else ""))
        chk = s.get("check", {})
        lines.append(f"  timestamp check: {'passed' if chk.get('passed') else 'FAILED'} "
                     f"({len(chk.get('problems', []))} problems; see `uav-replay check`)"
                     + ("; stamps from the cache" if chk.get("stamps_from_cache") else ""))
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        if self.rrd is not None:
            lines.append(f"wrote {self.rrd}  (open with: rerun {self.rrd})")
        if "md" in self.report_files:
            lines.append(f"wrote {self.report_files['md'].parent}/ (report.json, report.md, PNG plots)")
        return "\n".join(lines)


def run_recording(paths, *, params: RunParams = RunParams(), outputs: RunOutputs, config_path: str | None = None,
                  rate: float = 0.0, progress: bool = True, detector: Any = None, motion: bool = False,
                  compare: Any = None) -> RunResult:
    """Replay ``paths`` through every stage, log to Rerun, write the report.

    :param paths: a recording (file, list of files, rosbag2 folder).
    :param rate: 1.0 paces frames in real time; 0 runs as fast as possible.
    :param motion: estimate each camera's (and the lidar's) clock offset to VICON from motion
        (``check --motion``) and apply it before evaluating; configured offsets still win.
    :param compare: an A/B review (:class:`~uav_replay.app.compare.CompareSpec`): every bundle also
        goes through B's settings, logged beside A's with the disagreements marked, and the report
        gives both (``report.json`` key ``compare``). None: one pipeline.
    :raises OutputBusyError: another process is writing ``outputs.rrd``.
    :raises OutputWriteError: an output could not be written (full disk, folder removed, ...): the
        ``.rrd.partial`` is removed, so is a report folder this run created (unless the ``.rrd`` was
        complete by then); nothing incomplete is left under a final name.
    """
    guard = _OutputGuard(outputs.report_dir)
    try:
        if outputs.rrd is not None and outputs.serve_url is None:  # first: a second writer is refused at once
            guard.lock = PartialLock(outputs.rrd)
        return _run_recording(paths, params=params, outputs=outputs, config_path=config_path, rate=rate,
                              progress=progress, detector=detector, motion=motion, compare=compare, guard=guard)
    except BaseException as e:
        guard.abort(e)
        raise


class _OutputGuard:
    """What a run has opened for writing, so that any error (or a second interrupt) stops the
    sink within a bounded time and leaves nothing that looks finished."""

    def __init__(self, report_dir: Path | None) -> None:
        self.lock: PartialLock | None = None  # OUT.rrd.partial's, taken before any work
        self.sink = None  # the rrd.FileSink, once opened
        self.new_report_dir = report_dir if report_dir is not None and not report_dir.exists() else None
        self.rrd: Path | None = None  # set once the .rrd is complete under its final name

    def abort(self, error: BaseException) -> None:
        left = ""
        if self.sink is not None and self.rrd is None:
            left = self.sink.abort()
        elif self.lock is not None and self.sink is None:
            left = self.lock.discard()
        if self.new_report_dir is not None and self.rrd is None:  # this run made it: nothing in it is kept
            shutil.rmtree(self.new_report_dir, ignore_errors=True)
        if isinstance(error, OutputWriteError):
            extra = left if left and left not in str(error) else ""
            if self.rrd is not None:
                extra = f"the recording itself is complete: {self.rrd}"
            if extra:
                error.args = (f"{error}; {extra}",)


def _run_recording(paths, *, params: RunParams, outputs: RunOutputs, config_path: str | None, rate: float,
                   progress: bool, detector: Any, motion: bool, compare: Any, guard: _OutputGuard) -> RunResult:
    from tqdm import tqdm

    from uav_replay.replay.check import check_recording
    from uav_replay.replay.clock import estimate_clock
    from uav_replay.app.config import check_params, load_config
    from uav_replay.app.report import write_plots, write_report
    from uav_replay.replay.source import open_source

    config = load_config(config_path)
    t_wall = time.perf_counter()
    name = str(paths if isinstance(paths, (str, os.PathLike)) else ", ".join(map(str, paths)))
    with open_source(paths, contract=config.contract) as src:
        # The check's pass over the file (decompression, mostly off the GIL) runs while the
        # Rerun SDK and the viewer layout are imported (~0.5 s).
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uav-replay-check")
        try:
            checking = pool.submit(check_recording, src, params=check_params(config), contract=config.contract,
                                   recording=name)
            from uav_replay.viz import rrd
            from uav_replay.viz.blueprint import review_blueprint
            from uav_replay.viz.review import ReviewLogger

            check = checking.result()
        finally:
            pool.shutdown(wait=True)  # an interrupt waits for the pass, which reads the still open file
        # the check's pass left the recording's stamps on the source: this fit reads nothing
        clock = estimate_clock(src, mode=config.mode, contract=config.contract, overrides=config.clock_overrides,
                               params=config.clock_params)
        motion_report: dict[str, Any] = {}
        if motion:
            from uav_replay.app.offsets import clock_overrides_from_motion, motion_offsets

            sensors = ("thermal", "lidar") + (("rgb",) if "rgb" in params.cameras and detector is not None else ())
            offsets = motion_offsets(src, sensors=sensors, detector=detector)
            overrides = clock_overrides_from_motion(offsets, config.clock_overrides)
            clock = estimate_clock(src, mode=config.mode, contract=config.contract, overrides=overrides,
                                   params=config.clock_params)
            motion_report = {k: {"ok": m.ok, "offset_ms": m.offset_ns / 1e6 if m.ok else None,
                                 "precision_ms": m.precision_ns / 1e6 if m.ok else None, "reason": m.reason,
                                 "applied": k in ("rgb", "thermal", "lidar") and m.ok and not m.at_bound
                                 and m.precision_ns <= 5e6} for k, m in offsets.items()}
        runner_b = found = decodes = None
        if compare is not None:
            from uav_replay.app.compare import Disagreements, SharedDecodes

            decodes, found = SharedDecodes(), Disagreements()
        runner = Runner(src, params=params, detector=detector, clock=clock, decodes=decodes)
        if compare is not None:
            detector_b = None
            if "rgb" in runner.cameras and not params.passthrough:  # other weights fail now (exit 6), not mid-run
                from uav_replay.app.weights import load_detector
                from uav_replay.pipeline.rgb import RgbParams

                detector_b = load_detector(compare.params.weights, params=compare.params.rgb_params
                                           or RgbParams(num_threads=1))
            runner_b = Runner(src, params=compare.params, detector=detector_b, clock=clock, decodes=decodes)
        rec = rrd.new_recording(recording_id=f"uav-replay:{Path(name).name}")
        if compare is not None:
            from uav_replay.viz.blueprint import compare_blueprint

            blueprint = compare_blueprint(compare.name, cameras=runner.cameras)
        else:
            blueprint = review_blueprint()
        if outputs.serve_url is not None:
            rec.connect_grpc(outputs.serve_url, default_blueprint=blueprint)
        elif outputs.rrd is not None:
            guard.sink = rrd.save(rec, outputs.rrd, blueprint, lock=guard.lock)  # into OUT.rrd.partial
        logger = ReviewLogger(rec, runner, images=outputs.images, sink=guard.sink)
        logger_b = None if compare is None else ReviewLogger(rec, runner_b, images=outputs.images,
                                                             variant=compare.name, cols=logger.cols)
        sink = outputs.serve_url is not None or outputs.rrd is not None  # False: perception only (benchmarks)
        t0 = src.start_ns or 0
        logger.log_problems([p.to_json() for p in check.problems], t0)
        duration_s = check.duration_s
        if params.end_s is not None:
            duration_s = min(duration_s, params.end_s)
        if params.start_s is not None:
            duration_s -= params.start_s
        bar = tqdm(total=max(duration_s, 0.0), unit="s rec", desc="run", disable=not progress,
                   dynamic_ncols=True, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}, {rate_fmt}]")
        interrupted = False
        t_first = None
        wall_first = None
        last_t = None
        n_frames = 0
        if compare is not None:
            from uav_replay.app.compare import compare_frames

            results = compare_frames(runner, runner_b, thresholds=compare.thresholds, found=found)
        else:
            results = ((fr, None, None) for fr in runner.frames_iter())
        try:
            for fr, fr_b, disagreement in results:
                if t_first is None:
                    t_first, wall_first = fr.t_ns, time.perf_counter()
                if rate > 0:  # pace: frame time relative to the first, scaled
                    ahead = (fr.t_ns - t_first) / 1e9 / rate - (time.perf_counter() - wall_first)
                    if ahead > 0:
                        time.sleep(ahead)
                if sink:
                    logger.log_frame(fr)
                    if fr_b is not None:
                        logger_b.log_frame(fr_b)
                    if disagreement is not None:
                        logger.log_disagreement(disagreement)
                last_t = fr.t_ns
                # frame times (corrected clock) can run past the log-time span the total was taken
                # from: clamp, so the bar never passes 100 % (TqdmWarning, a negative ETA)
                done = min((fr.t_ns - t_first) / 1e9, bar.total)
                if done > bar.n:
                    bar.update(done - bar.n)
                n_frames += 1
                if progress and n_frames % 30 == 0:  # frames/s of the whole loop, not just the detector
                    bar.set_postfix_str(f"{n_frames / max(time.perf_counter() - wall_first, 1e-9):.1f} frames/s",
                                        refresh=False)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if not interrupted and bar.total > bar.n:
                bar.update(bar.total - bar.n)  # the last frame comes before the recording's end
            bar.close()
        plots: dict[str, Path] = {}
        if guard.sink is not None:
            guard.sink.check()  # a sink that failed meanwhile ends the run here, before any plot
        if interrupted:  # end soon: the sink first (bounded; a failed one surfaces here), then the plots
            _finish(logger, logger_b)
        if outputs.report_dir is not None:
            # The sink encodes and writes on its own threads, seconds behind a fast replay such as
            # --passthrough: drawing the plots before the logger's finish (which waits for the
            # sink to confirm everything) overlaps the two.
            runner.report.check_series = _check_series(check)
            plots = write_plots(runner.report, outputs.report_dir)
            if compare is not None:
                from uav_replay.app.report import write_compare_plot

                t_dis = [(d.t_ns - (runner.t0_ns or 0)) / 1e9 for d in found.events]
                plots["ab_error"] = write_compare_plot(runner.report, runner_b.report, outputs.report_dir,
                                                       b_name=compare.name, disagreement_t_s=t_dis)
        if not interrupted:
            _finish(logger, logger_b)  # bounded: a failed file sink raises OutputWriteError here at the latest
        warnings = list(src.warnings)
        stamps = src.stamps
        summary = runner.summary(recording=name, check={"passed": check.passed,
                                                        "problems": [p.line() for p in check.problems],
                                                        "stamps_from_cache": bool(stamps and stamps.from_cache)})
        if interrupted:
            summary["interrupted"] = True
        if compare is not None:
            from uav_replay.app.compare import compare_summary

            summary_b = runner_b.summary(recording=name, check=summary["check"])
            summary["compare"] = compare_summary(compare, summary, summary_b, found, t0_ns=runner.t0_ns or 0)
        if motion_report:
            summary["motion_offsets"] = motion_report
    rec_s = 0.0 if t_first is None or last_t is None else (last_t - t_first) / 1e9
    rrd_path = None
    if guard.sink is not None:  # the footer (bounded), then the rename into place
        rrd_path = guard.rrd = guard.sink.close()
    del rec, logger, logger_b
    wall = time.perf_counter() - t_wall
    summary["wall_s"] = wall
    summary["recording_s"] = rec_s
    summary["realtime_factor"] = rec_s / wall if wall > 0 else None
    files: dict[str, Path] = {}
    if outputs.report_dir is not None:
        runner.report.summary = summary
        files = {**write_report(runner.report, outputs.report_dir, plots=False), **plots}
    return RunResult(summary, rrd_path, files, wall, rec_s, interrupted, warnings)


def _finish(logger, logger_b) -> None:
    """B's logger first (its trajectories), then A's, which sends every row and waits for the sink."""
    if logger_b is not None:
        logger_b.finish()
    logger.finish()


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _check_series(check) -> dict[str, dict[str, Any]]:
    """Per-topic arrays for the report's timing plot (inter-arrival interval, log - stamp)."""
    import numpy as np

    out: dict[str, dict[str, Any]] = {}
    series = getattr(check, "series", {}) or {}
    t0 = None
    for topic, s in series.items():
        log = np.asarray(getattr(s, "log_ns", getattr(s, "log", [])), np.int64)
        stamp = np.asarray(getattr(s, "stamp_ns", getattr(s, "stamp", [])), np.int64)
        if len(log) == 0:
            continue
        t0 = log.min() if t0 is None else min(t0, log.min())
        out[topic] = {"log": log, "stamp": stamp}
    for topic, d in out.items():
        t = (d["log"] - t0) / 1e9
        lat = (d["log"] - d["stamp"]) / 1e6 if len(d["stamp"]) == len(d["log"]) else np.zeros(0)
        out[topic] = {"t_s": t, "interval_ms": np.diff(t) * 1000, "latency_ms": lat}
    return out
