"""``uav-replay info``: counts, rates, time range, JSON and text output, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uav_replay.cli.main import main
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import ScanRecord, TransformRecord

T0_NS = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("info") / "rec.mcap"
    with RecordingWriter(path, chunk_size=4096) as w:
        for k in range(201):  # 100 Hz for 2 s
            t = T0_NS + k * 10_000_000
            w.write(Role.VICON_DRONE, TransformRecord(t, "world", "phantom", np.zeros(3), np.array([0, 0, 0, 1.0])),
                    log_time_ns=t)
            if k % 4 == 0 and k < 200:  # 25 Hz
                w.write(Role.LIDAR, ScanRecord(t, "hokuyo", -1, 1, 1, 0, 0, 0, 30, np.ones(3, np.float32)),
                        log_time_ns=t + 1)
        w.add_json_metadata("uav_replay.truth", {})
    return path


def _info_json(capsys, *args) -> object:
    assert main(["info", "--json", *map(str, args)]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_from_summary(recording, capsys) -> None:
    d = _info_json(capsys, recording)
    assert d["counts_from"] == "summary" and d["message_count"] == 251
    assert (d["start_ns"], d["end_ns"], d["duration_s"]) == (T0_NS, T0_NS + 2_000_000_000, 2.0)
    ch = {c["topic"]: c for c in d["channels"]}
    assert ch["/vicon/phantom/phantom"]["message_count"] == 201
    assert ch["/vicon/phantom/phantom"]["rate_hz"] == pytest.approx(100.5)
    assert ch["/hokuyo/scan"]["schema_name"] == "sensor_msgs/msg/LaserScan"
    assert ch["/hokuyo/scan"]["role"] == "lidar"
    assert d["compression"] == ["zstd"] and d["chunks"] > 1
    assert d["metadata"] == ["uav_replay.truth"] and d["size_bytes"] == recording.stat().st_size
    assert d["profile"] == "ros2" and not d["recovered"]


def test_streams_when_the_summary_is_gone(recording, tmp_path, capsys) -> None:
    cut = tmp_path / "cut.mcap"
    data = recording.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    d = _info_json(capsys, cut)
    assert d["counts_from"] == "stream" and d["recovered"] and d["bytes_dropped"] > 0
    ch = {c["topic"]: c for c in d["channels"]}
    n = ch["/vicon/phantom/phantom"]["message_count"]
    assert 0 < n < 201
    assert ch["/vicon/phantom/phantom"]["rate_hz"] == pytest.approx(100.0)  # measured: (n - 1) / span
    assert ch["/hokuyo/scan"]["rate_hz"] == pytest.approx(25.0)


def test_text_and_several_files(recording, capsys) -> None:
    assert main(["info", str(recording)]) == 0
    out = capsys.readouterr().out
    assert "/vicon/phantom/phantom" in out and "201 msgs" in out and "100.50 Hz" in out
    assert "duration:    2.000 s" in out and "2023-11-14T22:13:20.000000000Z" in out
    many = _info_json(capsys, recording, recording)
    assert isinstance(many, list) and len(many) == 2


def test_errors_exit_2(tmp_path, capsys) -> None:
    assert main(["info", str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr().err
    assert "missing.mcap" in err and len(err.strip().splitlines()) == 1


def test_a_channel_read_by_field_path_shows_its_paths_or_why_not(sim_recording, tmp_path, capsys) -> None:
    from tests.replay.foreign import shutter_config, write_custom_exposure_copy

    rig = write_custom_exposure_copy(sim_recording, tmp_path / "shutter.mcap", shutter=True)
    assert main(["info", str(rig)]) == 0  # info lists a recording whose fields need a config line
    out = capsys.readouterr().out
    assert "cannot be read: /iphone/exposure (rig_msgs/msg/Shutter): no field for rgb_exposure.exposure_time_s" in out
    assert main(["info", str(rig), "--config", str(shutter_config(tmp_path / "s.toml"))]) == 0
    out = capsys.readouterr().out
    assert "read by field path: stamp <- header.stamp, frame_id <- header.frame_id, iso <- sensitivity, " \
           "exposure_time_s <- exposure.duration_ms [ms]" in out
