"""``uav_replay.outputs``: the lock, the guarded file, atomic writes and the words for a cause."""

from __future__ import annotations

import errno
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from uav_replay.errors import OutputBusyError, OutputWriteError, UsageError
from uav_replay.outputs import (PartialLock, atomic_save, atomic_write_bytes, cause_text, check_writable,
                                gone_cause, partial_path, why_stalled)


def test_a_second_lock_on_the_same_output_is_refused_and_the_first_commits(tmp_path) -> None:
    out = tmp_path / "sub" / "x.bin"
    first = PartialLock(out)  # creates the folder
    with pytest.raises(OutputBusyError, match="another process is writing it"):
        PartialLock(out)
    with first.open() as f:
        f.write(b"data")
    assert first.commit() == out and out.read_bytes() == b"data" and not partial_path(out).exists()
    PartialLock(out).discard()  # free again once committed
    assert out.read_bytes() == b"data"


def test_a_lock_left_by_a_dead_process_is_taken_over(tmp_path) -> None:
    out = tmp_path / "x.bin"
    code = (f"from uav_replay.outputs import PartialLock; lk = PartialLock({str(out)!r}); "
            f"f = lk.open(); f.write(b'half'); f.flush(); import os; os._exit(0)")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "PYTHONPATH": str(Path.cwd())})
    assert partial_path(out).read_bytes() == b"half"  # what a killed writer leaves
    lk = PartialLock(out)  # not refused: the lock died with its process
    assert partial_path(out).read_bytes() == b""  # and the stale bytes are gone
    assert lk.discard().endswith("removed") and not partial_path(out).exists()


def test_a_removed_folder_is_noticed_by_the_guarded_file(tmp_path) -> None:
    lk = PartialLock(tmp_path / "d" / "x.bin")
    f = lk.open()
    f.check_every_s = 0.0
    f.write(b"a")
    shutil.rmtree(tmp_path / "d")
    assert gone_cause(lk.partial, lk.ident) == "folder removed"
    with pytest.raises(OutputWriteError, match="folder removed"):
        f.write(b"b")
    assert lk.discard() == "nothing left"


def test_a_write_past_the_file_size_limit_names_the_cause(tmp_path) -> None:
    code = ("import resource, signal; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (65536, 65536)); "
            "from uav_replay.outputs import atomic_write_bytes\n"
            "try:\n"
            f"    atomic_write_bytes({str(tmp_path / 'big.bin')!r}, bytes(200000))\n"
            "except Exception as e:\n"
            "    print(type(e).__name__, e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(Path.cwd())})
    assert out.stdout.startswith("OutputWriteError cannot write"), out.stdout + out.stderr
    assert "file too large" in out.stdout
    assert list(tmp_path.iterdir()) == []  # neither the file nor its .partial


def test_why_stalled_finds_the_size_limit(tmp_path) -> None:
    p = tmp_path / "x.rrd.partial"
    p.write_bytes(bytes(4096))
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, hard))
    try:
        assert "file size limit" in why_stalled(p)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert why_stalled(p) is None  # room, no limit, a probe write works: no visible fault


def test_atomic_writes_leave_nothing_when_the_folder_is_missing(tmp_path) -> None:
    with pytest.raises(OutputWriteError, match="folder missing or removed"):
        atomic_write_bytes(tmp_path / "no" / "x.json", b"{}")
    with pytest.raises(OutputWriteError, match="folder missing or removed"):
        atomic_save(tmp_path / "no" / "x.png", lambda tmp: Path(tmp).write_bytes(b"png"))
    assert atomic_save(tmp_path / "x.png", lambda tmp: Path(tmp).write_bytes(b"png")).read_bytes() == b"png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.png"]


def test_a_writer_that_only_says_false_is_explained(tmp_path) -> None:
    with pytest.raises(OutputWriteError, match="cannot write"):
        atomic_save(tmp_path / "x.png", lambda tmp: False)  # cv2.imwrite's way of failing
    assert list(tmp_path.iterdir()) == []


def test_check_writable(tmp_path) -> None:
    blocker = tmp_path / "f"
    blocker.write_text("x")
    with pytest.raises(UsageError, match="expected a folder"):
        check_writable(blocker / "out.rrd")
    check_writable(tmp_path / "new" / "out.rrd")
    assert not (tmp_path / "new").exists()  # creates nothing


@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "no space left on /"), (errno.EACCES, "permission denied"),
                                         (errno.EROFS, "read-only file system"), (errno.EFBIG, "file size limit")])
def test_cause_words(code: int, words: str, tmp_path) -> None:
    assert words in cause_text(OSError(code, os.strerror(code)), tmp_path / "x")
