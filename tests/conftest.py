"""Session fixtures: short simulated recordings, made once per test session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def sim_recording(tmp_path_factory) -> Path:
    """A 2.5 s default-scenario recording (seed 3): lit, with the dark segment at its end."""
    from uav_replay.app.simulate import load_scenario, simulate_to_file

    path = tmp_path_factory.mktemp("sim") / "short.mcap"
    simulate_to_file(path, load_scenario("default", None), seed=3, duration_s=2.5)
    return path


@pytest.fixture(autouse=True, scope="session")
def _isolated_home(tmp_path_factory):
    """rerun and matplotlib write config under $HOME: keep it out of the user's home."""
    home = tmp_path_factory.mktemp("home")
    old = os.environ.get("HOME")
    os.environ["HOME"] = str(home)
    os.environ.setdefault("MPLBACKEND", "Agg")
    # the stamp cache (replay/stamp_index.py) in this session's own folder, never the user's
    os.environ.setdefault("UAV_REPLAY_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield
    if old is not None:
        os.environ["HOME"] = old
