"""``frame``: every artefact written, and its numbers equal what ``run`` logged for that frame."""

from __future__ import annotations

import json

import numpy as np

from uav_replay.app.runner import Runner, RunParams
from uav_replay.cli.main import main
from uav_replay.replay.source import open_source
from uav_replay.viz import paths, readback


def test_frame_thermal_artifacts_match_run(sim_recording, tmp_path) -> None:
    out = tmp_path / "frame"
    assert main(["frame", str(sim_recording), "--stream", "thermal", "--index", "30", "--cameras", "thermal",
                 "-o", str(out)]) == 0
    for name in ("input.png", "detections.png", "histogram.png", "mask_raw.png", "mask_post.png", "blobs.png",
                 "lidar.png", "frame.json", "frame.rrd"):
        assert (out / name).stat().st_size > 100, name
    d = json.loads((out / "frame.json").read_text())
    with open_source(sim_recording) as src:
        fr = next(f for f in Runner(src, params=RunParams(cameras=("thermal",))).frames_iter() if f.index == 30)
    assert d["t_ns"] == fr.t_ns and d["index"] == 30
    assert d["thermal"]["threshold"] == fr.thermal.threshold
    if fr.detection_xyxy_px is not None:
        np.testing.assert_allclose(d["detection"]["chosen_xyxy_px"], fr.detection_xyxy_px)
    if fr.position_m is not None:
        np.testing.assert_allclose(d["localization"]["geometric"]["position_world_m"], fr.position_m)
    assert d["localization"]["not_localized"] == fr.not_localized
    # the thermal crop verifier is on by default: frame says what run decided
    assert d["verifier"]["verified"] == fr.verified and fr.verified is not None
    if fr.verifier_probability is not None:
        assert abs(d["verifier"]["probability"] - fr.verifier_probability) < 1e-9
    # The single-frame rrd holds that frame's image at the same time as run logs it.
    times, _ = readback.column(out / "frame.rrd", paths.image_path("thermal"), "Image:buffer")
    assert times == [fr.t_ns]


def test_frame_beyond_the_end_is_a_one_line_error(sim_recording, tmp_path, capsys) -> None:
    code = main(["frame", str(sim_recording), "--stream", "thermal", "--index", "100000", "--cameras", "thermal",
                 "-o", str(tmp_path / "f")])
    assert code == 2
    assert "no thermal frame at index 100000" in capsys.readouterr().err
