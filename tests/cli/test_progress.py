"""Progress bars end at 100 % with a sane ETA on short recordings (no TqdmWarning, no ``<-``)."""

from __future__ import annotations

import re
import warnings

from uav_replay.cli.main import main


def _no_tqdm_warning(record) -> None:
    assert not [w for w in record if "Tqdm" in type(w.message).__name__ or "clamping frac" in str(w.message)]


def _last_bar(err: str, desc: str) -> str:
    bars = [b for b in re.split(r"[\r\n]", err) if b.startswith(desc)]
    assert bars, err[-500:]
    return bars[-1]


def test_simulate_bar_ends_at_100_percent_on_a_2s_recording(tmp_path, capsys) -> None:
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        assert main(["simulate", "-o", str(tmp_path / "s.mcap"), "--duration", "2.004", "--seed", "5"]) == 0
    _no_tqdm_warning(record)
    last = _last_bar(capsys.readouterr().err, "simulate")
    assert "100%" in last and "2.0/2.0" in last and "<-" not in last


def test_run_bar_ends_at_100_percent_with_a_sane_eta(sim_recording, tmp_path, capsys) -> None:
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        assert main(["run", str(sim_recording), "-o", str(tmp_path / "x.rrd"), "--cameras", "thermal"]) == 0
    _no_tqdm_warning(record)
    last = _last_bar(capsys.readouterr().err, "run")
    assert "100%" in last and "<-" not in last, last
    n, total = map(float, re.search(r"([0-9.]+)/([0-9.]+) s", last).groups())
    assert n == total
