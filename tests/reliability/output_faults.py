"""Provoke faults on the output side of every writing command, for real (issue #20).

Each fault is made the way a machine makes it, never mocked:

- ``full``: the output folder is a 1 MB tmpfs (root only: ``mount -t tmpfs``); the command fills it.
- ``fsize``: the child runs under ``RLIMIT_FSIZE`` = 1 MB (any user): its writes past that fail
  with EFBIG, the same path as a full disk in the code (a write that the kernel refuses).
- ``readonly``: the output folder refuses writes: a read-only tmpfs as root, ``chmod 555`` otherwise.
- ``removed``: the output folder is removed while the command writes into it.
- ``sigterm`` / ``sigkill``: the signal arrives while the command writes.
- ``fullterm``: ``full``, and SIGTERM the moment the file system is full (the Rerun sink is then
  blocked on its failed write).
- ``busy``: this process holds the output's lock (``OUT.partial``) through
  :class:`uav_replay.outputs.PartialLock`, as a second ``uav-replay`` writing it would.

"While it writes" is when the command's first output file appears, plus ``TRIGGER_DELAY_S``.
:func:`provoke` returns the exit code, the stderr lines, the seconds from the fault to the exit
(the fault's moment: the disk filling up, the size limit reached, the removal, the signal; the
command's start for a condition present from the start) and what is left on disk.
"""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from tests.reliability.corpus import write_base

COMMANDS = ("simulate", "run", "frame", "recover", "train", "batch", "demo")
FAULTS = ("full", "fsize", "readonly", "removed", "sigterm", "sigkill", "busy", "fullterm")
FSIZE_LIMIT_BYTES = 1 << 20
# commands whose whole output fits in 1 MB: (file system size, file size limit) in bytes
SMALL_OUTPUT = {"frame": (96 * 1024, 16 * 1024)}
TRIGGER_DELAY_S = 0.5
# recover's mid-run faults need a recover that lasts: the 4 s input (2.6 MB) is recovered in 0.2 s,
# before any fault lands; a 120 s one (75 MB, 46,803 messages, made in ~6 s) takes 2.2-2.4 s here
RECOVER_LONG_S = 120.0
RAY_FIRST_START = "Generated new authentication token"  # Ray's C++ log, once per HOME
LIMIT_S = 120.0  # a command still running after this is a hang (killed, reported as such)


def can_mount() -> bool:
    """True where this process may mount a tmpfs (root, and a kernel that lets it)."""
    if os.geteuid() != 0:
        return False
    probe = Path(f"/tmp/.uav-replay-mount-probe-{os.getpid()}")
    probe.mkdir(exist_ok=True)
    try:
        ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)],
                            capture_output=True).returncode == 0
        if ok:
            subprocess.run(["umount", str(probe)], capture_output=True)
        return ok
    finally:
        probe.rmdir()


def skip_reason(fault: str) -> str | None:
    """Why ``fault`` cannot be provoked here, or None."""
    if fault in ("full", "fullterm") and not can_mount():
        return ("a full file system needs a tmpfs mount, which needs root here; the same code path "
                "(a write the kernel refuses) runs without root in the 'fsize' case (RLIMIT_FSIZE, EFBIG)")
    return None


@dataclass
class FaultOutcome:
    command: str
    fault: str
    exit_code: int
    stdout: str
    stderr: str
    fault_to_exit_s: float | None  # None: the command ended before the fault could be made
    left: list[str] = field(default_factory=list)  # paths under the output folder after the exit
    input_untouched: bool = True
    fault_from_start: bool = False  # the condition held from the command's start

    @property
    def traceback(self) -> bool:
        return "Traceback" in self.stderr or "Traceback" in self.stdout

    @property
    def error_lines(self) -> list[str]:
        """stderr's lines, less Ray's own on its first start under a HOME (README "Output faults")."""
        return [ln for ln in self.stderr.splitlines() if ln.strip() and RAY_FIRST_START not in ln]

    @property
    def message(self) -> str:
        """The command's last line on stderr; for ``run``'s interrupt, its summary's first line (stdout)."""
        lines = self.error_lines
        if lines:
            return lines[-1]
        return next((ln for ln in self.stdout.splitlines() if ln.startswith("interrupted")), "")


@dataclass(frozen=True)
class Inputs:
    recording: Path  # a short write_base recording (thermal 160x128, 30 Hz)
    home: Path
    sim_recording: Path | None = None  # a simulated one (train needs its truth for labels)
    long_recording: Path | None = None  # a RECOVER_LONG_S write_base one: recover's mid-run faults


