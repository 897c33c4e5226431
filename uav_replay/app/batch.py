"""Many recordings: one review run per recording x parameter set, as Ray tasks, then one aggregate.

Layout of an output folder (``OUTDIR``)::

    OUTDIR/<recording>/<set>/run.rrd        the job's Rerun recording
    OUTDIR/<recording>/<set>/report.json    its report (the body ``uav-replay run`` writes), + report.md
    OUTDIR/summary.json, summary.md, summary_*.png   the aggregate over every finished job
    OUTDIR/failed.json                      jobs that failed twice in this batch, with their errors
    OUTDIR/.batch/                          lock file and per-job attempt logs (bookkeeping)

A job works in ``OUTDIR/<recording>/.<set>.partial-<id>/`` and renames it to ``<set>/`` only
when both files are complete, so a job that crashed or was killed leaves nothing that looks
finished. A re-run skips every job whose folder exists (resume: nothing is recomputed) and
removes partial folders left by a killed batch. A job that raises, or whose worker dies, is
retried once by Ray (``max_retries=1, retry_exceptions=True``); if it fails again it is listed in
``failed.json`` and the batch goes on. A job whose output cannot be written (full disk, folder
removed: :class:`~uav_replay.errors.OutputWriteError`) is not retried: every other job would meet
the same disk, so the batch cancels the rest and stops with exit 7 (finished jobs are kept).

Parameter precedence (lowest to highest): :class:`~uav_replay.app.runner.RunParams` defaults,
the command line's run options (the ``base`` params), the sweep set's keys.

Nothing here imports rerun or Ray at module level: the job function (:func:`run_job`) calls
:func:`uav_replay.app.session.run_recording` inside the worker, and Ray is imported by
:func:`run_batch` only.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from uav_replay.app.config import read_toml
from uav_replay.app.overrides import NAME_RE, apply_overrides, resolve_files
from uav_replay.app.runner import RunParams
from uav_replay.errors import OutputBusyError, OutputWriteError, ReplayError, UsageError
from uav_replay.outputs import atomic_save, atomic_write_bytes, write_error

BOOKKEEPING_DIR = ".batch"
PARTIAL_MARK = ".partial-"
RRD_NAME = "run.rrd"
REPORT_NAME = "report.json"
DEFAULT_SET = "default"


# -- parameter sets ----------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class ParamSet:
    """One named parameter set of a sweep.

    :param name: folder name of its jobs (letters, digits, ``_ . + -``).
    :param overrides: the keys as written in the sweep file (shown in the summary).
    :param params: the base params with the overrides applied.
    """

    name: str
    overrides: Mapping[str, Any]
    params: RunParams


# Flat sweep keys: each converter takes (value, params, where) and returns the new params.
def load_sweep(path: str | os.PathLike, *, base: RunParams = RunParams()) -> tuple[ParamSet, ...]:
    """Read a sweep file: ``[[set]]`` tables, each with a ``name`` and keys overriding ``base``.

    A relative ``weights`` path is taken relative to the sweep file's folder. Keys:
    ``lidar_length``, ``iso_threshold``, ``method``, ``weights``, ``every``, ``cameras``,
    ``start_s``, ``end_s``, and tables ``[set.<field>]`` for the nested params (``thermal``,
    ``lidar``, ``modality``, ``localize``, ``fusion``, ``tracker_rgb``, ...).

    :raises UsageError: unreadable or invalid TOML, no sets, a bad or repeated name, a bad key.
    """
    p = Path(path)
    data = read_toml(p, what="sweep")
    extra = sorted(set(data) - {"set"})
    if extra:
        raise UsageError(f"sweep {p}: unknown top-level key {extra[0]!r}; expected only [[set]] tables")
    sets = data.get("set")
    if not isinstance(sets, list) or not sets or not all(isinstance(s, dict) for s in sets):
        raise UsageError(f"sweep {p}: expected at least one [[set]] table, found {len(sets or [])}")
    out: list[ParamSet] = []
    for i, s in enumerate(sets):
        name = s.get("name")
        where = f"sweep {p}: set {i + 1} ({name!r})"
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise UsageError(f"{where}: expected a name of letters, digits and _ . + - (a folder name), found {name!r}")
        if any(o.name == name for o in out):
            raise UsageError(f"sweep {p}: set name {name!r} appears twice; names must be unique")
        ov = resolve_files({k: v for k, v in s.items() if k != "name"}, p.parent, where)
        out.append(ParamSet(name, ov, apply_overrides(base, ov, where=where)))
    return tuple(out)


# -- jobs ----------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class BatchJob:
    """One recording x one parameter set: what a Ray task receives (plain, picklable).

    :param recording: the recording's path (absolute; a file or a rosbag2 folder).
    :param recording_name: its folder name under ``out_root``.
    :param out_root: the batch's OUTDIR (absolute).
    :param images: log camera images into the ``.rrd``.
    :param plots: also write the per-job report's PNG plots (slow: seconds per job).
    :param batch_id: identifies this batch invocation in the attempt logs.
    :param threads: OpenCV threads a job may use (its CPU share).
    """

    recording: str
    recording_name: str
    set_name: str
    params: RunParams
    out_root: str
    config_path: str | None = None
    images: bool = True
    plots: bool = False
    batch_id: str = ""
    threads: int = 1

    @property
    def out_dir(self) -> Path:
        return Path(self.out_root) / self.recording_name / self.set_name

    @property
    def key(self) -> str:
        return f"{self.recording_name}/{self.set_name}"


@dataclass(frozen=True, slots=True)
class JobOutcome:
    """What a finished job returns: its folder, and wall / recording seconds."""

    key: str
    out_dir: str
    wall_s: float
    recording_s: float
    warnings: tuple[str, ...] = ()
    write_error: str | None = None  # the output could not be written: the batch stops (no retry)


def is_finished(out_dir: Path) -> bool:
    """True when the job folder holds both outputs (it only ever appears complete, by rename)."""
    return (out_dir / RRD_NAME).is_file() and (out_dir / REPORT_NAME).is_file()


def attempts_path(out_root: Path, recording_name: str, set_name: str) -> Path:
    return Path(out_root) / BOOKKEEPING_DIR / "attempts" / recording_name / f"{set_name}.jsonl"


def run_job(job: BatchJob) -> JobOutcome:
    """Run one job (the Ray task body): a review run into a partial folder, renamed when complete.

    Appends one line per attempt to the job's attempt log. An interrupted run (task cancelled)
    raises, so it is never taken for finished.

    :raises ReplayError: the run was interrupted; any error of the run itself passes through.
    """
    from uav_replay.app.report import ReportData, write_report
    from uav_replay.app.session import RunOutputs, run_recording

    final = job.out_dir
    if is_finished(final):
        return JobOutcome(job.key, str(final), 0.0, 0.0)
    log = attempts_path(Path(job.out_root), job.recording_name, job.set_name)
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a", encoding="utf-8") as f:
            f.write(json.dumps({"batch_id": job.batch_id, "pid": os.getpid(), "host": socket.gethostname(),
                                "start_unix_s": time.time()}) + "\n")
    except OSError as e:  # the output disk, not the job: returned, so that Ray does not retry it
        return JobOutcome(job.key, str(final), 0.0, 0.0, write_error=str(write_error(log, e)))
    try:
        import cv2

        cv2.setNumThreads(max(1, job.threads))
    except ImportError:  # pragma: no cover - cv2 is a dependency
        pass
    tmp = final.parent / f".{final.name}{PARTIAL_MARK}{uuid.uuid4().hex[:12]}"
    try:
        tmp.mkdir(parents=True)
    except OSError as e:
        return JobOutcome(job.key, str(final), 0.0, 0.0, write_error=str(write_error(tmp, e)))
    try:
        result = run_recording(job.recording, params=job.params, config_path=job.config_path, progress=False,
                               outputs=RunOutputs(rrd=tmp / RRD_NAME, report_dir=tmp if job.plots else None,
                                                  images=job.images))
        if result.interrupted:
            raise ReplayError(f"{job.key}: interrupted before the end of the recording; not kept")
        if not job.plots:
            write_report(ReportData(summary=result.summary), tmp, plots=False)
        try:
            os.rename(tmp, final)
        except OSError:
            if not is_finished(final):
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # another run of the same job finished first
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            final.parent.rmdir()  # only if no other job of this recording is there
        except OSError:
            pass
        if isinstance(e, OutputWriteError):  # returned, not raised: a retry would hide the fault
            return JobOutcome(job.key, str(final), 0.0, 0.0, write_error=f"{e}; its partial folder removed")
        raise
    return JobOutcome(job.key, str(final), result.wall_s, result.recording_s, tuple(result.warnings))


def recording_names(recordings: Sequence[str | os.PathLike]) -> list[str]:
    """A unique folder name per recording: its stem, or ``<parent>_<stem>`` where stems collide.

    :raises UsageError: a recording given twice, or names that still collide.
    """
    paths = [Path(r).resolve() for r in recordings]
    if len(set(paths)) != len(paths):
        dup = next(p for p in paths if paths.count(p) > 1)
        raise UsageError(f"recording {dup} is given twice; expected each recording once")

    def stem(p: Path) -> str:
        return p.stem if p.suffix else p.name

    stems = [stem(p) for p in paths]
    names = [f"{p.parent.name}_{s}" if stems.count(s) > 1 else s for p, s in zip(paths, stems)]
    names = [re.sub(r"[^A-Za-z0-9_.+-]", "_", n).lstrip(".") or "recording" for n in names]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise UsageError(f"two recordings map to the output folder {dup!r}; rename one of them")
    return names


def plan_jobs(recordings: Sequence[str | os.PathLike], sets: Sequence[ParamSet], out_root: str | os.PathLike, *,
              config_path: str | None = None, images: bool = True, plots: bool = False, batch_id: str = "",
              threads: int = 1) -> list[BatchJob]:
    """One :class:`BatchJob` per recording x set, recordings outer, in the order given."""
    root = str(Path(out_root).resolve())
    cfg = None if config_path is None else str(Path(config_path).resolve())
    return [BatchJob(str(Path(r).resolve()), n, s.name, s.params, root, cfg, images, plots, batch_id, threads)
            for r, n in zip(recordings, recording_names(recordings)) for s in sets]


# -- the batch -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class FailedJob:
    """A job that failed on every attempt: ``error`` is one line, ``detail`` the full text."""

    recording: str
    recording_name: str
    set_name: str
    error: str
    attempts: int
    detail: str = field(default="", repr=False)

    def to_json(self) -> dict[str, Any]:
        return {"recording": self.recording, "recording_name": self.recording_name, "set": self.set_name,
                "error": self.error, "attempts": self.attempts, "detail": self.detail}


@dataclass
class BatchResult:
    """What :func:`run_batch` did. ``summary`` is the ``summary.json`` body."""

    out_root: Path
    jobs: int
    skipped: int
    finished: int
    failed: list[FailedJob]
    wall_s: float
    summary: dict[str, Any]
    interrupted: bool = False
    files: dict[str, Path] = field(default_factory=dict)

    def summary_text(self) -> str:
        """The short summary the CLI prints."""
        s = self.summary
        lines = [f"{self.jobs} jobs ({len(s.get('recordings', []))} recordings x {len(s.get('sets', []))} sets): "
                 f"{self.finished} finished ({self.skipped} already done before), {len(self.failed)} failed, "
                 f"in {self.wall_s:.1f} s" + ("  [interrupted]" if self.interrupted else "")]
        for f in self.failed:
            lines.append(f"  failed {f.recording_name}/{f.set_name} after {f.attempts} attempt(s): {f.error}")
        for key, b in s.get("best", {}).items():
            if b is not None and key in HEADLINE_METRICS:
                m = METRICS[key]
                name = b["set"] if len(b["tied"]) < 2 else "tie of " + ", ".join(b["tied"])
                lines.append(f"  best {m.label}: {name} ({_fmt(b['mean'], m)}{m.unit_text})")
        if "md" in self.files:
            lines.append(f"wrote {self.files['md']} (+ summary.json, plots); failed jobs in {self.out_root / 'failed.json'}")
        return "\n".join(lines)


def _lock(out_root: Path):
    """Hold an exclusive lock on ``OUTDIR/.batch/lock`` (released when the process ends)."""
    import fcntl

    p = out_root / BOOKKEEPING_DIR / "lock"
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        f = open(p, "a+")
    except OSError as e:
        raise write_error(p, e) from None
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise OutputBusyError(f"another uav-replay batch is writing {out_root} (lock {p} is held); "
                              f"expected one batch per output folder") from None
    return f


def remove_partials(out_root: Path) -> int:
    """Delete partial job folders left by a killed batch; returns how many."""
    n = 0
    for d in Path(out_root).glob(f"*/.*{PARTIAL_MARK}*"):
        if d.is_dir():
            shutil.rmtree(d, ignore_errors=True)
            n += 1
    return n


def count_running(out_root: Path) -> int:
    """Jobs under way now: their partial folders (needs OUTDIR on a file system the driver sees)."""
    return sum(1 for d in Path(out_root).glob(f"*/.*{PARTIAL_MARK}*") if d.is_dir())


def _file_id(p: Path) -> tuple[int, int] | None:
    try:
        st = p.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _connect_ray(address: str | None, *, workers: int, cpus_per_job: float) -> bool:
    """Connect to ``address``, or start a loopback-only local runtime; True if started here."""
    if address is None:
        # Every Ray process listens on 127.0.0.1 only; no usage statistics leave the machine.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    # Ray's C++ core installs Abseil's failure signal handler for SIGTERM in this process during
    # ray.init: a SIGTERM there printed "*** SIGTERM received ***" and a stack dump on our stderr
    # and aborted 3 s later (exit -6; measured: SIGTERM 4 s after the lock). Off (read when ray is
    # first imported; RAY_DISABLE_FAILURE_SIGNAL_HANDLER=0 brings it back, for its workers too).
    os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")
    import signal
    import threading

    import ray

    if ray.is_initialized():
        return False

    # A Ctrl-C / SIGTERM is held while ray.init runs and acted on right after it (shutdown, then
    # KeyboardInterrupt: exit 130). Measured, SIGTERM n s after the batch's lock: raised inside
    # ray.init once its core worker is half made, the driver died at exit with SIGSEGV (-11, 5 s
    # after the signal; n = 4, 5); through Ray's own handler (``sys.exit(15)``, which ray.init
    # installs) the SystemExit was lost in a finalizer and the batch ran on to the 8 s deadline (n = 0.5).
    held: list[int] = []
    main_thread = threading.current_thread() is threading.main_thread()
    previous = {}
    if main_thread:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: held.append(signum))
    ray_utils = getattr(getattr(ray, "_private", None), "utils", None)
    rays_setter = getattr(ray_utils, "set_sigterm_handler", None)
    if main_thread and rays_setter is not None:
        ray_utils.set_sigterm_handler = lambda handler: None  # keep the holding handler in place
    try:
        _ray_init(ray, address, workers=workers, cpus_per_job=cpus_per_job)
    except SystemExit:  # a SIGTERM during ray.init through Ray's handler (a Ray without that setter)
        raise KeyboardInterrupt from None
    finally:
        if rays_setter is not None:
            ray_utils.set_sigterm_handler = rays_setter
        for sig, handler in previous.items():
            if handler is not None:  # None: not installed from Python, nothing to restore
                signal.signal(sig, handler)
    if held:  # the runtime is up: end it as an interrupted batch would
        ray.shutdown()
        raise KeyboardInterrupt
    return True


def _ray_init(ray, address: str | None, *, workers: int, cpus_per_job: float) -> None:
    import logging

    if address is None:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
        if soft != resource.RLIM_INFINITY:  # its processes inherit it: measured, ray.init timed out after 38 s
            raise OutputWriteError(f"cannot start a local Ray runtime under a file size limit ({soft} bytes, "
                                   f"ulimit -f): its own session files need more; raise the limit or pass --ray")
        try:
            ray.init(num_cpus=max(1, math.ceil(workers * cpus_per_job)), include_dashboard=False,
                     log_to_driver=False, logging_level=logging.WARNING, object_store_memory=128 * 1024 * 1024,
                     namespace="uav-replay")
        except Exception as e:  # noqa: BLE001 - Ray raises bare Exception ("timed out during startup")
            first = " ".join(str(e).split())[:300]
            raise UsageError(f"cannot start a local Ray runtime: {first}") from None
    else:
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING, namespace="uav-replay")
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise UsageError(f"--ray {address}: cannot connect to a Ray cluster there: {e}") from None


def _error_text(e: BaseException) -> tuple[str, str]:
    """(one line, full text) of a task's error; the original exception where Ray kept it."""
    cause = getattr(e, "cause", None)
    if isinstance(cause, BaseException):
        one = f"{type(cause).__name__}: {cause}"
    else:
        one = f"{type(e).__name__}: {e}"
    one = " ".join(one.split())
    return (one[:497] + "...") if len(one) > 500 else one, str(e)[-8000:]


