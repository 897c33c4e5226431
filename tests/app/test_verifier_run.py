"""The thermal crop verifier in ``run``'s thermal path and in ``train --verifier``: real recordings,
real weights files, the real CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tests.helpers import SHARED_DATA, constant_verifier, require_data
from uav_replay.app.overrides import apply_overrides
from uav_replay.app.runner import Runner, RunParams
from uav_replay.app.weights import default_verifier_path, load_verifier
from uav_replay.cli.main import main
from uav_replay.errors import PipelineError, UsageError
from uav_replay.pipeline.verify import make_verifier_payload
from uav_replay.replay.source import open_source


def _constant_verifier(path: Path, logit: float) -> Path:
    """A verifier file whose network answers ``sigmoid(logit)`` for any patch."""
    v = constant_verifier(logit)
    torch.save(make_verifier_payload("thermal", 4, v.geometry, v.net.state_dict(), v.info), path)
    return path


def _thermal_boxes(rec: Path, **kw) -> list:
    with open_source(rec) as src:
        runner = Runner(src, params=RunParams(cameras=("thermal",), **kw))
        return [(fr.detection_xyxy_px, fr.verified, fr.verifier_probability)
                for fr in runner.frames_iter() if fr.camera == "thermal"]


def test_a_rejecting_verifier_leaves_no_thermal_detection_and_an_accepting_one_keeps_them(sim_recording, tmp_path):
    plain = _thermal_boxes(sim_recording, thermal_verifier=None)
    n_plain = sum(d is not None for d, _, _ in plain)
    assert n_plain > 30 and all(v is None for _, v, _ in plain)
    no = _thermal_boxes(sim_recording, thermal_verifier=str(_constant_verifier(tmp_path / "no.pt", -5.0)))
    assert all(d is None for d, _, _ in no) and not any(v for _, v, _ in no)
    yes = _thermal_boxes(sim_recording, thermal_verifier=str(_constant_verifier(tmp_path / "yes.pt", 5.0)))
    n_yes = sum(d is not None for d, _, _ in yes)
    # verified after min_obs (3) observations: at most the first few frames of the track are lost
    assert n_plain - 4 <= n_yes <= n_plain
    assert all(p is None or p > 0.99 for _, _, p in yes)


def test_no_thermal_verifier_turns_it_off(sim_recording, tmp_path):
    import json

    out = tmp_path / "n.rrd"
    assert main(["run", str(sim_recording), "-o", str(out), "--cameras", "thermal", "--no-thermal-verifier"]) == 0
    assert json.loads((tmp_path / "n_report" / "report.json").read_text())["verifier"] == {}


def test_shipped_verifier_loads_and_foreign_weights_are_one_line_errors(tmp_path):
    assert default_verifier_path("thermal").is_file()
    v = load_verifier(None, modality="thermal")
    assert v.modality == "thermal" and v.info["n_patches"] > 10_000
    assert load_verifier("shipped").info == v.info  # RunParams' word for the shipped file
    with pytest.raises(PipelineError, match="expected uav-replay-verifier weights"):
        load_verifier(default_verifier_path("thermal").with_name("rgb_detector.pt"))
    with pytest.raises(PipelineError, match="expected a visible verifier, found one for thermal"):
        load_verifier(default_verifier_path("thermal"), modality="visible")
    with pytest.raises(PipelineError, match="found no file"):
        load_verifier(tmp_path / "none.pt")
    assert apply_overrides(RunParams(), {"thermal_verifier": True}).thermal_verifier == "shipped"
    assert apply_overrides(RunParams(), {"thermal_verifier": "none"}).thermal_verifier is None
    with pytest.raises(UsageError, match="thermal_verifier: expected"):
        apply_overrides(RunParams(), {"thermal_verifier": 3})


def test_run_with_rgb_weights_as_verifier_exits_6(sim_recording, tmp_path, capsys):
    bad = default_verifier_path("thermal").with_name("rgb_detector.pt")
    rc = main(["run", str(sim_recording), "-o", str(tmp_path / "o.rrd"), "--cameras", "thermal",
               "--thermal-verifier", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 6 and len(err) == 1 and "expected uav-replay-verifier weights" in err[0]


CLIPS = SHARED_DATA / "svanstrom-train"


def test_train_verifier_from_a_clip_folder(tmp_path):
    """Two training clips (one drone, one bird) in a Svanström-layout folder of links: mined, trained, loadable."""
    require_data(CLIPS / "Video_IR", "real thermal clips")
    root = tmp_path / "clips"
    for sub, names in (("Video_IR", ("IR_DRONE_014.mp4", "IR_BIRD_003.mp4")),
                       ("labels/IR", ("IR_DRONE_014_LABELS.csv", "IR_BIRD_003_LABELS.csv"))):
        (root / sub).mkdir(parents=True)
        for n in names:
            (root / sub / n).symlink_to(CLIPS / sub / n)
    out = tmp_path / "v.pt"
    rc = main(["train", "--verifier", "--modality", "thermal", str(root), "-o", str(out), "--steps", "40"])
    assert rc == 0 and out.is_file()
    v = load_verifier(out)
    assert v.info["clips"]["IR_DRONE_014"]["drone"] > 200 and v.info["clips"]["IR_BIRD_003"]["other"] >= 80
    assert v.info["clips"]["IR_BIRD_003"]["drone"] == 0
    assert main(["train", "--verifier", "--init", str(root), "-o", str(tmp_path / "w.pt")]) == 2


def test_run_with_the_shipped_verifier_writes_its_probabilities_and_the_report_says_so(sim_recording, tmp_path):
    import json

    from uav_replay.viz import paths, readback

    out = tmp_path / "v.rrd"
    assert main(["run", str(sim_recording), "-o", str(out), "--cameras", "thermal"]) == 0  # on by default
    _, p = readback.column(out, paths.verifier_path("thermal"), "Scalars:scalars")
    vals = np.array([v[0] if isinstance(v, list) else v for v in p], float)
    assert len(vals) > 30 and ((vals >= 0) & (vals <= 1)).all()
    rep = json.loads((tmp_path / "v_report" / "report.json").read_text())
    ver = rep["verifier"]["thermal"]
    assert ver["weights"] == "shipped" and "svanstrom-train" in ver["trained_on"]
    assert 0 <= ver["frames_withheld"] <= rep["frames"]["thermal"]


def test_rgb_verifier_gates_the_rgb_boxes(sim_recording, tmp_path):
    v = constant_verifier(-5.0, "visible")
    path = tmp_path / "vis_no.pt"
    torch.save(make_verifier_payload("visible", 4, v.geometry, v.net.state_dict(), v.info), path)
    with open_source(sim_recording) as src:
        frames = [fr for fr in Runner(src, params=RunParams(cameras=("rgb",), end_s=1.0, rgb_verifier=str(path)))
                  .frames_iter() if fr.camera == "rgb"]
    assert len(frames) > 30 and all(fr.detection_xyxy_px is None for fr in frames)
    assert any(len(fr.candidate_scores) for fr in frames)  # the detector still ran; its boxes were refused
    assert apply_overrides(RunParams(), {"rgb_verifier": True}).rgb_verifier == "shipped"
    assert load_verifier(None, modality="visible").modality == "visible"


def test_sweep_and_compare_files_name_verifiers_relative_to_themselves(tmp_path):
    from uav_replay.app.overrides import resolve_files

    (tmp_path / "w").mkdir()
    _constant_verifier(tmp_path / "w" / "v.pt", 1.0)
    out = resolve_files({"thermal_verifier": "w/v.pt", "rgb_verifier": "shipped", "iso_threshold": 3},
                        tmp_path, "sweep s.toml")
    assert out == {"thermal_verifier": str(tmp_path / "w" / "v.pt"), "rgb_verifier": "shipped", "iso_threshold": 3}
    with pytest.raises(UsageError, match="^sweep s.toml: thermal_verifier: expected an existing file, found '.*none.pt'$"):
        resolve_files({"thermal_verifier": "none.pt"}, tmp_path, "sweep s.toml")


def test_mine_recording_labels_run_s_boxes_against_the_truth(sim_recording):
    from uav_replay.app.verify_data import mine_recording
    from uav_replay.pipeline.verify import PATCH_PX

    for camera in ("thermal", "rgb"):
        cp = mine_recording(sim_recording, camera=camera)
        assert cp.patches.shape[1:] == (PATCH_PX, PATCH_PX) and len(cp.patches) == len(cp.labels)
        # the simulated drone is found in most frames: most patches are the drone's
        assert cp.labels.sum() > 0.8 * len(cp.labels) and len(cp.labels) > 30, (camera, len(cp.labels))
    with pytest.raises(ValueError, match="expected camera"):
        mine_recording(sim_recording, camera="lidar")
