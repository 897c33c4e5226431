"""Output files that are either complete under their final name or clearly not there (issue #20).

Every command that writes goes through here:

- :class:`PartialLock` writes ``OUT.partial`` under an exclusive ``flock`` and renames it to
  ``OUT`` only when complete. A second process asking for the same output gets
  :class:`~uav_replay.errors.OutputBusyError` at once instead of writing into the same
  ``.partial``. The lock dies with its process, so a ``.partial`` left by a SIGKILL is taken over
  (truncated) by the next run, never mistaken for a live writer.
- :func:`write_error` turns an ``OSError`` of a write into one line naming the path and the cause
  (``no space left on /mnt/x (12 kB free)``, ``permission denied``, ``folder removed``).
- :class:`GuardedFile` wraps a file a library writes into (the MCAP writer): a failing write
  raises that error, and a ``.partial`` whose name vanished (its folder removed: the kernel keeps
  writing into the unlinked inode without an error) is noticed within ``check_every_s``.
- :func:`why_stalled` explains a writer that stopped without an error we can see (the Rerun SDK's
  file sink logs its errors in its own thread, rerun-sdk 0.41): the file's name, the process's
  file size limit, the free space, then a probe write in the same folder, which returns the
  kernel's own errno.
- :func:`hard_exit` is the last resort of a process whose main thread is stuck in a native call
  that will never return (a send into a dead sink): one line, then ``os._exit``. It is
  process-wide by nature; :func:`set_exit_prefix` lets the CLI name its command in that line.
"""

from __future__ import annotations

import errno
import fcntl
import os
import resource
import sys
import time
import weakref
from pathlib import Path
from typing import Any

from uav_replay.errors import OutputBusyError, OutputWriteError, UsageError

PARTIAL_SUFFIX = ".partial"
LOW_SPACE_BYTES = 1 << 20  # a file system with less than this free is taken as full (ext4 reserves blocks)
PROBE_BYTES = 256 * 1024  # a probe write this large meets ENOSPC on a full file system

_CAUSES = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (the process's file size limit, ulimit -f)",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
    errno.EROFS: "read-only file system",
    errno.ENOENT: "folder removed",
    errno.ENOTDIR: "a file where a folder should be",
    errno.EIO: "input/output error (the device failed)",
}
_exit_prefix = ["uav-replay: "]
_open_locks: "weakref.WeakSet[PartialLock]" = weakref.WeakSet()  # for hard_exit's words on what is left


def partial_path(path: str | os.PathLike) -> Path:
    """``OUT`` -> ``OUT.partial`` (same folder, so the final rename is atomic)."""
    p = Path(path)
    return p.with_name(p.name + PARTIAL_SUFFIX)


def mount_point(path: str | os.PathLike) -> Path:
    """The mount point holding ``path`` (or its nearest existing parent)."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    while not os.path.ismount(p) and p != p.parent:
        p = p.parent
    return p


def free_bytes(path: str | os.PathLike) -> int | None:
    """Bytes an unprivileged writer may still use on the file system of ``path``; None if unknown."""
    try:
        st = os.statvfs(mount_point(path))
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def _size_text(n: int | None) -> str:
    if n is None:
        return "unknown"
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def cause_text(e: OSError, path: str | os.PathLike) -> str:
    """The cause of a failed write, for a user: ``no space left on /mnt/out (12.0 kB free)``."""
    code = e.errno
    if code in (errno.ENOSPC, errno.EDQUOT):
        return f"{_CAUSES[code].replace('device', str(mount_point(path)))} ({_size_text(free_bytes(path))} free)"
    if code == errno.ENOENT and not Path(path).parent.is_dir():
        return "folder missing or removed"
    if code == errno.ENOENT:
        return "file removed while it was written"
    return _CAUSES.get(code, e.strerror or str(e))


def write_error(path: str | os.PathLike, e: OSError, *, left: str = "") -> OutputWriteError:
    """``cannot write PATH: CAUSE[; LEFT]`` as the typed error (exit code in README)."""
    return OutputWriteError(f"cannot write {path}: {cause_text(e, path)}" + (f"; {left}" if left else ""))


def file_id(path: str | os.PathLike) -> tuple[int, int] | None:
    """(device, inode) of ``path``; None when nothing is there."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def gone_cause(path: Path, ident: tuple[int, int]) -> str | None:
    """Why ``path`` is no longer the file ``ident`` we are writing, or None while it still is."""
    now = file_id(path)
    if now == ident:
        return None
    if now is None:
        return "folder removed" if not path.parent.is_dir() else "file removed while it was written"
    return "replaced by another process while it was written"


