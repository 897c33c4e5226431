"""Batch runs on Ray (uav_replay/app/batch.py, cli/batch.py): aggregate, resume, failures, sweeps.

Recordings: 2 s simulated, thermal only, small RGB frames (the RGB camera is not processed here),
so one job takes a few seconds. Ray runs locally on 127.0.0.1 with HOME in a temporary folder
(tests/conftest.py).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uav_replay.app.batch import (METRICS, BatchJob, ParamSet, aggregate, is_finished, job_metrics, load_sweep,
                                  recording_names, run_batch, summary_markdown)
from uav_replay.app.overrides import apply_overrides
from uav_replay.app.runner import RunParams
from uav_replay.errors import ReplayError, UsageError

REPO = Path(__file__).resolve().parents[2]
BASE = RunParams(cameras=("thermal",))
SWEEP = """
[[set]]
name = "geo"

[[set]]
name = "paper_L"
lidar_length = "paper"
method = "paper"
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    return env


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    """Three 2 s recordings (seeds 11, 12, 14), RGB shrunk to 320x180 (not processed, cheap to simulate)."""
    from uav_replay.app.simulate import load_scenario, simulate_to_file

    d = tmp_path_factory.mktemp("batch_rec")
    scn = load_scenario("default", None)
    scn = replace(scn, rgb=replace(scn.rgb, width_px=320, height_px=180, motion_blur=False))
    out = []
    for seed in (11, 12, 14):
        out.append(simulate_to_file(d / f"flight{seed}.mcap", scn, seed=seed, duration_s=2.0).path)
    return out


@pytest.fixture(scope="module")
def corrupt(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("batch_bad") / "corrupt.mcap"
    p.write_bytes(b"not an mcap file at all" * 100)
    return p


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("batch_sweep") / "sweep.toml"
    p.write_text(SWEEP)
    return p


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc), children first found first."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = [], [pid]
    while todo:
        me = todo.pop()
        kids = [c for c, p in parent.items() if p == me]
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _finished_dirs(out: Path) -> dict[str, dict[str, tuple[int, int]]]:
    """Every finished job folder -> {file: (inode, mtime_ns)}. A job's partial folder
    (``.SET.partial-*``, which pathlib's ``*`` matches too) holds both files for a moment before
    its rename: it is not finished (a kill in that moment, taken for one, failed the checks)."""
    return {f"{d.parent.name}/{d.name}": {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in d.iterdir()}
            for d in sorted(out.glob("*/*")) if not d.name.startswith(".") and is_finished(d)}


@pytest.fixture(scope="module")
def batch(recordings, corrupt, sweep_file, tmp_path_factory):
    """The CLI on a local Ray runtime: 3 good + 1 corrupt recording x 2 sets, 2 workers. The first
    run is killed (with all its processes, as a crash would) once a job has finished; a second run
    completes the batch. Returns (OUTDIR, finished folders at the kill, second run)."""
    out = tmp_path_factory.mktemp("batch") / "out"
    cmd = [sys.executable, "-m", "uav_replay.cli.main", "batch", *map(str, recordings), str(corrupt), "-o", str(out),
           "--sweep", str(sweep_file), "--workers", "2", "--cameras", "thermal", "--no-images", "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 150
        while not _finished_dirs(out):  # a job folder renamed into place, not a report.json in a partial one
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "no job finished in 150 s"
            time.sleep(0.05)
    finally:  # Ray's workers run in process groups of their own: kill the whole tree, as a crash would
        try:
            tree = _descendants(proc.pid)
        finally:
            proc.kill()
        for pid in tree:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait()
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in tree) and time.monotonic() < deadline:
            time.sleep(0.05)
    at_kill = _finished_dirs(out)
    second = subprocess.run(cmd, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=300)
    return out, at_kill, second


