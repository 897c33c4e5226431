"""``uav-replay train``: fine-tuning from weights (``--init``), simulated appearance frames, errors."""

from __future__ import annotations

from pathlib import Path

from uav_replay.cli.main import main


def test_fine_tunes_the_shipped_weights_on_simulated_frames(tmp_path: Path) -> None:
    import torch

    from uav_replay.app.weights import load_detector

    out = tmp_path / "tuned.pt"
    assert main(["train", "--init", "--sim-frames", "3", "--steps", "1", "--batch", "1", "-o", str(out)]) == 0
    det = load_detector(out)
    assert det.info["steps_done"] == 1 and det.info["sim_frames"] == 3
    assert det.info["init"]["weights"] == "shipped" and det.info["train_params"]["lr"] == 4e-4
    shipped = load_detector()
    assert det.arch == shipped.arch
    changed = [k for k in det.state if det.state[k].is_floating_point()
               and not torch.equal(det.state[k], shipped.state[k])]
    assert changed  # one step moved the weights...
    assert all(torch.allclose(det.state[k], shipped.state[k], atol=0.05) for k in changed
               if "running" not in k)  # ...from the shipped ones, not from a random net


def test_errors(tmp_path: Path) -> None:
    import torch

    out = tmp_path / "w.pt"
    assert main(["train", "-o", str(out)]) == 2  # nothing to train on
    assert main(["train", str(tmp_path / "missing.mcap"), "-o", str(out)]) == 2
    other = tmp_path / "other.pt"
    torch.save({"format": "someone.else", "state_dict": {}}, other)
    assert main(["train", "--init", str(other), "--sim-frames", "2", "-o", str(out)]) == 6  # not our weights
    assert main(["train", "--sim-frames", "2", "--steps", "0", "-o", str(out)]) == 2
    assert not out.exists()