def make_inputs(root: Path, *, duration_s: float = 4.0, train: bool = False, recover: bool = False) -> Inputs:
    """The input recordings, made once; ``train``: also a 1 s simulated recording (slow: ~10 s);
    ``recover``: also the long recording of recover's mid-run faults (~6 s, 75 MB)."""
    root.mkdir(parents=True, exist_ok=True)
    rec = write_base(root / "in.mcap", duration_s=duration_s, chunk_size=64 * 1024)
    home = root / "home"
    home.mkdir(exist_ok=True)
    # matplotlib says "generated new fontManager" on its first use under a HOME: not a command's line
    subprocess.run([sys.executable, "-c", "import matplotlib.pyplot"], env=command_env(Inputs(rec, home)), check=True,
                   capture_output=True)
    sim = None
    if train:
        from uav_replay.app.simulate import load_scenario, simulate_to_file

        sim = root / "sim.mcap"
        if not sim.exists():
            simulate_to_file(sim, load_scenario("default", None), seed=3, duration_s=1.0)
    long = None
    if recover:
        long = root / "long.mcap"
        if not long.exists():
            write_base(long, duration_s=RECOVER_LONG_S, chunk_size=1 << 20)
    return Inputs(rec, home, sim, long)


def _source(command: str, inp: Inputs, *, paced: bool) -> Path:
    """The recording ``command`` reads (and that must be left untouched)."""
    if command == "train" and inp.sim_recording is not None:
        return inp.sim_recording
    if command == "recover" and paced and inp.long_recording is not None:
        return inp.long_recording
    return inp.recording


def _args(command: str, inp: Inputs, out: Path, *, paced: bool) -> tuple[list[str], Path]:
    """CLI arguments writing under ``out``, and the file whose appearance means "writing now"."""
    rec = str(_source(command, inp, paced=paced))
    if command == "simulate":
        return ["simulate", "-o", str(out / "sim.mcap"), "--duration", "1", "--no-progress"], out / "sim.mcap.partial"
    if command == "run":
        extra = ["--rate", "1"] if paced else []
        return (["run", rec, "-o", str(out / "run.rrd"), "--cameras", "thermal", "--no-progress", *extra],
                out / "run.rrd.partial")
    if command == "frame":
        return (["frame", rec, "--index", "60", "--stream", "thermal", "--cameras", "thermal", "-o",
                 str(out / "frame")], out / "frame" / "frame.rrd.partial")
    if command == "recover":
        return ["recover", rec, "-o", str(out / "rec.mcap")], out / "rec.mcap.partial"
    if command == "train":
        return (["train", rec, "--steps", "3", "--batch", "1", "--every-n", "10", "-o", str(out / "w.pt")],
                out / "w.pt.partial")
    if command == "batch":
        return (["batch", rec, "-o", str(out / "batch"), "--cameras", "thermal", "--workers", "1", "--no-progress"],
                out / "batch" / ".batch" / "lock")
    if command == "demo":
        return ["demo", "--dir", str(out / "demo"), "--duration", "1", "--no-progress"], out / "demo" / "demo.mcap.partial"
    raise ValueError(f"unknown command {command!r}")


def command_env(inp: Inputs) -> dict[str, str]:
    env = dict(os.environ)
    env["HOME"] = str(inp.home)
    env["MPLCONFIGDIR"] = str(inp.home / "mpl")
    env["MPLBACKEND"] = "Agg"
    env["PYTHONUNBUFFERED"] = "1"
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _mount(dir_: Path, *, readonly: bool = False, size: str = "1m") -> None:
    opts = f"size={size}" + (",ro" if readonly else "")
    subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(dir_)], check=True, capture_output=True)


def _umount(dir_: Path) -> None:
    subprocess.run(["umount", "-l", str(dir_)], capture_output=True)


def _free(dir_: Path) -> int:
    st = os.statvfs(dir_)
    return st.f_bavail * st.f_frsize


