"""Faults on the output side (issue #20), provoked for real: a full or size-limited file system,
a read-only folder, the output folder removed mid-run, SIGTERM / SIGKILL mid-run, two writers.

Every case ends within ``FAULT_TO_EXIT_S`` of the fault with a documented exit code, one line on
stderr naming the path and the cause, no traceback, the input untouched, and nothing incomplete
under a final name. ``scripts/fault_matrix.py`` runs the whole command x fault matrix for README.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.reliability.output_faults import (RAY_FIRST_START, FaultOutcome, command_env, make_inputs, provoke,
                                             run_command, skip_reason)
from uav_replay.errors import EXIT_INTERRUPTED, EXIT_RECOVER_LOSSY, OutputBusyError, OutputWriteError
from uav_replay.viz import readback

FAULT_TO_EXIT_S = 10.0
WRITE = OutputWriteError.exit_code
BUSY = OutputBusyError.exit_code


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    return make_inputs(tmp_path_factory.mktemp("fault-inputs"))


def _provoke(command: str, fault: str, inputs, tmp_path) -> FaultOutcome:
    reason = skip_reason(fault)
    if reason is not None:
        pytest.skip(reason)
    o = provoke(command, fault, inputs, tmp_path / "work")
    assert not o.traceback, o.stderr
    assert "HANG" not in o.stderr, o.stderr
    assert o.input_untouched
    assert o.fault_to_exit_s is not None, f"{command} ended before the fault was made: {o.stdout}{o.stderr}"
    assert o.fault_to_exit_s <= FAULT_TO_EXIT_S, o
    return o


def _one_line(o: FaultOutcome, *words: str) -> str:
    assert len(o.error_lines) == 1, o.error_lines
    line = o.message
    assert line.startswith(f"uav-replay {o.command}: error: cannot write "), line
    for w in words:
        assert w in line, line
    return line


def _no_final_outputs(o: FaultOutcome, *names: str) -> None:
    """Nothing under a final name, no .partial left (the message said it was removed)."""
    assert not any(p.endswith(".partial") for p in o.left), o.left
    for n in names:
        assert n not in o.left, o.left


@pytest.mark.parametrize("fault, cause", [("full", "no space left on"), ("fsize", "file too large")])
@pytest.mark.parametrize("command, final", [("run", "run.rrd"), ("simulate", "sim.mcap"), ("recover", "rec.mcap"),
                                            ("frame", "frame/frame.rrd")])
def test_a_write_the_kernel_refuses_is_one_line_and_leaves_nothing(command, final, fault, cause, inputs,
                                                                    tmp_path) -> None:
    o = _provoke(command, fault, inputs, tmp_path)
    assert o.exit_code == WRITE, o.stderr
    _one_line(o, cause, "removed")
    _no_final_outputs(o, final)
    if command == "run":
        assert not any(p.startswith("run_report") for p in o.left), o.left  # no report without its .rrd


@pytest.mark.parametrize("command", ["run", "simulate", "recover", "frame", "train"])
def test_an_unwritable_folder_is_one_line_before_any_work(command, inputs, tmp_path) -> None:
    o = _provoke(command, "readonly", inputs, tmp_path)
    assert o.exit_code == WRITE, o.stderr
    _one_line(o, "read-only file system" if "read-only" in o.message else "permission denied")
    assert o.left == []


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_the_output_folder_removed_mid_run_is_found_within_seconds(command, inputs, tmp_path) -> None:
    o = _provoke(command, "removed", inputs, tmp_path)
    assert o.exit_code == WRITE, o.stderr
    _one_line(o, "folder removed")


@pytest.mark.parametrize("command, partial", [("run", "run.rrd.partial"), ("simulate", "sim.mcap.partial"),
                                              ("frame", "frame/frame.rrd.partial")])
def test_a_second_writer_of_the_same_output_is_refused(command, partial, inputs, tmp_path) -> None:
    o = _provoke(command, "busy", inputs, tmp_path)
    assert o.exit_code == BUSY, o.stderr
    _one_line(o, "another process is writing it", "is locked")
    assert o.left == [partial]  # the holder's file, untouched (empty: the holder wrote nothing)


def test_sigterm_mid_run_keeps_the_promise_of_a_valid_rrd(inputs, tmp_path) -> None:
    o = _provoke("run", "sigterm", inputs, tmp_path)
    assert o.exit_code == EXIT_INTERRUPTED, o.stderr
    assert "run.rrd" in o.left and "run.rrd.partial" not in o.left
    assert readback.has_blueprint(tmp_path / "work" / "out" / "run.rrd")
    report = json.loads((tmp_path / "work" / "out" / "run_report" / "report.json").read_text())
    assert report.get("interrupted") is True


def test_sigterm_while_the_sink_is_blocked_on_a_full_disk_ends_within_seconds(inputs, tmp_path) -> None:
    o = _provoke("run", "fullterm", inputs, tmp_path)
    assert o.exit_code in (WRITE, EXIT_INTERRUPTED), o.stderr  # whichever the process met first
    assert len(o.error_lines) == 1, o.error_lines
    _no_final_outputs(o, "run.rrd")
    assert not any(p.startswith("run_report") for p in o.left), o.left


def test_sigkill_leaves_only_a_partial_that_the_next_run_takes_over(inputs, tmp_path) -> None:
    o = _provoke("run", "sigkill", inputs, tmp_path)
    assert o.left == ["run.rrd.partial"]  # never a final name; the lock died with its process
    out = tmp_path / "work" / "out"
    again = run_command("run", inputs, out)  # the same output again: not refused by the dead writer's file
    assert again.returncode == 0, again.stderr
    assert (out / "run.rrd").is_file() and not (out / "run.rrd.partial").exists()
    assert readback.has_blueprint(out / "run.rrd")


@pytest.fixture(scope="module")
def long_inputs(tmp_path_factory):
    """With the long recording that recover needs for a fault to land mid-run (~6 s to make)."""
    return make_inputs(tmp_path_factory.mktemp("fault-inputs-long"), recover=True)


@pytest.mark.parametrize("fault", ["removed", "sigterm", "sigkill"])
def test_recover_meets_a_mid_run_fault_and_leaves_no_final_name(fault, long_inputs, tmp_path) -> None:
    o = _provoke("recover", fault, long_inputs, tmp_path)  # asserts the fault landed while it ran
    out = tmp_path / "work" / "out"
    if fault == "removed":
        assert o.exit_code == WRITE, o.stderr
        _one_line(o, "rec.mcap.partial: folder removed", "nothing left")
    elif fault == "sigterm":
        assert o.exit_code == EXIT_INTERRUPTED, o.stderr
        assert o.error_lines == [f"uav-replay recover: interrupted; {out / 'rec.mcap.partial'} removed"]
        assert o.left == []
    else:  # the killed writer's .partial only: a cut-off MCAP that recover itself reads back
        assert o.left == ["rec.mcap.partial"]
        salvage = subprocess.run([sys.executable, "-m", "uav_replay.cli.main", "recover", str(out / "rec.mcap.partial"),
                                  "-o", str(tmp_path / "salvage.mcap")], capture_output=True, text=True,
                                 env=command_env(long_inputs), timeout=120)
        assert salvage.returncode == EXIT_RECOVER_LOSSY, salvage.stderr  # cut off where it was killed
        assert int(re.search(r"kept (\d+) messages", salvage.stdout).group(1)) > 0, salvage.stdout
        again = run_command("recover", long_inputs, out)  # same output: the dead writer's file is taken over
        assert again.returncode == 0, again.stderr
        assert (out / "rec.mcap").is_file() and not (out / "rec.mcap.partial").exists()


def test_sigterm_on_the_full_file_system_ends_a_batch_with_one_line(inputs, tmp_path) -> None:
    o = _provoke("batch", "fullterm", inputs, tmp_path)
    assert o.exit_code in (WRITE, EXIT_INTERRUPTED), o.stderr  # whichever it met first
    assert len(o.error_lines) == 1, o.error_lines  # no Ray C++ dump, no matplotlib warning
    if o.exit_code == EXIT_INTERRUPTED:
        assert o.message == "uav-replay batch: interrupted; 0 of 1 jobs finished (kept), the others stopped and not kept"
    assert not any(".partial" in p for p in o.left), o.left  # the stopped job's folder is cleared
    assert not any(p.endswith("run.rrd") for p in o.left), o.left


def _children(pid: int) -> list[str]:
    """The command names of ``pid``'s direct children (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append((d / "comm").read_text().strip())
        except OSError:
            continue
    return out


def test_sigterm_while_the_local_ray_runtime_starts_is_exit_130(inputs, tmp_path) -> None:
    """The signal the moment Ray's raylet exists: ray.init is then making this driver's core worker."""
    cmd = [sys.executable, "-m", "uav_replay.cli.main", "batch", str(inputs.recording), "-o", str(tmp_path / "b"),
           "--cameras", "thermal", "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=command_env(inputs))
    try:
        deadline = time.monotonic() + 60
        while "raylet" not in _children(proc.pid):
            assert proc.poll() is None and time.monotonic() < deadline, "no raylet started"
            time.sleep(0.01)
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.monotonic() - t <= FAULT_TO_EXIT_S
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    assert [ln for ln in stderr.splitlines() if ln.strip() and RAY_FIRST_START not in ln] == ["uav-replay batch: interrupted"]
