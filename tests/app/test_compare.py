"""``app.compare`` / ``run --compare``: an A/B review on one replay, checked against separate runs."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from uav_replay.app.compare import (Disagreements, SharedDecodes, compare_frames, identical, load_compare,
                                    param_differences)
from uav_replay.app.runner import Runner, RunParams
from uav_replay.cli.main import main
from uav_replay.errors import UsageError
from uav_replay.replay.source import open_source
from uav_replay.viz import paths, readback

# every 2nd frame: both detectors, half the frames (the RGB detector dominates a test's time)
BOTH = RunParams(every=2)
THERMAL = RunParams(cameras=("thermal",))
# a thermal blob must cover 1500 px: the drone of the short recording is smaller most of the time
STRICT = replace(THERMAL, thermal=replace(THERMAL.thermal, min_area_px=1500))


def _outcome(fr) -> tuple:
    """What a frame's result says, rounded (equal runs must give equal outcomes)."""
    r = lambda v: None if v is None else tuple(np.round(np.asarray(v, float), 6))  # noqa: E731
    trk = fr.track.box_xyxy_px if fr.track is not None else None
    return (fr.camera, fr.index, r(fr.detection_xyxy_px), round(fr.detection_score, 6), r(fr.position_m),
            r(fr.fused_m), r(trk), fr.modality.modality if fr.modality else None)


def _alone(rec, params):
    with open_source(rec) as src:
        runner = Runner(src, params=params)
        return [_outcome(f) for f in runner.frames_iter()], runner.summary(recording="x")


def _pairs(rec, a, b):
    with open_source(rec) as src:
        shared = SharedDecodes()
        ra, rb = Runner(src, params=a, decodes=shared), Runner(src, params=b, decodes=shared)
        found = Disagreements()
        out = [(fa, fb, d) for fa, fb, d in compare_frames(ra, rb, found=found)]
        return out, found, ra.summary(recording="x"), rb.summary(recording="x"), shared.decoded


def _figures(s) -> dict:
    return {"detection": {m: {k: v for k, v in d.items() if k != "fps"} for m, d in s["detection"].items()},
            "mae": s["position_mae_mm"], "not_localized": s["not_localized"], "frames": s["frames"]}


def test_identical_settings_give_no_disagreement_and_the_figures_of_a_run_alone(sim_recording) -> None:
    alone, summary = _alone(sim_recording, BOTH)
    pairs, found, sa, sb, decoded = _pairs(sim_recording, BOTH, identical(BOTH).params)
    assert [_outcome(a) for a, _, _ in pairs] == alone  # sharing decodes changed nothing for A
    assert [_outcome(b) for _, b, _ in pairs] == alone
    assert found.events == [] and all(d is None for _, _, d in pairs)
    assert _figures(sa) == _figures(sb) == _figures(summary)
    assert {c for c, *_ in alone} == {"rgb", "thermal"}
    assert decoded <= len(pairs) * 2  # each frame decoded once (at most once more at a reduced size)


def test_a_deliberate_change_is_found_exactly_where_the_outcomes_change(sim_recording) -> None:
    a_alone, _ = _alone(sim_recording, THERMAL)
    b_alone, sb_alone = _alone(sim_recording, STRICT)
    pairs, found, _, sb, _ = _pairs(sim_recording, THERMAL, STRICT)
    assert [_outcome(b) for _, b, _ in pairs] == b_alone and [_outcome(a) for a, _, _ in pairs] == a_alone
    assert _figures(sb) == _figures(sb_alone)
    differ = {(a[0], a[1]) for a, b in zip(a_alone, b_alone) if (a[2] is None) != (b[2] is None)}
    listed = {(d.camera, d.index) for d in found.events if "detection" in d.kinds}
    assert differ and listed == differ
    # every frame listed differs in an outcome of the separate runs, and every such frame is listed
    changed = {(a[0], a[1]) for a, b in zip(a_alone, b_alone) if a[2:] != b[2:]}
    assert {(d.camera, d.index) for d in found.events} <= changed
    assert found.by_kind["detection"] == len(differ)


