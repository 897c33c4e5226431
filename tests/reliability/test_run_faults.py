"""Faults around ``uav-replay run``: damaged input, SIGTERM / Ctrl-C mid-run, unwritable output."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.reliability.corpus import main_in_process, write_base
from uav_replay.viz import readback

RUN_OPTS = ["--cameras", "thermal", "--no-images", "--no-progress"]


def test_run_on_a_damaged_file_writes_what_is_readable(corpus, tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("MPLCONFIGDIR", str(tmp_path / "mpl"))
    out = tmp_path / "crc.rrd"
    rc, stdout, _ = main_in_process(["run", str(corpus["crc_mismatch"].path), "-o", str(out), *RUN_OPTS], capsys)
    assert rc == 0
    assert "warning:" in stdout and "CRC mismatch" in stdout  # says what was skipped
    assert out.is_file() and not out.with_name(out.name + ".partial").exists()
    assert readback.has_blueprint(out) and readback.entity_paths(out)
    report = json.loads((tmp_path / "crc_report" / "report.json").read_text())
    assert report  # the report was written too


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_mid_run_leaves_a_valid_rrd_and_report(tmp_path, env, sig) -> None:
    rec = write_base(tmp_path / "long.mcap", duration_s=4.0, chunk_size=256 * 1024)
    out = tmp_path / "long.rrd"
    partial = out.with_name(out.name + ".partial")
    # paced in real time (4 s): unpaced, the run can end within the wait below, and then the signal
    # lands in the interpreter's shutdown instead of mid-run
    proc = subprocess.Popen([sys.executable, "-m", "uav_replay.cli.main", "run", str(rec), "-o", str(out), *RUN_OPTS,
                             "--rate", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 90
    while not (partial.exists() and partial.stat().st_size > 0) and proc.poll() is None:
        assert time.monotonic() < deadline, "run never started writing"
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()  # still running: the signal lands mid-run
    time.sleep(0.3)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=90)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert "interrupted" in stdout
    assert out.is_file() and not partial.exists()
    assert readback.has_blueprint(out)
    report = json.loads((tmp_path / "long_report" / "report.json").read_text())
    assert "interrupted" in json.dumps(report)


def test_unwritable_output_is_a_clear_error_and_keeps_earlier_output(corpus, tmp_path, capsys) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    rc, _, err = main_in_process(["run", str(corpus["intact"].path), "-o", str(blocker / "x.rrd"), *RUN_OPTS], capsys)
    assert rc == 2 and err.count("\n") == 1 and "cannot write" in err
    earlier = tmp_path / "earlier.rrd"
    earlier.write_bytes(b"earlier output")
    rc, _, err = main_in_process(["run", str(corpus["intact"].path), "-o", str(earlier), "--report", str(blocker / "rep"),
                        "--force", *RUN_OPTS], capsys)
    assert rc == 2 and "cannot write" in err
    assert earlier.read_bytes() == b"earlier output"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "earlier.rrd"]