# -- the batch on Ray --------------------------------------------------------------------------
def test_killed_batch_resumes_without_recomputing(batch) -> None:
    out, at_kill, second = batch
    assert 1 <= len(at_kill) < 6, at_kill  # killed mid-way
    assert second.returncode == 1, second.stdout + second.stderr  # 1: the corrupt recording's jobs failed
    line = next(ln for ln in second.stdout.splitlines() if " jobs (" in ln)
    assert f"8 jobs (4 recordings x 2 sets): 6 finished ({len(at_kill)} already done before), 2 failed" in line
    after = _finished_dirs(out)
    assert len(after) == 6
    for key, files in at_kill.items():  # finished jobs were neither rewritten nor run again
        assert after[key] == files
        rec, name = key.split("/")
        assert len((out / ".batch" / "attempts" / rec / f"{name}.jsonl").read_text().splitlines()) == 1
    assert not list(out.glob("*/.*.partial-*"))  # the killed jobs' partial folders were cleared


def test_aggregate_equals_the_single_recording_reports(batch) -> None:
    out, _, _ = batch
    s = json.loads((out / "summary.json").read_text())
    assert s["recordings"] == ["flight11", "flight12", "flight14", "corrupt"]
    assert [x["name"] for x in s["sets"]] == ["geo", "paper_L"]
    assert s["jobs"] == {"total": 8, "finished": 6, "failed": 2}
    reports = {}
    for row in s["per_job"]:
        if row["recording"] == "corrupt":
            assert not row["finished"]
            continue
        d = out / row["recording"] / row["set"]
        assert is_finished(d) and (d / "run.rrd").stat().st_size > 0
        rep = json.loads((d / "report.json").read_text())
        reports[row["recording"], row["set"]] = rep
        # per-job numbers are the report's, exactly
        assert row["metrics"]["thermal.correct_rate"] == rep["detection"]["thermal"]["correct_rate"]
        assert row["metrics"]["thermal.fps"] == rep["detection"]["thermal"]["fps"]
        for src in ("thermal", "fused"):
            for ax in "xyz":
                assert row["metrics"][f"{src}.mae_{ax}_mm"] == rep["position_mae_mm"][src][ax]
                assert row["metrics"][f"{src}.mae_{ax}_pct"] == rep["position_pct"][src][ax]
        assert row["metrics"]["rgb.correct_rate"] is None  # RGB not processed
    assert len(reports) == 6
    # statistics across the three recordings, recomputed from the reports
    for name in ("geo", "paper_L"):
        for key, path in (("thermal.mae_x_mm", ("position_mae_mm", "thermal", "x")),
                          ("fused.mae_z_mm", ("position_mae_mm", "fused", "z")),
                          ("thermal.correct_rate", ("detection", "thermal", "correct_rate"))):
            vals = np.array([reports[r, name][path[0]][path[1]][path[2]] for r in ("flight11", "flight12", "flight14")])
            st = s["per_set"][name][key]
            assert st["n"] == 3
            assert st["mean"] == pytest.approx(vals.mean(), rel=1e-12)
            assert st["std"] == pytest.approx(vals.std(ddof=1), rel=1e-9, abs=1e-12)
            assert (st["min"], st["max"]) == (vals.min(), vals.max())
    # the sets really differ: the paper's L formula changes the thermal range estimate (X is depth)
    geo_x, paper_x = s["per_set"]["geo"]["thermal.mae_x_mm"]["mean"], s["per_set"]["paper_L"]["thermal.mae_x_mm"]["mean"]
    assert geo_x != paper_x
    assert s["best"]["thermal.mae_x_mm"]["set"] == ("geo" if geo_x < paper_x else "paper_L")
    assert s["best"]["thermal.mae_x_mm"]["recordings"] == 3
    assert all(reports[r, "paper_L"]["method"] == "paper" for r in ("flight11", "flight12", "flight14"))
    for f in ("summary.md", "summary_detection.png", "summary_mae.png"):
        assert (out / f).stat().st_size > 0
    assert "| flight12 | paper_L |" in (out / "summary.md").read_text()


