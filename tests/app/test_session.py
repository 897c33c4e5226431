"""One review end to end (``app.session``): what ``run`` does with a recording that lacks a stream,
an existing output, ``--motion``, ``--passthrough``; the .rrd read back with the Rerun SDK."""

from __future__ import annotations

from tests.helpers import copy_without
from uav_replay.app.runner import Runner, RunParams
from uav_replay.app.session import RunOutputs, run_recording
from uav_replay.cli.main import main
from uav_replay.replay.source import open_source
from uav_replay.viz import paths, readback

THERMAL_ONLY = RunParams(cameras=("thermal",))


def test_no_camera_exits_5(sim_recording, tmp_path, capsys) -> None:
    rec = copy_without(sim_recording, tmp_path / "nocam.mcap",
                       drop_topics=["/iphone/image/compressed", "/flir/image"])
    assert main(["run", str(rec), "-o", str(tmp_path / "x.rrd"), "--no-progress"]) == 5
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "camera" in err


def test_no_vicon_runs_and_says_evaluation_skipped(sim_recording, tmp_path, capsys) -> None:
    rec = copy_without(sim_recording, tmp_path / "novicon.mcap",
                       drop_topics=["/vicon/phantom/phantom", "/vicon/rig/rig"])
    code = main(["run", str(rec), "-o", str(tmp_path / "x.rrd"), "--cameras", "thermal", "--no-progress",
                 "--end", "1.0"])
    assert code == 0
    assert "evaluation skipped" in capsys.readouterr().out


def test_no_lidar_falls_back_to_box_size(sim_recording, tmp_path) -> None:
    rec = copy_without(sim_recording, tmp_path / "nolidar.mcap", drop_topics=["/hokuyo/scan"])
    with open_source(rec) as src:
        frames = list(Runner(src, params=RunParams(cameras=("thermal",), end_s=1.5)).frames_iter())
    sources = {f.estimate.range_source for f in frames if f.estimate is not None}
    assert sources == {"size"}


def test_unknown_topic_mapping_exits_2(sim_recording, tmp_path, capsys) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[topics]\ncamera = "/x"\n')
    assert main(["run", str(sim_recording), "-o", str(tmp_path / "x.rrd"), "--config", str(cfg)]) == 2
    assert "unknown role 'camera'" in capsys.readouterr().err


def test_existing_output_kept_without_force(sim_recording, tmp_path) -> None:
    out = tmp_path / "x.rrd"
    out.write_bytes(b"earlier")
    assert main(["run", str(sim_recording), "-o", str(out), "--cameras", "thermal", "--no-progress"]) == 4
    assert out.read_bytes() == b"earlier"


def test_run_motion_applies_a_precise_thermal_offset(sim_recording, tmp_path) -> None:
    res = run_recording(sim_recording, params=RunParams(cameras=("thermal",)), motion=True, progress=False,
                        outputs=RunOutputs(None, None))
    mo = res.summary["motion_offsets"]
    assert mo["thermal"]["ok"] and mo["thermal"]["applied"] == (mo["thermal"]["precision_ms"] <= 5.0)
    # The simulator's default FLIR offset is 12.5 ms (tests/replay/test_motion.py checks accuracy).
    assert abs(mo["thermal"]["offset_ms"] - 12.5) < 6.0


def test_passthrough_logs_images_and_the_scan_without_perception(sim_recording, tmp_path) -> None:
    from dataclasses import replace

    params = replace(THERMAL_ONLY, passthrough=True, cameras=("rgb", "thermal"))
    res = run_recording(sim_recording, params=params, outputs=RunOutputs(tmp_path / "p.rrd", tmp_path / "rep"),
                        progress=False)
    with open_source(sim_recording) as src:
        frames = list(Runner(src, params=params).frames_iter())
    for cam in ("rgb", "thermal"):
        comp = "EncodedImage:blob" if cam == "rgb" else "Image:buffer"
        times, _ = readback.column(res.rrd, paths.image_path(cam), comp)
        assert times == sorted(f.t_ns for f in frames if f.camera == cam) and len(times) > 20, cam  # read back sorted
    times, scans = readback.column(res.rrd, paths.LIDAR_SCAN, "Points3D:positions")
    assert len(times) == sum(f.lidar_is_new for f in frames) > 20  # each scan when it arrives
    assert all(len(s) > 100 for s in scans)  # every beam with a range, as geometry
    _, det = readback.column(res.rrd, paths.boxes_path("thermal", "detection"), "Boxes2D:half_sizes")
    assert not any(det)  # no perception: no detections
    assert (tmp_path / "rep" / "check_timing.png").exists()
    assert not (tmp_path / "rep" / "position_xyz.png").exists()  # nothing estimated to plot


def test_every_box_not_localized_has_a_line_in_the_log(sim_recording, tmp_path) -> None:
    from uav_replay.pipeline.localize import LocalizeParams

    # a shape tolerance no real box meets: every thermal box is refused, and says why in the log
    strict = RunParams(cameras=("thermal",), localize=LocalizeParams(max_shape_ratio=1.0001))
    res = run_recording(sim_recording, params=strict, outputs=RunOutputs(tmp_path / "s.rrd", None), progress=False)
    counts = res.summary["not_localized"]["thermal"]
    assert counts["shape"] > 30 and res.summary["position_mae_mm"]["thermal"]["z"] is None
    _, texts = readback.column(res.rrd, paths.LOG, "TextLog:text")
    lines = [str(t[0] if isinstance(t, (list, tuple)) else t) for t in texts]
    skipped = [t for t in lines if "box not localized" in t]
    assert len(skipped) == counts["shape"] + counts["edge"]
    assert sum("(shape ratio " in t for t in skipped) == counts["shape"]