def _size(p: Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return 0


def _largest(dir_: Path) -> int:
    best = 0
    for p in dir_.rglob("*"):
        try:
            if p.is_file():
                best = max(best, p.stat().st_size)
        except OSError:
            pass
    return best


def run_command(command: str, inp: Inputs, out: Path) -> subprocess.CompletedProcess:
    """``command`` writing under ``out`` with no fault (unpaced), to its end."""
    args, _ = _args(command, inp, out, paced=False)
    return subprocess.run([sys.executable, "-m", "uav_replay.cli.main", *args], capture_output=True, text=True,
                          env=command_env(inp), timeout=LIMIT_S)


def _output_folder(command: str, marker: Path, out: Path) -> Path:
    """The folder the command writes into (what ``removed`` removes)."""
    if command == "batch":
        return marker.parent.parent  # OUTDIR (the marker is OUTDIR/.batch/lock)
    return marker.parent if command in ("frame", "demo") else out


def _fsize_limit(limit: int):
    """A ``preexec_fn`` that puts the child under ``RLIMIT_FSIZE`` = ``limit`` bytes."""
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def _writing(marker: Path, command: str) -> bool:
    """The command is writing: its first output exists (and, for a stream file, has grown)."""
    try:
        size = marker.stat().st_size
    except OSError:
        return False
    return size > 0 or command in ("frame", "train", "batch")  # their marker is a lock: empty while they work


def provoke(command: str, fault: str, inp: Inputs, work: Path, *, limit_s: float = LIMIT_S) -> FaultOutcome:
    """Run ``command`` with ``fault`` made for real under ``work`` (created, emptied first)."""
    from uav_replay.outputs import PartialLock

    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    out = work / "out"
    out.mkdir()
    mounted = False
    lock = None
    paced = fault in ("removed", "sigterm", "sigkill")
    args, marker = _args(command, inp, out, paced=paced)
    source = _source(command, inp, paced=paced)
    before = _digest(source)
    preexec = None
    from_start = fault in ("readonly", "busy")
    fs_bytes, limit = SMALL_OUTPUT.get(command, (1 << 20, FSIZE_LIMIT_BYTES))
    if fault in ("full", "fullterm"):
        _mount(out, size=f"{fs_bytes // 1024}k")
        mounted = True
    elif fault == "readonly":
        if os.geteuid() == 0:
            _mount(out, readonly=True)
            mounted = True
        else:
            out.chmod(0o555)
    elif fault == "fsize":
        preexec = _fsize_limit(limit)
    elif fault == "busy":
        if command == "batch":  # its lock is OUTDIR/.batch/lock
            import fcntl

            marker.parent.mkdir(parents=True)
            lock = open(marker, "a+")
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:
            lock = PartialLock(marker.with_name(marker.name[:-len(".partial")]))
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "uav_replay.cli.main", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=command_env(inp), preexec_fn=preexec)
    fault_t: list[float] = []

    def watch() -> None:
        seen = None
        scanned = 0.0
        while proc.poll() is None:
            now = time.monotonic()
            if fault in ("full", "fullterm") and not fault_t and _free(out) < 64 * 1024:
                fault_t.append(now)
                if fault == "fullterm":
                    proc.send_signal(signal.SIGTERM)
            elif fault == "fsize" and not fault_t and _size(marker) >= limit - min(64 * 1024, limit // 4):
                fault_t.append(now)  # the stream file at the limit (polled every 2 ms: it is removed at once)
            elif fault == "fsize" and not fault_t and now - scanned > 0.05:
                scanned = now
                if _largest(out) >= limit - min(64 * 1024, limit // 4):
                    fault_t.append(now)
            elif paced and not fault_t:
                if seen is None and _writing(marker, command):
                    seen = now
                if seen is not None and now - seen >= TRIGGER_DELAY_S:
                    fault_t.append(time.monotonic())
                    if fault == "removed":
                        shutil.rmtree(_output_folder(command, marker, out), ignore_errors=True)
                    elif fault == "sigterm":
                        proc.send_signal(signal.SIGTERM)
                    else:
                        proc.kill()
            time.sleep(0.002)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        stdout, stderr = proc.communicate(timeout=limit_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
        stderr += f"\nHANG: still running after {limit_s:.0f} s, killed"
    t_end = time.monotonic()
    watcher.join(1)
    if isinstance(lock, PartialLock):
        lock.release()
    elif lock is not None:
        lock.close()
    if not fault_t and (from_start or fault in ("full", "fsize", "fullterm")):
        fault_t.append(t0)  # present from the start (or the size limit/full disk met at once)
        from_start = True
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()) if out.exists() else []
    if mounted:
        _umount(out)
    elif fault == "readonly":
        out.chmod(0o755)
    return FaultOutcome(command, fault, proc.returncode, stdout, stderr,
                        None if not fault_t else round(t_end - fault_t[0], 2), left,
                        _digest(source) == before, from_start)