def test_run_compare_logs_both_trees_marks_disagreements_and_reports_both(sim_recording, tmp_path, capsys) -> None:
    b_toml = tmp_path / "strict.toml"
    b_toml.write_text("[thermal]\nmin_area_px = 1500\n[compare]\nmax_position_m = 0.3\n")
    out = tmp_path / "ab.rrd"
    assert main(["run", str(sim_recording), "-o", str(out), "--cameras", "thermal", "--no-progress",
                 "--compare", str(b_toml)]) == 0
    printed = capsys.readouterr().out
    rep = json.loads((tmp_path / "ab_report" / "report.json").read_text())
    cmp = rep["compare"]
    name = cmp["b"]["name"]
    assert name == "B_thermal.min_area_px-1500" and cmp["b"]["changed"] == ["thermal.min_area_px: 20 -> 1500"]
    assert cmp["thresholds"] == {"min_iou": 0.5, "max_position_m": 0.3}
    dis = cmp["disagreements"]
    assert dis["count"] > 0 and dis["count"] == len(dis["list"]) and f"A/B disagree on {dis['count']} of" in printed
    row = cmp["a_vs_b"]["detection.thermal.correct_rate"]
    assert row["a"] == rep["detection"]["thermal"]["correct_rate"] and row["b"] < row["a"]
    assert row["b"] == cmp["b"]["summary"]["detection"]["thermal"]["correct_rate"]
    md = (tmp_path / "ab_report" / "report.md").read_text()
    assert f"## A/B: A = the run's settings, B = {name}" in md and "### Disagreements" in md
    assert (tmp_path / "ab_report" / "ab_error.png").stat().st_size > 10_000
    # the .rrd: A's tree as in a single run, B's boxes under A's image, one log row per disagreement
    ents = {e.lstrip("/") for e in readback.entity_paths(out)}
    assert paths.boxes_path("thermal", "detection") in ents
    assert paths.boxes_path("thermal", "detection", name) in ents
    assert paths.estimate_path("thermal", name) in ents and paths.error_path("thermal", "x", name) in ents
    t_log, texts = readback.column(out, paths.COMPARE_LOG, "TextLog:text")
    assert len(texts) == dis["count"] and all(t[0].startswith("A/B differ (") for t in texts)
    first = dis["list"][0]
    assert f"thermal frame {first['frame']}" in texts[0][0]
    t_lane, lane = readback.column(out, paths.disagreement_lane_path("detection"), "Scalars:scalars")
    assert len(t_lane) == dis["by_kind"]["detection"] and {v[0] for v in lane} == {1.0}  # lane 1 of 5
    _, lane = readback.column(out, paths.disagreement_lane_path("position"), "Scalars:scalars")
    assert {v[0] for v in lane} == {4.0}
    assert readback.has_blueprint(out)


def test_frame_compare_dumps_both(sim_recording, tmp_path, capsys) -> None:
    b_toml = tmp_path / "strict.toml"
    b_toml.write_text('name = "strict"\n[thermal]\nmin_area_px = 1500\n')
    out = tmp_path / "dbg"
    assert main(["frame", str(sim_recording), "--index", "20", "--stream", "thermal", "--cameras", "thermal",
                 "-o", str(out), "--compare", str(b_toml)]) == 0
    a, b = json.loads((out / "frame.json").read_text()), json.loads((out / "strict" / "frame.json").read_text())
    assert a["index"] == b["index"] == 20
    printed = capsys.readouterr().out
    assert "B: thermal frame 20" in printed and "A/B: " in printed
    assert paths.boxes_path("thermal", "detection", "strict") in {e.lstrip("/") for e in readback.entity_paths(out / "frame.rrd")}


@pytest.mark.parametrize("text, says", [
    ("[thermal]\nno_such = 1\n", "[thermal] has no key 'no_such'"),
    ("colour = 3\n", "unknown key 'colour'"),
    ("[thermal]\nmin_contrast = 35.0\n", "found none (A and B would be equal)"),
    ("every = 2\n", "every changes which frames are replayed"),
    ("[compare]\nmin_iou = 2.0\n", "0 < min_iou <= 1"),
    ("[compare]\ncolour = 1\n", "[compare] has no key 'colour'"),
    ('name = "A"\n[thermal]\nmin_area_px = 99\n', "other than 'A'"),
    ("[thermal\n", "comparison"),
])
def test_bad_comparison_files_are_one_line_exit_2(sim_recording, tmp_path, capsys, text, says) -> None:
    b_toml = tmp_path / "b.toml"
    b_toml.write_text(text)
    with pytest.raises(UsageError, match=None):
        load_compare(b_toml, base=THERMAL)
    code = main(["run", str(sim_recording), "-o", str(tmp_path / "x.rrd"), "--cameras", "thermal", "--no-progress",
                 "--compare", str(b_toml)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and says in err, err
    assert not (tmp_path / "x.rrd").exists()


def test_weights_of_another_architecture_exit_6_before_any_work(sim_recording, tmp_path, capsys) -> None:
    import torch

    from uav_replay.pipeline.rgb import RgbArch, build_model, make_weights_payload

    bad = tmp_path / "other.pt"
    torch.save(make_weights_payload(RgbArch(), build_model(RgbArch(feature_channels=64)).state_dict()), bad)
    code = main(["run", str(sim_recording), "-o", str(tmp_path / "x.rrd"), "--no-progress", "--compare-weights", str(bad)])
    err = capsys.readouterr().err
    assert code == 6 and err.count("\n") == 1 and "do not fit the architecture" in err
    assert not (tmp_path / "x.rrd").exists()


def test_differences_are_listed_by_dotted_key() -> None:
    b = replace(THERMAL, method="paper", thermal=replace(THERMAL.thermal, min_area_px=30))
    assert param_differences(THERMAL, b) == [("method", "geometric", "paper"), ("thermal.min_area_px", 20, 30)]