def test_batch_job_equals_a_direct_run(batch, recordings, sweep_file, tmp_path) -> None:
    """A job's report carries the same numbers as run_recording with the same params, outside Ray."""
    from uav_replay.app.session import RunOutputs, run_recording

    out, _, _ = batch
    params = load_sweep(sweep_file, base=BASE)[1].params
    direct = run_recording(recordings[1], params=params, progress=False,
                           outputs=RunOutputs(rrd=tmp_path / "x.rrd", report_dir=None, images=False)).summary
    rep = json.loads((out / "flight12" / "paper_L" / "report.json").read_text())
    assert rep["position_mae_mm"] == direct["position_mae_mm"]
    assert rep["detection"]["thermal"]["correct_rate"] == direct["detection"]["thermal"]["correct_rate"]
    assert rep["frames"] == direct["frames"] == {"rgb": 0, "thermal": direct["frames"]["thermal"]}


def test_failing_job_is_retried_once_and_recorded(batch, corrupt) -> None:
    out, _, second = batch
    failed = json.loads((out / "failed.json").read_text())["failed"]
    assert sorted(f["set"] for f in failed) == ["geo", "paper_L"]
    for f in failed:
        assert f["recording"] == str(corrupt) and f["recording_name"] == "corrupt"
        assert f["attempts"] == 2  # the first try and one retry, in this batch run
        assert f["error"].startswith("ReplayError: ") and "not an MCAP file" in f["error"]
    assert "failed corrupt/geo after 2 attempt(s)" in second.stdout
    assert not (out / "corrupt").exists()  # nothing that looks finished, not even an empty folder
    assert "## Failed jobs" in (out / "summary.md").read_text()


# -- sweeps and small parts (no Ray) -----------------------------------------------------------
def test_sweep_sets_override_the_base(tmp_path) -> None:
    w = tmp_path / "w.pt"
    w.write_bytes(b"x")
    p = tmp_path / "s.toml"
    p.write_text('[[set]]\nname = "a"\n[[set]]\nname = "night+"\niso_threshold = 2000\nweights = "w.pt"\n'
                 'every = 2\n[set.thermal]\nmin_contrast = 9\n[set.lidar]\nmin_points = 6\n')
    a, b = load_sweep(p, base=BASE)
    assert (a.name, a.params) == ("a", BASE)
    assert b.params.modality.iso_threshold == 2000.0 and b.params.modality.band_iso == 1000.0
    assert b.params.weights == str(w) and b.params.every == 2 and b.params.cameras == ("thermal",)
    assert b.params.thermal.min_contrast == 9.0 and isinstance(b.params.thermal.min_contrast, float)
    assert b.params.lidar.min_points == 6
    assert apply_overrides(BASE, {"lidar_length": "paper"}).lidar.length_formula == "paper"


@pytest.mark.parametrize("text, msg", [
    ('[[set]]\nname = "a"\nisothreshold = 3\n', "unknown key 'isothreshold'"),
    ('[[set]]\nname = "a"\nmethod = "magic"\n', "method: expected 'geometric' or 'paper'"),
    ('[[set]]\nname = "a"\n[set.thermal]\nnope = 1\n', "[thermal] has no key 'nope'"),
    ('[[set]]\nname = "a"\n[set.lidar]\nmin_points = "ten"\n', "lidar.min_points: expected a int"),
    ('[[set]]\nname = "a"\n[[set]]\nname = "a"\n', "appears twice"),
    ('[[set]]\nname = "../x"\n', "expected a name"),
    ('[[set]]\nname = "a"\nweights = "missing.pt"\n', "expected an existing file"),
    ('name = "a"\n', "unknown top-level key 'name'"),
    ('[[set]\n', "not valid TOML"),
])
def test_bad_sweep_is_a_usage_error(tmp_path, text: str, msg: str) -> None:
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(UsageError) as e:
        load_sweep(p, base=BASE)
    assert msg in str(e.value)


