"""One simulated flight written as ROS 2 CDR, through the Foxglove SDK (protobuf + a JSON exposure
channel) and with a rig's own exposure type: the same ``check`` verdict and problems, the same run
figures, the ISO switch working in every copy (tests/replay/foreign.py writes the copies)."""

from __future__ import annotations

import json

import pytest

from tests.replay.foreign import (RIG_SHUTTER, shutter_config, write_custom_exposure_copy, write_foxglove_copy)
from uav_replay.app.config import load_config
from uav_replay.app.runner import Runner, RunParams
from uav_replay.app.session import RunOutputs, run_recording
from uav_replay.cli.main import main
from uav_replay.replay.check import check_recording
from uav_replay.replay.source import open_source
from uav_replay.schemas.records import ExposureRecord

pytest.importorskip("foxglove", reason="foxglove-sdk is a test dependency (pyproject [test])")


@pytest.fixture(scope="module")
def copies(sim_recording, tmp_path_factory):
    d = tmp_path_factory.mktemp("foreign")
    return {
        "ros2": (sim_recording, None),
        "foxglove": (write_foxglove_copy(sim_recording, d / "fox.mcap"), None),
        "foxglove_schemaless_json": (write_foxglove_copy(sim_recording, d / "fox_nos.mcap", exposure_schema=False),
                                     None),
        "rig_type": (write_custom_exposure_copy(sim_recording, d / "rig.mcap"), None),
        "rig_shutter": (write_custom_exposure_copy(sim_recording, d / "shutter.mcap", shutter=True),
                        shutter_config(d / "shutter.toml")),
    }


def _check(path, config):
    cfg = load_config(config)
    with open_source(path, contract=cfg.contract) as src:
        return check_recording(src, contract=cfg.contract, cache=False)


def test_the_copies_are_really_written_in_their_encodings(copies):
    with open_source(copies["foxglove"][0]) as src:
        kinds = {c.topic: (c.message_encoding, c.schema_name, c.schema_encoding) for c in src.channels}
    assert kinds["/iphone/image/compressed"] == ("protobuf", "foxglove.CompressedImage", "protobuf")
    assert kinds["/flir/image"] == ("protobuf", "foxglove.RawImage", "protobuf")
    assert kinds["/iphone/camera_info"][1] == "foxglove.CameraCalibration"
    assert kinds["/vicon/phantom/phantom"][1] == "foxglove.FrameTransform"
    assert kinds["/tf_static"][1] == "foxglove.FrameTransforms"
    assert kinds["/iphone/exposure"][0] == "json" and kinds["/iphone/exposure"][2] == "jsonschema"
    with open_source(copies["rig_shutter"][0], check_fields=False) as src:
        assert {c.topic: c.schema_name for c in src.channels}["/iphone/exposure"] == RIG_SHUTTER


def test_same_check_verdict_problems_and_figures_in_every_encoding(copies):
    want = _check(*copies["ros2"])
    assert not want.passed and len(want.problems) > 3  # the simulator's faults: something to agree on
    for name, (path, config) in copies.items():
        got = _check(path, config)
        assert got.passed == want.passed, name
        assert [p.to_json() for p in got.problems] == [p.to_json() for p in want.problems], name
        assert {t: s.to_json() for t, s in got.streams.items()} == {t: s.to_json() for t, s in want.streams.items()}
        assert all(s.has_stamps for t, s in got.streams.items()), name  # no "no readable header stamp"


def _modalities(path, config):
    cfg = load_config(config)
    with open_source(path, contract=cfg.contract) as src:
        exposures = [r.record for r in src.iter_decoded(["/iphone/exposure"])]
        runner = Runner(src, params=RunParams(cameras=("rgb", "thermal"), passthrough=True))
        frames = [(f.camera, f.t_ns, f.modality.modality if f.modality else None, round(f.modality.iso, 3)
                   if f.modality else None) for f in runner.frames_iter()]
    return exposures, frames


def test_the_iso_switch_works_in_every_encoding(copies):
    want_exp, want = _modalities(*copies["ros2"])
    assert {m for _, _, m, _ in want} >= {"rgb", "thermal"}  # the flight's dark segment switches to thermal
    for name, (path, config) in copies.items():
        exp, got = _modalities(path, config)
        assert len(exp) == len(want_exp) and all(isinstance(e, ExposureRecord) for e in exp), name
        assert [(e.stamp_ns, e.iso) for e in exp] == [(e.stamp_ns, e.iso) for e in want_exp], name
        assert got == want, name


def _figures(path, config, out):
    res = run_recording(path, params=RunParams(cameras=("thermal",)), outputs=RunOutputs(None, out),
                        config_path=None if config is None else str(config), progress=False)
    report = json.loads((out / "report.json").read_text())
    return res.summary["frames"], report["detection"]["thermal"]["correct_rate"], report["position_mae_mm"]


def test_same_run_figures_from_the_foxglove_copy(copies, tmp_path):
    frames, rate, mae = _figures(*copies["ros2"], tmp_path / "a")
    got_frames, got_rate, got_mae = _figures(*copies["foxglove"], tmp_path / "b")
    assert got_frames == frames and got_rate == rate
    assert mae["thermal"]["x"] is not None
    # equal to 1e-5 mm: Foxglove's LaserScan carries its angles as float64, ROS 2's as float32
    for est, axes in mae.items():
        for axis, v in axes.items():
            assert got_mae[est][axis] == (None if v is None else pytest.approx(v, abs=1e-5)), (est, axis)


def test_a_rig_type_that_fits_no_name_exits_2_naming_its_fields(copies, capsys):
    path, _ = copies["rig_shutter"]
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "/iphone/exposure" in err and "exposure_time_s" in err and "exposure.duration_ms" in err


def test_a_field_path_that_does_not_exist_exits_2_before_any_work(copies, tmp_path, capsys):
    path, _ = copies["rig_type"]
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[fields.rgb_exposure]\niso = "gain"\n')
    assert main(["run", str(path), "-o", str(tmp_path / "x.rrd"), "--config", str(cfg), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "/iphone/exposure" in err and "fields.rgb_exposure.iso" in err and "'gain'" in err
    assert "it has: header.stamp.sec, header.stamp.nanosec, header.frame_id, iso, exposure_time" in err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "x.rrd.partial").exists()


def test_a_unit_that_cannot_be_read_exits_2(copies, tmp_path, capsys):
    path, _ = copies["rig_shutter"]
    cfg = tmp_path / "unit.toml"
    cfg.write_text('[fields.rgb_exposure]\niso = "sensitivity"\n'
                   'exposure_time_s = { path = "exposure.duration_ms", unit = "fortnights" }\n')
    assert main(["check", str(path), "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fields.rgb_exposure.exposure_time_s" in err and "'fortnights'" in err


def test_a_custom_type_without_a_schema_exits_2(sim_recording, tmp_path, capsys):
    from mcap.writer import Writer

    rec = tmp_path / "noschema.mcap"
    with open(rec, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema("rig_msgs/msg/CameraExposure", "ros2msg", b"")
        cid = w.register_channel("/iphone/exposure", "cdr", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00" + bytes(16))
        w.finish()
    assert main(["check", str(rec)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "/iphone/exposure" in err and "no ros2msg schema" in err