def why_stalled(path: str | os.PathLike, ident: tuple[int, int] | None = None) -> str | None:
    """The reason a writer of ``path`` stopped making progress, or None when no fault is visible.

    Checked in order: the name still points at our file; the size against ``RLIMIT_FSIZE``; the
    free space; a probe write of :data:`PROBE_BYTES` next to the file (its errno is the cause).
    """
    p = Path(path)
    if ident is not None:
        gone = gone_cause(p, ident)
        if gone is not None:
            return gone
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    try:
        size = p.stat().st_size
    except OSError:
        size = 0
    if soft != resource.RLIM_INFINITY and size >= soft - PROBE_BYTES:
        return f"{_CAUSES[errno.EFBIG]} of {_size_text(soft)} reached"
    free = free_bytes(p)
    if free is not None and free < LOW_SPACE_BYTES:
        return f"no space left on {mount_point(p)} ({_size_text(free)} free)"
    probe = p.with_name(f".{p.name}.{os.getpid()}.probe")
    try:
        with open(probe, "wb") as f:
            f.write(b"\0" * PROBE_BYTES)
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        return cause_text(e, p)
    finally:
        try:
            probe.unlink()
        except OSError:
            pass
    return None


def check_writable(path: str | os.PathLike) -> None:
    """Fail before any work when ``path`` cannot be written (earlier outputs stay untouched);
    creates nothing (a probe file in the nearest existing folder is removed at once).

    :raises UsageError: a file where a folder should be (the path given is wrong).
    :raises OutputWriteError: a folder that refuses a probe file, or a full file system.
    """
    path = Path(path)
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"cannot write {path}: expected a folder at {parent}, found a file")
    probe = parent / f".{path.name}.{os.getpid()}.probe"
    try:
        with open(probe, "wb") as f:
            f.write(b"x")
        probe.unlink()
    except OSError as e:
        _unlink_quietly(probe)
        raise write_error(path, e) from None
    free = free_bytes(parent)
    if free is not None and free < LOW_SPACE_BYTES:
        raise OutputWriteError(f"cannot write {path}: no space left on {mount_point(parent)} "
                               f"({_size_text(free)} free)")


class PartialLock:
    """``OUT.partial``, opened and exclusively locked; :meth:`commit` renames it to ``OUT``.

    The file is opened without truncating, locked, checked to still be the file under that name
    (a writer that just renamed it away must not be truncated), then emptied.

    :raises OutputBusyError: another process holds the lock.
    :raises OutputWriteError: the folder does not take the file.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.partial = partial_path(self.path)
        try:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise write_error(self.partial.parent, e) from None
        for _ in range(3):
            try:
                fd = os.open(self.partial, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as e:
                raise write_error(self.partial, e) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise OutputBusyError(f"cannot write {self.path}: another process is writing it "
                                      f"({self.partial} is locked); expected one writer per output") from None
            st = os.fstat(fd)
            if file_id(self.partial) == (st.st_dev, st.st_ino):
                break
            os.close(fd)  # renamed away between our open and our lock: take the new name
        else:  # pragma: no cover - three renames in a row under our feet
            raise OutputBusyError(f"cannot write {self.path}: {self.partial} keeps changing under another writer")
        os.ftruncate(fd, 0)
        self.fd: int | None = fd
        self.ident = (st.st_dev, st.st_ino)
        _open_locks.add(self)

    def open(self) -> "GuardedFile":
        """A binary file object on the locked ``.partial`` (writes raise :class:`OutputWriteError`)."""
        if self.fd is None:
            raise ValueError("the lock was released")
        return GuardedFile(os.fdopen(os.dup(self.fd), "wb", closefd=True), self.partial, self.ident)

    def gone(self) -> str | None:
        """Why the ``.partial`` is no longer ours (folder removed...), or None."""
        return gone_cause(self.partial, self.ident)

    def commit(self) -> Path:
        """Rename ``OUT.partial`` to ``OUT`` (after the writer closed it) and release the lock."""
        try:
            gone = self.gone()
            if gone is not None:
                raise OutputWriteError(f"cannot write {self.path}: {gone}; nothing kept")
            try:
                os.replace(self.partial, self.path)
            except OSError as e:
                raise write_error(self.path, e, left=self.left()) from None
        finally:
            self.release()
        return self.path

    def left(self) -> str:
        """What a failed write leaves: the words for the end of its one line."""
        return f"{self.partial} removed" if self.partial.exists() else "nothing left"

    def discard(self) -> str:
        """Remove the ``.partial`` if it is still ours, release the lock; returns :meth:`left`'s words."""
        try:
            if self.gone() is None:
                self.partial.unlink(missing_ok=True)
                return f"{self.partial} removed"
            return "nothing left"
        finally:
            self.release()

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "PartialLock":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.release()


