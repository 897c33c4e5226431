"""Evaluation that holds on real recordings (issue #18): truth from VICON when a recording has no
truth boxes, one line per evaluation that cannot be made, and a lidar that gives the range only
when a cluster agrees with the camera. Simulated recordings, with streams dropped or replaced."""

from __future__ import annotations

import pytest

from tests.foreign_scans import replace_scans
from tests.helpers import copy_without
from uav_replay.app.runner import TRUTH_BOXES, TRUTH_VICON, RunParams
from uav_replay.app.session import RunOutputs, run_recording
from uav_replay.viz import paths, readback

TRUTH_TOPICS = ["/truth/iphone/boxes", "/truth/flir/boxes"]
BOTH = RunParams(cameras=("rgb", "thermal"))
THERMAL = RunParams(cameras=("thermal",))


def _truth_times(rrd, cam: str) -> set[int]:
    times, values = readback.column(rrd, paths.boxes_path(cam, "truth"), "Boxes2D:half_sizes")
    return {t for t, v in zip(times, values) if v}


@pytest.fixture(scope="module")
def with_and_without_truth(sim_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    vicon_only = copy_without(sim_recording, out / "vicon_only.mcap", drop_topics=TRUTH_TOPICS)
    boxes = run_recording(sim_recording, params=BOTH, outputs=RunOutputs(out / "b.rrd", None), progress=False)
    vicon = run_recording(vicon_only, params=BOTH, outputs=RunOutputs(out / "v.rrd", out / "rep"), progress=False)
    return boxes, vicon, out


def test_without_truth_boxes_the_projected_vicon_gives_the_same_rates(with_and_without_truth) -> None:
    boxes, vicon, _ = with_and_without_truth
    for cam in ("rgb", "thermal"):
        assert boxes.summary["truth"][cam]["source"] == TRUTH_BOXES
        assert vicon.summary["truth"][cam]["source"] == TRUTH_VICON and vicon.summary["truth"][cam]["frames"] > 50
        b, v = boxes.summary["detection"][cam], vicon.summary["detection"][cam]
        assert v["correct_rate"] is not None and b["correct_rate"] > 0.9, cam
        assert abs(v["correct_rate"] - b["correct_rate"]) <= 0.03, (cam, v["correct_rate"], b["correct_rate"])
        assert v["false_positives_per_1000_frames"] <= b["false_positives_per_1000_frames"] + 30.0
        assert abs(v["visible_frames"] - b["visible_frames"]) <= 2
    assert vicon.summary["evaluation_not_made"] == []


def test_the_review_draws_the_projected_truth_box_where_the_drone_is_in_view(with_and_without_truth) -> None:
    boxes, vicon, out = with_and_without_truth
    for cam in ("rgb", "thermal"):
        want, got = _truth_times(boxes.rrd, cam), _truth_times(vicon.rrd, cam)
        assert len(want) > 50 and len(want ^ got) <= 2, cam  # at most a frame at the edge of the view
    md = (out / "rep" / "report.md").read_text()
    assert "## Truth used" in md and "VICON pose projected" in md


def test_no_vicon_the_report_says_which_evaluation_was_not_made(sim_recording, tmp_path) -> None:
    rec = copy_without(sim_recording, tmp_path / "novicon.mcap",
                       drop_topics=TRUTH_TOPICS + ["/vicon/phantom/phantom", "/vicon/rig/rig"])
    res = run_recording(rec, params=THERMAL, outputs=RunOutputs(None, tmp_path / "rep"), progress=False)
    s = res.summary
    assert s["detection"]["thermal"]["correct_rate"] is None and s["truth"]["thermal"]["source"] is None
    lines = s["evaluation_not_made"]
    assert lines == ["thermal detection not evaluated: the recording has no truth boxes (/truth/flir/boxes) and "
                     "no VICON drone pose (/vicon/phantom/phantom)",
                     "thermal position not evaluated: the recording has no VICON drone pose (/vicon/phantom/phantom)"]
    md = (tmp_path / "rep" / "report.md").read_text()
    assert all(f"- {line}" in md for line in lines)


def test_no_calibration_the_report_says_so(sim_recording, tmp_path) -> None:
    rec = copy_without(sim_recording, tmp_path / "nocal.mcap", drop_topics=TRUTH_TOPICS + ["/flir/camera_info"])
    res = run_recording(rec, params=RunParams(cameras=("thermal",), end_s=1.0), outputs=RunOutputs(None, None),
                        progress=False)
    lines = res.summary["evaluation_not_made"]
    assert len(lines) == 2 and all("no calibration for the thermal camera" in x for x in lines), lines
    assert "found no CameraInfo" in lines[0] and lines[1].startswith("thermal position not estimated")


def test_scans_of_another_place_give_no_range(sim_recording, tmp_path) -> None:
    """The lidar stream replaced by a UTM-30LX's scans of an office with people (the drone not in
    them): no depth worse than the camera's own, and the report counts where each range came from."""
    office = replace_scans(sim_recording, tmp_path / "office.mcap")
    no_lidar = copy_without(sim_recording, tmp_path / "nolidar.mcap", drop_topics=["/hokuyo/scan"])
    runs = {name: run_recording(rec, params=THERMAL, outputs=RunOutputs(None, None), progress=False).summary
            for name, rec in (("own", sim_recording), ("office", office), ("camera", no_lidar))}
    depth = {k: s["position_mae_mm"]["thermal"]["z"] for k, s in runs.items()}
    assert depth["office"] <= depth["camera"] * 1.02 + 1.0 and depth["office"] <= 300.0, depth
    office_src = runs["office"]["range_source"]["thermal"]
    assert office_src["lidar"] <= 1 and office_src["camera"] > 50 and sum(office_src["lidar_refused"].values()) > 10
    own = runs["own"]["range_source"]["thermal"]
    assert own["lidar"] > 0  # the simulated scanner does see the drone: its clusters are still taken
    assert runs["camera"]["range_source"]["thermal"]["lidar"] == 0