def test_cli_rejects_a_bad_sweep_with_exit_2(tmp_path, recordings, capsys) -> None:
    from uav_replay.cli.main import main

    p = tmp_path / "s.toml"
    p.write_text('[[set]]\nname = "a"\ncolour = "red"\n')
    assert main(["batch", str(recordings[0]), "-o", str(tmp_path / "o"), "--sweep", str(p)]) == 2
    assert "unknown key 'colour'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_recording_names_are_unique_folders(tmp_path) -> None:
    assert recording_names([tmp_path / "a" / "f.mcap", tmp_path / "b" / "g.mcap"]) == ["f", "g"]
    assert recording_names([tmp_path / "a" / "f.mcap", tmp_path / "b" / "f.mcap"]) == ["a_f", "b_f"]
    with pytest.raises(UsageError, match="given twice"):
        recording_names([tmp_path / "f.mcap", tmp_path / "f.mcap"])


def test_aggregate_known_answer(tmp_path) -> None:
    """Two sets x three recordings of hand-made reports: mean, sample std, best over common recordings."""
    sets = (ParamSet("a", {}, BASE), ParamSet("b", {"method": "paper"}, BASE))
    vals = {"a": [100.0, 200.0, 300.0], "b": [150.0, 150.0, None]}  # b has no result on r2
    jobs = []
    for si, s in enumerate(sets):
        for ri in range(3):
            job = BatchJob(f"/r{ri}.mcap", f"r{ri}", s.name, BASE, str(tmp_path))
            jobs.append(job)
            v = vals[s.name][ri]
            if v is None:
                continue
            job.out_dir.mkdir(parents=True)
            (job.out_dir / "run.rrd").write_bytes(b"")
            (job.out_dir / "report.json").write_text(json.dumps(
                {"detection": {"thermal": {"correct_rate": 0.5 + 0.1 * ri, "fps": 10.0}},
                 "position_mae_mm": {"fused": {"x": v, "y": None, "z": float("nan")}}}))
    s = aggregate(sorted(jobs, key=lambda j: j.recording_name), sets)
    a = s["per_set"]["a"]["fused.mae_x_mm"]
    assert (a["mean"], a["std"], a["n"]) == (200.0, 100.0, 3)
    b = s["per_set"]["b"]["fused.mae_x_mm"]
    assert (b["mean"], b["std"], b["n"]) == (150.0, 0.0, 2)
    # over r0, r1 (common): a = 150, b = 150 -> tie, first set listed wins
    assert s["best"]["fused.mae_x_mm"] == {"set": "a", "mean": 150.0, "recordings": 2, "better": "lower",
                                           "tied": ["a", "b"]}
    assert s["per_set"]["a"]["fused.mae_z_mm"]["n"] == 0 and s["best"]["fused.mae_z_mm"] is None  # NaN -> None
    assert s["best"]["thermal.correct_rate"]["mean"] == pytest.approx(0.55)
    assert s["jobs"] == {"total": 6, "finished": 5, "failed": 0}
    md = summary_markdown(s)
    assert "| r2 | b | not finished |" in md and "tie: a, b" in md
    assert set(job_metrics({})) == set(METRICS) and all(v is None for v in job_metrics({}).values())


def test_options_are_keyword_only(tmp_path) -> None:
    with pytest.raises(TypeError):
        run_batch([tmp_path / "x.mcap"], tmp_path, None)  # type: ignore[misc]
    with pytest.raises(TypeError):
        load_sweep(tmp_path / "s.toml", BASE)  # type: ignore[misc]


def test_bad_batch_arguments(tmp_path, recordings) -> None:
    with pytest.raises(UsageError, match="--workers"):
        run_batch([recordings[0]], tmp_path, workers=0)
    with pytest.raises(UsageError, match="--cpus-per-job"):
        run_batch([recordings[0]], tmp_path, cpus_per_job=0)
    with pytest.raises(UsageError, match="at least one recording"):
        run_batch([], tmp_path)
    with pytest.raises(ReplayError, match="not found"):
        run_batch([tmp_path / "nope.mcap"], tmp_path)