class GuardedFile:
    """A binary file whose failing writes raise :class:`OutputWriteError` naming ``path`` and the
    cause, and which notices (every ``check_every_s``) when ``path`` stopped being this file."""

    def __init__(self, f: Any, path: Path, ident: tuple[int, int], *, check_every_s: float = 0.5) -> None:
        self._f = f
        self.path = path
        self.ident = ident
        self.check_every_s = check_every_s
        self._checked = time.monotonic()

    def write(self, data: bytes | memoryview) -> int:
        try:
            n = self._f.write(data)
        except OSError as e:
            raise write_error(self.path, e) from None
        self.check()
        return n

    def check(self) -> None:
        """Raise when ``path`` is no longer this file (at most one ``stat`` per ``check_every_s``);
        a writer that buffers (MCAP chunks) calls it between its writes too."""
        now = time.monotonic()
        if now - self._checked >= self.check_every_s:
            self._checked = now
            gone = gone_cause(self.path, self.ident)
            if gone is not None:
                raise OutputWriteError(f"cannot write {self.path}: {gone}")

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as e:
            raise write_error(self.path, e) from None

    def sync(self) -> None:
        """Flush and ``fsync`` (a file system that is full shows it here at the latest)."""
        self.flush()
        try:
            os.fsync(self._f.fileno())
        except OSError as e:
            raise write_error(self.path, e) from None

    def close(self) -> None:
        try:
            self._f.close()
        except OSError as e:
            raise write_error(self.path, e) from None

    def __enter__(self) -> "GuardedFile":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # the error being raised is the one to report
            try:
                self._f.close()
            except OSError:
                pass

    def __getattr__(self, name: str) -> Any:  # tell, seek, fileno, closed: the file's own
        return getattr(self._f, name)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through ``path.partial`` + rename; on failure nothing is left.

    :raises OutputWriteError: the write, the sync or the rename failed (the message says why).
    """
    path = Path(path)
    tmp = partial_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        _unlink_quietly(tmp)
        raise write_error(path, e) from None
    return path


def atomic_save(path: str | os.PathLike, save: Any) -> Path:
    """``save(tmp_path)`` (a library's own writer: matplotlib, torch, cv2), then rename to ``path``.

    A writer that reports failure without an ``OSError`` (``cv2.imwrite`` returns False, torch
    raises ``RuntimeError``) is explained by :func:`why_stalled` on the temporary file.

    :raises OutputWriteError: the file could not be written; nothing is left under either name.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.stem}{PARTIAL_SUFFIX}{path.suffix}")  # keeps the suffix libraries read
    try:
        ok = save(tmp)
        if ok is False:
            raise OSError(errno.EIO, "the writer reported a failure")
        os.replace(tmp, path)
    except OSError as e:
        cause = why_stalled(tmp) if e.errno == errno.EIO else None
        _unlink_quietly(tmp)
        if cause is not None:
            raise OutputWriteError(f"cannot write {path}: {cause}") from None
        raise write_error(path, e) from None
    except RuntimeError as e:  # torch.save: "PytorchStreamWriter failed writing file ..."
        cause = why_stalled(tmp) or " ".join(str(e).split())[:200]
        _unlink_quietly(tmp)
        raise OutputWriteError(f"cannot write {path}: {cause}") from None
    return path


def _unlink_quietly(p: Path) -> None:
    try:
        p.unlink(missing_ok=True)
    except OSError:
        pass


def open_partials() -> list[Path]:
    """The ``.partial`` files this process is writing now (what a hard exit leaves behind)."""
    return sorted(lk.partial for lk in list(_open_locks) if lk.fd is not None and lk.partial.exists())


def set_exit_prefix(prefix: str) -> None:
    """The words :func:`hard_exit` puts before its message (the CLI: ``uav-replay run: error: ``)."""
    _exit_prefix[0] = prefix


def hard_exit(message: str, code: int) -> None:
    """Print one line and end the process now (``os._exit``: no atexit hooks, no finalizers).

    Only for a process whose main thread cannot return: rerun-sdk 0.41 blocks forever in a send,
    a flush without a timeout, a disconnect and the drop of a recording whose file sink failed.
    """
    try:
        sys.stdout.flush()
    except Exception:  # noqa: BLE001 - the line below must still go out
        pass
    os.write(2, (_exit_prefix[0] + message + "\n").encode(errors="replace"))
    os._exit(code)
