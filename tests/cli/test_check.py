"""``uav-replay check``: exit codes 0 / 1 / 2, problem lines with times, --json, --config, --fail-on."""

from __future__ import annotations

import json

import pytest

from tests.replay.timing_data import Faults, write_timed_recording
from uav_replay.cli.main import main
from uav_replay.schemas.contract import Role


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_check")
    clean, bad = d / "clean.mcap", d / "bad.mcap"
    write_timed_recording(clean, duration_s=2.0, seed=5)
    write_timed_recording(bad, duration_s=2.0, seed=5, faults=Faults(duplicate={Role.LIDAR: {10}},
                                                                       late={Role.RGB_IMAGE: {30}}))
    return clean, bad


def test_clean_recording_exits_0(recs, capsys):
    assert main(["check", str(recs[0])]) == 0
    assert capsys.readouterr().out.rstrip().endswith("PASS")


def test_faults_exit_1_with_one_line_each(recs, capsys):
    assert main(["check", str(recs[1])]) == 1
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("FAIL ")]
    assert len(lines) == 2
    assert any("duplicate" in ln and "/hokuyo/scan" in ln and "t=" in ln for ln in lines)
    assert any("backwards" in ln and "/iphone/image/compressed" in ln for ln in lines)


def test_json_output(recs, capsys):
    assert main(["check", str(recs[1]), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["passed"] is False and doc["recording"] == str(recs[1])
    assert doc["streams"]["/hokuyo/scan"]["duplicates"] == 1
    assert {p["kind"] for p in doc["problems"]} == {"duplicate", "backwards"}


def test_fail_on_and_config(recs, tmp_path, capsys):
    assert main(["check", str(recs[1]), "--fail-on", "gap"]) == 0
    cfg = tmp_path / "c.toml"
    cfg.write_text("[check]\nmax_duplicates = 1\nmax_backwards = 1\n")
    assert main(["check", str(recs[1]), "--config", str(cfg)]) == 0
    assert main(["check", str(recs[1]), "--config", str(cfg), "--fail-on", "all"]) == 0  # within the limits
    assert main(["check", str(recs[1]), "--fail-on", "duplicate"]) == 1


def test_unusable_input_exits_2(recs, tmp_path, capsys):
    assert main(["check", str(tmp_path / "absent.mcap")]) == 2
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    assert main(["check", str(tmp_path / "junk.mcap")]) == 2
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[check]\nnope = 1\n")
    assert main(["check", str(recs[0]), "--config", str(cfg)]) == 2
    assert main(["check", str(recs[0]), "--fail-on", "nonsense"]) == 2
    err = capsys.readouterr().err
    assert "nope" in err and "nonsense" in err


def test_text_says_why_drift_was_not_judged(recs, capsys):
    assert main(["check", str(recs[0])]) == 0
    notes = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("note drift")]
    assert any("/hokuyo/scan: not judged: 2.0 s of messages, too short (at least 10 s)" in ln for ln in notes)
    assert main(["check", str(recs[0]), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert "too short" in doc["streams"]["/vicon/rig/rig"]["drift_note"]
    assert all("latency_steps" in s for s in doc["sensors"].values())
