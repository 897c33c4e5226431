"""End to end: a short simulated recording through ``run``; the .rrd read back with the Rerun SDK."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from uav_replay.app.runner import Runner, RunParams
from uav_replay.app.session import RunOutputs, run_recording
from uav_replay.replay.source import open_source
from uav_replay.viz import paths, readback

THERMAL_ONLY = RunParams(cameras=("thermal",))


@pytest.fixture(scope="module")
def thermal_run(sim_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = run_recording(sim_recording, params=THERMAL_ONLY, outputs=RunOutputs(out / "r.rrd", out / "report"),
                        progress=False)
    with open_source(sim_recording) as src:
        frames = list(Runner(src, params=THERMAL_ONLY).frames_iter())
    return res, frames, out


def test_entity_tree_and_blueprint(thermal_run) -> None:
    res, _, _ = thermal_run
    ents = readback.entity_paths(res.rrd)
    for e in (paths.image_path("thermal"), paths.boxes_path("thermal", "truth"), paths.mask_path(), paths.LIDAR_SCAN,
              paths.VICON_DRONE, paths.VICON_TRAJECTORY, paths.camera_path("thermal"), paths.LOG):
        assert "/" + e in ents, e
    assert readback.has_blueprint(res.rrd)


def test_one_image_per_frame_at_bundle_times(thermal_run) -> None:
    res, frames, _ = thermal_run
    times, _ = readback.column(res.rrd, paths.image_path("thermal"), "Image:buffer")
    assert times == [f.t_ns for f in frames]
    assert res.summary["frames"]["thermal"] == len(frames) > 50


def test_logged_boxes_equal_pipeline_output(thermal_run) -> None:
    res, frames, _ = thermal_run
    times, values = readback.column(res.rrd, paths.boxes_path("thermal", "truth"), "Boxes2D:half_sizes")
    want = {f.t_ns: f.truth_xyxy_px for f in frames if f.truth_xyxy_px is not None}
    got = {t: v for t, v in zip(times, values) if v}
    assert set(got) == set(want)
    t = next(iter(want))
    half = (want[t][2:] - want[t][:2]) / 2
    np.testing.assert_allclose(got[t][0], half, atol=1e-3)
    times, values = readback.column(res.rrd, paths.boxes_path("thermal", "detection"), "Boxes2D:half_sizes")
    det = {f.t_ns: f.detection_xyxy_px for f in frames if f.detection_xyxy_px is not None}
    assert {t for t, v in zip(times, values) if v} == set(det)


def test_trajectories_have_one_point_per_frame(thermal_run) -> None:
    res, frames, _ = thermal_run
    _, strips = readback.column(res.rrd, paths.VICON_TRAJECTORY, "LineStrips3D:strips")
    assert len(strips[-1][0]) == sum(f.truth_m is not None for f in frames)
    _, est = readback.column(res.rrd, paths.estimate_trajectory_path("thermal"), "LineStrips3D:strips")
    assert len(est[-1][0]) == sum(f.position_m is not None for f in frames)


def test_report_files_and_keys(thermal_run) -> None:
    res, _, out = thermal_run
    rep = json.loads((out / "report" / "report.json").read_text())
    for key in ("recording", "frames", "detection", "position_mae_mm", "position_pct", "method", "check"):
        assert key in rep
    assert set(rep["detection"]["thermal"]) >= {"correct_rate", "avg_score", "fps"}
    assert set(rep["position_mae_mm"]["thermal"]) == {"x", "y", "z"}
    # boxes not localized, per reason; together fewer than the frames with a detection
    skipped = rep["not_localized"]["thermal"]
    assert set(skipped) == {"edge", "shape"} and 0 <= sum(skipped.values()) < rep["frames"]["thermal"]
    for png in ("position_xyz.png", "trajectory_3d.png", "error_time.png", "check_timing.png"):
        assert (out / "report" / png).stat().st_size > 10_000
    assert "Table III" in (out / "report" / "report.md").read_text()


def test_rerun_verify_accepts_the_file(thermal_run, tmp_path) -> None:
    res, _, _ = thermal_run
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run([str(rerun), "rrd", "verify", str(res.rrd)], capture_output=True, text=True,
                          env={"HOME": str(tmp_path), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
