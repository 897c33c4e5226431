"""Box tracker: follows a moving box, coasts through misses, gates outliers, dies, births."""

import numpy as np
import pytest

from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerParams


def _box(cx, cy, w=40.0, h=24.0):
    return np.array([[cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]])


def test_follows_a_moving_box_and_learns_its_velocity():
    tr = BoxTracker(TrackerParams(birth_hits=2))
    dt, v = 1 / 30, 90.0  # px/s
    outs = [tr.step(TrackerInput(dt, _box(100 + v * dt * k, 200), np.array([0.9]))) for k in range(60)]
    assert outs[0].born and outs[0].box_xyxy_px is None and not outs[0].confirmed
    assert outs[1].confirmed and outs[1].track_id == outs[0].track_id == 1
    last = outs[-1]
    np.testing.assert_allclose(last.box_xyxy_px, _box(100 + v * dt * 59, 200)[0], atol=1.0)
    assert abs(last.x_post[4] - v) < 5.0 and abs(last.x_post[5]) < 5.0
    assert last.P_prior.shape == (8, 8) and last.P_post[0, 0] < last.P_prior[0, 0]


def test_coasts_through_misses_then_dies():
    tr = BoxTracker(TrackerParams(birth_hits=1, max_misses=3))
    dt, v = 0.1, 50.0
    for k in range(20):
        tr.step(TrackerInput(dt, _box(100 + v * dt * k, 200), np.array([1.0])))
    coast = [tr.predict_only(dt) for _ in range(3)]
    assert all(o.coasting and o.box_xyxy_px is not None for o in coast)
    # the coasted box keeps moving at the learnt velocity: 3 steps of 5 px beyond the last box
    np.testing.assert_allclose(coast[-1].box_xyxy_px, _box(100 + v * dt * 22, 200)[0], atol=1.0)
    assert coast[-1].P_prior[0, 0] > coast[0].P_prior[0, 0]
    dead = tr.predict_only(dt)
    assert dead.died and dead.box_xyxy_px is None and dead.track_id is None and not tr.has_track


def test_gate_rejects_a_far_detection_and_chooses_the_consistent_one():
    tr = BoxTracker(TrackerParams(birth_hits=1))
    for k in range(10):
        tr.step(TrackerInput(1 / 30, _box(300 + k, 200), np.array([1.0])))
    out = tr.step(TrackerInput(1 / 30, np.vstack([_box(600, 50), _box(310, 200)]), np.array([1.0, 0.6])))
    assert out.chosen_index == 1
    assert out.mahalanobis_d2[0] > 1000 and out.mahalanobis_d2[1] < 10
    only_far = tr.step(TrackerInput(1 / 30, _box(600, 50), np.array([1.0])))
    assert only_far.chosen_index == -1 and only_far.coasting and only_far.misses == 1


def test_new_track_gets_a_new_id_and_empty_input_keeps_shapes():
    tr = BoxTracker(TrackerParams(birth_hits=1, max_misses=0))
    a = tr.step(TrackerInput(0.1, _box(100, 100), np.array([1.0])))
    b = tr.step(TrackerInput(0.1, _box(500, 400), np.array([1.0])))  # outside the gate: old dies, new born
    assert b.died and b.born and b.track_id == a.track_id + 1
    e = BoxTracker().step(TrackerInput(0.1))
    assert e.box_xyxy_px is None and e.mahalanobis_d2.shape == (0,) and e.chosen_index == -1
    assert BoxTracker().step(TrackerInput(0.1)).track_id is None  # ids are per instance
    with pytest.raises(ValueError):
        tr.step(TrackerInput(-1.0))
    with pytest.raises(ValueError):
        tr.step(TrackerInput(0.1, _box(1, 1), np.zeros(2)))
