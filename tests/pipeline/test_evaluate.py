"""Evaluation sums on hand-made numbers."""

import numpy as np
import pytest

from uav_replay.pipeline.evaluate import Evaluator


def test_position_mae_extent_and_rmse():
    ev = Evaluator()
    truth = [np.array([0.0, 0.0, 0.0]), np.array([2.0, 1.0, 0.5])]
    errs = [np.array([0.1, -0.02, 0.0]), np.array([-0.3, 0.04, 0.2])]
    for t, e in zip(truth, errs):
        ev.add_position(t + e, t, R_cam_world=np.eye(3), segments=("lit",))
    d = ev.to_dict()
    pw = d["position_world"]
    assert pw["mae_mm"]["x"] == pytest.approx(200.0) and pw["mae_mm"]["y"] == pytest.approx(30.0)
    assert pw["mae_mm"]["z"] == pytest.approx(100.0)
    assert pw["extent_m"] == pytest.approx({"x": 2.0, "y": 1.0, "z": 0.5})
    assert pw["mae_pct_of_extent"]["x"] == pytest.approx(10.0) and pw["mae_pct_of_extent"]["z"] == pytest.approx(20.0)
    rmse = np.sqrt((0.1 ** 2 + 0.02 ** 2 + 0.3 ** 2 + 0.04 ** 2 + 0.2 ** 2) / 2) * 1000
    assert d["ape_rmse_mm"] == pytest.approx(rmse)
    assert d["position_camera"]["mae_mm"]["depth"] == pytest.approx(100.0)
    assert d["segments"]["lit"]["position_world"]["n"] == 2


def test_detection_rates_false_positives_velocity_and_stages():
    ev = Evaluator()
    t = np.array([10.0, 10.0, 20.0, 20.0])
    assert ev.add_detection(t, 0.9, t, segments=("dark",))                       # correct
    assert not ev.add_detection(t + 8, 0.5, t)                                   # IoU 0.05: FP
    assert not ev.add_detection(None, 0.0, t)                                    # miss
    assert not ev.add_detection(t, 0.7, None)                                    # FP, not visible
    ev.add_detection(None, 0.0, None)
    ev.add_velocity([1.0, 0.0, 0.0], [0.5, 0.0, 0.0])
    ev.add_stage_time("thermal", 0.002)
    ev.add_stage_time("thermal", 0.004)
    d = ev.to_dict()
    det = d["detection"]
    assert (det["frames"], det["visible_frames"], det["correct"], det["false_positives"]) == (5, 3, 1, 2)
    assert det["correct_rate"] == pytest.approx(1 / 3)
    assert det["average_score"] == pytest.approx((0.9 + 0.5 + 0.7) / 3)
    assert det["false_positives_per_1000_frames"] == pytest.approx(400.0)
    assert d["segments"]["dark"]["detection"]["correct_rate"] == 1.0
    assert d["velocity"]["mae_m_s"]["x"] == pytest.approx(0.5)
    assert d["stages"]["thermal"]["fps"] == pytest.approx(2 / 0.006)