def _count_attempts(job: BatchJob) -> int:
    p = attempts_path(Path(job.out_root), job.recording_name, job.set_name)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except OSError:
        return 0
    return sum(1 for ln in lines if ln.strip() and json.loads(ln).get("batch_id") == job.batch_id)


def run_batch(recordings: Sequence[str | os.PathLike], out_root: str | os.PathLike, *,
              sets: Sequence[ParamSet] | None = None, base: RunParams = RunParams(), address: str | None = None,
              workers: int | None = None, cpus_per_job: float = 1.0, config_path: str | None = None,
              images: bool = True, plots: bool = False, progress: bool = True,
              max_retries: int = 1) -> BatchResult:
    """Run every recording x parameter set as a Ray task, skip finished jobs, write the aggregate.

    Uses the Ray connection of the calling process if there is one (left open); otherwise connects
    to ``address`` or starts a local runtime on 127.0.0.1 (shut down at the end).

    :param sets: parameter sets; None = one set named ``default`` with ``base``.
    :param address: a Ray cluster (``auto``, ``host:6379``, ``ray://host:10001``); None = local.
        Recordings and ``out_root`` must then be at the same paths on every node (shared storage).
    :param workers: jobs run at once on the local runtime; None = CPU cores / ``cpus_per_job``.
    :param cpus_per_job: Ray ``num_cpus`` of each task (its resource hint; also its OpenCV threads).
    :param plots: write each job's report plots too (seconds per job); the aggregate always has its own.
    :param max_retries: further attempts of a failed job (Ray ``max_retries``, exceptions included).
    :raises UsageError: no recordings or sets, bad worker counts, a missing recording, OUTDIR busy.
    """
    t_start = time.perf_counter()
    if not recordings:
        raise UsageError("expected at least one recording, found none")
    if cpus_per_job <= 0:
        raise UsageError(f"--cpus-per-job: expected > 0, found {cpus_per_job}")
    if workers is None:
        workers = max(1, int((os.cpu_count() or 1) // cpus_per_job))
    if workers < 1:
        raise UsageError(f"--workers: expected >= 1, found {workers}")
    missing = [str(r) for r in recordings if not Path(r).exists()]
    if missing:
        raise ReplayError(f"recording {missing[0]} not found; expected an MCAP file or a rosbag2 folder")
    sets = tuple(sets) if sets else (ParamSet(DEFAULT_SET, {}, base),)
    root = Path(out_root).resolve()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(root, e) from None
    lock = _lock(root)
    lock_id = _file_id(root / BOOKKEEPING_DIR / "lock")  # its name is checked while jobs run
    try:
        batch_id = uuid.uuid4().hex
        jobs = plan_jobs(recordings, sets, root, config_path=config_path, images=images, plots=plots,
                         batch_id=batch_id, threads=max(1, int(cpus_per_job)))
        remove_partials(root)
        todo = [j for j in jobs if not is_finished(j.out_dir)]
        skipped = len(jobs) - len(todo)
        failed: list[FailedJob] = []
        interrupted = False
        _write_json(root / "failed.json", {"batch_id": batch_id, "failed": []})
        started_here = False
        if todo:
            started_here = _connect_ray(address, workers=workers, cpus_per_job=cpus_per_job)
        try:
            if todo:
                interrupted = _drive(todo, root, failed, skipped=skipped, total=len(jobs), cpus_per_job=cpus_per_job,
                                     max_retries=max_retries, progress=progress, batch_id=batch_id, lock_id=lock_id,
                                     runtime_ours=started_here)
        finally:
            if started_here:
                import ray

                ray.shutdown()
                # its workers are gone: the folders of the jobs it stopped go too (they hold a full
                # disk's space; measured, a SIGTERM the moment the disk filled left the job's
                # run.rrd.partial, and summary.json then failed for want of space)
                remove_partials(root)
        summary = aggregate(jobs, sets, failed=failed)
        files = write_summary(root, summary)
        finished = sum(1 for j in jobs if is_finished(j.out_dir))
        return BatchResult(root, len(jobs), skipped, finished, failed, time.perf_counter() - t_start, summary,
                           interrupted, files)
    finally:
        lock.close()


def _drive(todo: list[BatchJob], root: Path, failed: list[FailedJob], *, skipped: int, total: int,
           cpus_per_job: float, max_retries: int, progress: bool, batch_id: str,
           lock_id: tuple[int, int] | None = None, runtime_ours: bool = False) -> bool:
    """Submit ``todo``, follow it to the end with a progress bar; True if interrupted (Ctrl-C).

    :param runtime_ours: the Ray runtime was started by this batch and is shut down after it (its
        workers with it): jobs are then stopped by that shutdown, never cancelled (see :func:`_stop`).
    """
    import ray
    from ray.exceptions import RayError
    from tqdm import tqdm

    task = ray.remote(run_job).options(num_cpus=cpus_per_job, max_retries=max_retries, retry_exceptions=True)
    pending = {task.remote(j): j for j in todo}
    bar = tqdm(total=total, initial=skipped, unit="job", desc="batch", disable=not progress, dynamic_ncols=True)
    done_n = 0

    def post() -> None:
        bar.set_postfix_str(f"done {skipped + done_n} running {count_running(root)} failed {len(failed)}",
                            refresh=True)

    post()
    lock_path = root / BOOKKEEPING_DIR / "lock"
    try:
        while pending:
            if lock_id is not None and _file_id(lock_path) != lock_id:  # OUTDIR removed (or its lock): nothing is written where asked
                _stop(pending, runtime_ours=runtime_ours)
                gone = "folder removed" if not root.is_dir() else "its lock file removed"
                raise OutputWriteError(f"cannot write {root}: {gone}; batch stopped, {len(pending)} jobs not finished")
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    outcome = ray.get(ref)
                    if outcome.write_error is not None:  # the output disk failed: every job would
                        _stop(pending, runtime_ours=runtime_ours)
                        raise OutputWriteError(f"job {job.key}: {outcome.write_error}; batch stopped, "
                                               f"{len(pending)} jobs not finished, finished jobs kept")
                    done_n += 1
                except RayError as e:
                    one, full = _error_text(e)
                    failed.append(FailedJob(job.recording, job.recording_name, job.set_name, one,
                                            _count_attempts(job), full))
                    _write_json(root / "failed.json", {"batch_id": batch_id,
                                                       "failed": [f.to_json() for f in failed]})
                bar.update(1)
            post()
    except KeyboardInterrupt:
        _stop(pending, runtime_ours=runtime_ours)
        return True
    finally:
        bar.close()
    return False


def _stop(pending, *, runtime_ours: bool) -> None:
    """Stop the jobs of ``pending`` (object refs) that have not finished.

    On a runtime of our own nothing is cancelled: ``ray.shutdown()`` (in :func:`run_batch`) ends its
    workers anyway, and a ``ray.cancel`` whose task is finishing at that moment kills the driver
    (Ray 2.61: "Check failed: it != submissible_tasks_.end() Tried to complete task that was not
    pending" and a C++ stack dump, exit 1; the task's reply races the cancel, cf. ray-project/ray
    PR #54798 for the same race on retries). Measured: SIGTERM the moment the job's disk is full
    (``scripts/fault_matrix.py --commands batch --faults fullterm``) hit it in 2 of 6 runs.
    On a cluster the jobs must be cancelled (they would run on); finished ones are left out first,
    which narrows that race to a reply in flight during these few calls.
    """
    import ray

    if runtime_ours or not pending:
        return
    _, running = ray.wait(list(pending), num_returns=len(pending), timeout=0)
    for ref in running:
        ray.cancel(ref, force=True)


# -- aggregate -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Metric:
    """One number of a job's report: ``path`` into report.json; ``better`` = higher | lower."""

    key: str
    path: tuple[str, ...]
    label: str
    unit: str
    better: str
    scale: float = 1.0  # shown value = stored value * scale (correct rates as %)

    @property
    def unit_text(self) -> str:
        return f" {self.unit}" if self.unit else ""


def _metrics() -> dict[str, Metric]:
    out: list[Metric] = []
    for m, name in (("rgb", "RGB"), ("thermal", "thermal")):
        out.append(Metric(f"{m}.correct_rate", ("detection", m, "correct_rate"), f"{name} correct rate", "%",
                          "higher", 100.0))
        out.append(Metric(f"{m}.fps", ("detection", m, "fps"), f"{name} detector fps", "fps", "higher"))
    for s, name in (("rgb", "RGB"), ("thermal", "thermal"), ("fused", "fused")):
        for ax in "xyz":
            out.append(Metric(f"{s}.mae_{ax}_mm", ("position_mae_mm", s, ax), f"{name} MAE {ax.upper()}", "mm",
                              "lower"))
    for s, name in (("rgb", "RGB"), ("thermal", "thermal"), ("fused", "fused")):
        for ax in "xyz":
            out.append(Metric(f"{s}.mae_{ax}_pct", ("position_pct", s, ax), f"{name} MAE {ax.upper()} of extent",
                              "%", "lower"))
    return {m.key: m for m in out}


METRICS: dict[str, Metric] = _metrics()
HEADLINE_METRICS = ("rgb.correct_rate", "thermal.correct_rate", "fused.mae_x_mm", "fused.mae_y_mm", "fused.mae_z_mm")


def job_metrics(report: Mapping[str, Any]) -> dict[str, float | None]:
    """Every :data:`METRICS` value of one report.json body (None where absent or not finite)."""
    out: dict[str, float | None] = {}
    for key, m in METRICS.items():
        v: Any = report
        for k in m.path:
            v = v.get(k) if isinstance(v, Mapping) else None
        out[key] = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None
    return out


def _stats(values: list[float]) -> dict[str, Any]:
    """mean, sample std (n - 1; None for n < 2), min, max, n of the non-None values."""
    n = len(values)
    if n == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    mean = math.fsum(values) / n
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else None
    return {"mean": mean, "std": std, "min": min(values), "max": max(values), "n": n}


def aggregate(jobs: Sequence[BatchJob], sets: Sequence[ParamSet], *, failed: Sequence[FailedJob] = ()) -> dict[str, Any]:
    """The ``summary.json`` body from the finished jobs' report.json files on disk.

    ``per_job`` holds each job's metrics exactly as in its report; ``per_set`` the statistics
    across recordings; ``best`` the set with the best mean per metric, compared over the
    recordings every set finished (so no set wins by missing a hard recording).
    """
    recs: list[str] = list(dict.fromkeys(j.recording_name for j in jobs))
    per_job = []
    values: dict[str, dict[str, dict[str, float | None]]] = {s.name: {} for s in sets}
    for j in jobs:
        row: dict[str, Any] = {"recording": j.recording_name, "set": j.set_name, "path": j.recording,
                               "finished": is_finished(j.out_dir)}
        if row["finished"]:
            rep = json.loads((j.out_dir / REPORT_NAME).read_text(encoding="utf-8"))
            row["metrics"] = job_metrics(rep)
            row["frames"] = rep.get("frames")
            row["wall_s"] = rep.get("wall_s")
            row["check_passed"] = (rep.get("check") or {}).get("passed")
            values[j.set_name][j.recording_name] = row["metrics"]
        per_job.append(row)
    per_set: dict[str, dict[str, Any]] = {}
    for s in sets:
        per_set[s.name] = {k: _stats([v[k] for v in values[s.name].values() if v[k] is not None]) for k in METRICS}
    best: dict[str, Any] = {}
    for k, m in METRICS.items():
        common = [r for r in recs if all(values[s.name].get(r, {}).get(k) is not None for s in sets)]
        if not common:
            best[k] = None
            continue
        means = [(math.fsum(values[s.name][r][k] for r in common) / len(common), i, s.name) for i, s in enumerate(sets)]
        pick = (max(means, key=lambda t: (t[0], -t[1])) if m.better == "higher" else min(means, key=lambda t: (t[0], t[1])))
        tied = [name for mean, _, name in means if mean == pick[0]]
        best[k] = {"set": pick[2], "mean": pick[0], "recordings": len(common), "better": m.better, "tied": tied}
    return {
        "version": 1,
        "recordings": recs,
        "sets": [{"name": s.name, "overrides": dict(s.overrides)} for s in sets],
        "jobs": {"total": len(jobs), "finished": sum(r["finished"] for r in per_job), "failed": len(failed)},
        "metrics": {k: {"label": m.label, "unit": m.unit, "better": m.better, "report_path": ".".join(m.path)}
                    for k, m in METRICS.items()},
        "per_job": per_job,
        "per_set": per_set,
        "best": best,
        "failed": [f.to_json() | {"detail": f.detail[:2000]} for f in failed],
        "notes": "std is the sample standard deviation across recordings (n-1); correct rates are fractions "
                 "(0..1); 'best' compares means over the recordings every set finished ('tied' lists equal means).",
    }


def _write_bytes(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)  # OutputWriteError naming the path and the cause; nothing half written


def _write_json(path: Path, obj: Any) -> None:
    _write_bytes(path, json.dumps(obj, indent=2).encode())


def _fmt(v: float | None, m: Metric) -> str:
    if v is None:
        return "-"
    v = v * m.scale
    return f"{v:.1f}" if m.unit in ("%", "fps") else f"{v:.0f}"


def _pm(st: Mapping[str, Any], m: Metric) -> str:
    if st["n"] == 0:
        return "-"
    s = _fmt(st["mean"], m)
    if st["std"] is not None:
        s += f" ± {_fmt(st['std'], m)}"
    return s


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """``summary.md``: the paper's tables per recording and set, then across recordings, then the best."""
    sets = [s["name"] for s in summary["sets"]]
    J = summary["jobs"]
    L = ["# uav-replay batch summary", "",
         f"{len(summary['recordings'])} recordings x {len(sets)} parameter sets = {J['total']} jobs: "
         f"{J['finished']} finished, {J['failed']} failed.", ""]
    L += ["## Parameter sets", "", "| set | overrides |", "|---|---|"]
    for s in summary["sets"]:
        ov = ", ".join(f"{k}={json.dumps(v)}" for k, v in s["overrides"].items()) or "(base parameters)"
        L.append(f"| {s['name']} | {ov} |")
    det = ["rgb.correct_rate", "rgb.fps", "thermal.correct_rate", "thermal.fps"]
    mae = [f"{s}.mae_{a}_mm" for s in ("rgb", "thermal", "fused") for a in "xyz"]
    for title, keys in (("Detection (paper Table III): correct rate %, detector fps", det),
                        ("Position MAE, mm (paper Table IV), world axes", mae)):
        L += ["", f"## {title}", "", "| recording | set | " + " | ".join(METRICS[k].label for k in keys) + " |",
              "|---|---|" + "---:|" * len(keys)]
        for row in summary["per_job"]:
            if not row["finished"]:
                cells = ["failed" if any(f["recording_name"] == row["recording"] and f["set"] == row["set"]
                                         for f in summary["failed"]) else "not finished"] + [""] * (len(keys) - 1)
            else:
                cells = [_fmt(row["metrics"][k], METRICS[k]) for k in keys]
            L.append(f"| {row['recording']} | {row['set']} | " + " | ".join(cells) + " |")
        L += ["", "Across recordings (mean ± sample std):", "",
              "| set | n | " + " | ".join(METRICS[k].label for k in keys) + " |", "|---|---:|" + "---:|" * len(keys)]
        for s in sets:
            st = summary["per_set"][s]
            n = max(st[k]["n"] for k in keys)
            L.append(f"| {s} | {n} | " + " | ".join(_pm(st[k], METRICS[k]) for k in keys) + " |")
    L += ["", "## Best setting per metric", "",
          "Compared on the mean over the recordings that every set finished.", "",
          "| metric | better | best set | mean | recordings |", "|---|---|---|---:|---:|"]
    for k, b in summary["best"].items():
        if b is None or k.endswith("_pct"):
            continue
        m = METRICS[k]
        name = b["set"] if len(b["tied"]) < 2 else "tie: " + ", ".join(b["tied"])
        L.append(f"| {m.label} ({m.unit}) | {m.better} | {name} | {_fmt(b['mean'], m)} | {b['recordings']} |")
    if summary["failed"]:
        L += ["", "## Failed jobs", "", "| recording | set | attempts | error |", "|---|---|---:|---|"]
        for f in summary["failed"]:
            L.append(f"| {f['recording_name']} | {f['set']} | {f['attempts']} | {f['error'].replace('|', '/')} |")
    L += ["", "std is the sample standard deviation across recordings (n - 1); '-' = not measured (camera not "
          "processed, or no VICON). Per-job reports: `<recording>/<set>/report.md`.", ""]
    return "\n".join(L)


def _bars(ax, sets: list[str], groups: list[tuple[str, str]], summary: Mapping[str, Any], m_scale: float) -> None:
    """Grouped bars (one group per set, one bar per metric) of the mean, std error bars, recording dots."""
    groups = [g for g in groups if any(summary["per_set"][s][g[0]]["n"] for s in sets)]  # drop unmeasured
    width = 0.8 / max(1, len(groups))
    for gi, (key, label) in enumerate(groups):
        xs, means, stds = [], [], []
        for si, s in enumerate(sets):
            st = summary["per_set"][s][key]
            x = si - 0.4 + width * (gi + 0.5)
            xs.append(x)
            means.append((st["mean"] or 0.0) * m_scale)
            stds.append((st["std"] or 0.0) * m_scale)
            pts = [r["metrics"][key] * m_scale for r in summary["per_job"]
                   if r["set"] == s and r["finished"] and r["metrics"][key] is not None]
            ax.plot([x] * len(pts), pts, "k.", ms=4, zorder=3)
        ax.bar(xs, means, width * 0.9, yerr=stds, capsize=3, label=label, zorder=2)
    ax.set_xticks(range(len(sets)), sets, rotation=20 if len(sets) > 3 else 0)
    ax.grid(axis="y", alpha=0.3, zorder=0)


def _legend(ax) -> None:
    """A legend when there are bars: with no finished job there are none, and matplotlib would warn
    on stderr ("No artists with labels found") under the batch's one line."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)


def write_plots(out_root: Path, summary: Mapping[str, Any]) -> list[Path]:
    """``summary_detection.png`` (correct rate, fps) and ``summary_mae.png`` (MAE per axis) per set."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    sets = [s["name"] for s in summary["sets"]]
    out = []
    fig = Figure(figsize=(10, 3.6), dpi=90)
    FigureCanvasAgg(fig)
    a1, a2 = fig.subplots(1, 2)
    _bars(a1, sets, [("rgb.correct_rate", "RGB"), ("thermal.correct_rate", "thermal")], summary, 100.0)
    a1.set_ylabel("correct rate (%)")
    a1.set_title("detection correct rate (mean ± std, dots = recordings)")
    _legend(a1)
    _bars(a2, sets, [("rgb.fps", "RGB"), ("thermal.fps", "thermal")], summary, 1.0)
    a2.set_ylabel("detector fps")
    a2.set_title("detector throughput")
    fig.tight_layout()
    p = out_root / "summary_detection.png"
    atomic_save(p, fig.savefig)
    out.append(p)
    fig = Figure(figsize=(12, 3.6), dpi=90)
    FigureCanvasAgg(fig)
    for ax, a in zip(fig.subplots(1, 3), "xyz"):
        _bars(ax, sets, [(f"{s}.mae_{a}_mm", s) for s in ("rgb", "thermal", "fused")], summary, 1.0)
        ax.set_title(f"position MAE {a.upper()} (mm)")
    _legend(fig.axes[0])
    fig.tight_layout()
    p = out_root / "summary_mae.png"
    atomic_save(p, fig.savefig)
    out.append(p)
    return out


def write_summary(out_root: Path, summary: Mapping[str, Any], *, plots: bool = True) -> dict[str, Path]:
    """Write ``summary.json``, ``summary.md`` (and the PNG plots) into ``out_root``, each atomically."""
    files = {"json": out_root / "summary.json", "md": out_root / "summary.md"}
    _write_json(files["json"], summary)
    _write_bytes(files["md"], summary_markdown(summary).encode())
    if plots:
        for p in write_plots(out_root, summary):
            files[p.stem] = p
    return files
