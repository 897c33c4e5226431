"""Faults on the output side (issue #20), provoked for real: a full or size-limited file system,
a read-only folder, the output folder removed mid-run, SIGTERM / SIGKILL mid-run, two writers.

Every case ends within ``FAULT_TO_EXIT_S`` of the fault with a documented exit code, one line on
stderr naming the path and the cause, no traceback, the input untouched, and nothing incomplete
under a final name. ``scripts/fault_matrix.py`` runs the whole command x fault matrix for README.
"""

from __future__ import annotations

import json

import pytest

from tests.reliability.output_faults import FaultOutcome, make_inputs, provoke, run_command, skip_reason
from uav_replay.errors import EXIT_INTERRUPTED, OutputBusyError, OutputWriteError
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
