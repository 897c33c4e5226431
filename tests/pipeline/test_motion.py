"""Motion-based offset estimation on synthetic tracks with known lags."""

import numpy as np
import pytest

from uav_replay.geometry import make_T
from uav_replay.pipeline.motion import (MotionParams, estimate_motion_offset, fraction_inside, project_box_centres_px,
                                        project_points_px, refuse_unfollowed)


def _ref(t_s: np.ndarray) -> np.ndarray:
    """A drone crossing the image on a wavy path (px)."""
    return np.stack([320 + 150 * np.sin(1.3 * t_s), 256 + 60 * np.sin(2.1 * t_s + 0.4)], axis=1)


def _case(offset_ms: float, rng: np.random.Generator, *, noise_px=0.8, outliers=0, n=120, rate=30.0):
    ref_t = np.arange(0, 4.0, 0.01)  # VICON 100 Hz
    cap = np.arange(0.3, 0.3 + n / rate, 1 / rate)  # capture times (host clock)
    meas = _ref(cap) + np.array([2.0, -5.0]) + rng.normal(0, noise_px, (len(cap), 2))
    if outliers:
        idx = rng.choice(len(cap), outliers, replace=False)
        meas[idx] += rng.uniform(-80, 80, (outliers, 2))
    stamps = np.round((cap + offset_ms / 1e3) * 1e9).astype(np.int64)
    return stamps, meas, np.round(ref_t * 1e9).astype(np.int64), _ref(ref_t)


@pytest.mark.parametrize("offset_ms", [-150.0, -12.5, 0.0, 7.3, 180.0])
def test_recovers_injected_offset_with_bias_and_noise(offset_ms):
    r = estimate_motion_offset(*_case(offset_ms, np.random.default_rng(1)))
    assert r.ok and not r.at_bound
    assert abs(r.offset_ns - offset_ms * 1e6) <= 3 * r.precision_ns  # within 3 sigma (sigma ~0.5 ms)
    np.testing.assert_allclose(r.bias, [2.0, -5.0], atol=0.5)
    assert 0.2e6 < r.precision_ns < 1e6 and r.residual_rms == pytest.approx(0.8 * np.sqrt(2), rel=0.3)


def test_outliers_do_not_move_the_estimate():
    r = estimate_motion_offset(*_case(25.0, np.random.default_rng(2), outliers=20))
    assert r.ok and abs(r.offset_ns - 25e6) <= 3 * r.precision_ns < 2.5e6
    assert r.inliers <= r.samples - 15


def test_precision_reflects_noise():
    lo = estimate_motion_offset(*_case(10.0, np.random.default_rng(3), noise_px=0.3))
    hi = estimate_motion_offset(*_case(10.0, np.random.default_rng(3), noise_px=3.0))
    assert hi.precision_ns == pytest.approx(10 * lo.precision_ns, rel=0.3)
    # the estimate's actual scatter over seeds agrees with the reported precision
    errs = [estimate_motion_offset(*_case(10.0, np.random.default_rng(s), noise_px=3.0)).offset_ns / 1e6 - 10.0
            for s in range(20)]
    assert np.std(errs) == pytest.approx(hi.precision_ns / 1e6, rel=0.6)


def test_an_optimum_at_the_search_bound_is_no_estimate():
    r = estimate_motion_offset(*_case(150.0, np.random.default_rng(4)),
                               params=MotionParams(min_lag_ms=-50, max_lag_ms=50))
    assert r.at_bound and not r.ok and r.offset_ns == 0 and r.precision_ns == float("inf")
    assert "search bound (+50 ms)" in r.reason and "no estimate" in r.reason
    low = estimate_motion_offset(*_case(-150.0, np.random.default_rng(4)),
                                 params=MotionParams(min_lag_ms=-50, max_lag_ms=50))
    assert not low.ok and "(-50 ms)" in low.reason
    inside = estimate_motion_offset(*_case(30.0, np.random.default_rng(4)),
                                    params=MotionParams(min_lag_ms=-50, max_lag_ms=50))
    assert inside.ok and not inside.at_bound


def test_fraction_inside_counts_points_in_their_boxes():
    boxes = np.array([[0, 0, 10, 10], [0, 0, 10, 10], [np.nan] * 4, [50, 50, 51, 51]], float)
    pts = np.array([[5, 5], [11, 5], [5, 5], [53, 50]], float)
    # inside; outside; drone not in view; a 1 px box grown to +-4 px half size
    assert fraction_inside(pts, boxes) == pytest.approx(0.5)
    assert fraction_inside(np.zeros((0, 2)), np.zeros((0, 4))) == 0.0
    with pytest.raises(ValueError, match="one box per point"):
        fraction_inside(pts, boxes[:2])


def test_a_track_that_does_not_follow_the_truth_is_refused():
    r = estimate_motion_offset(*_case(10.0, np.random.default_rng(4)))
    assert r.ok
    kept = refuse_unfollowed(r, 0.9)
    assert kept.ok and kept.offset_ns == r.offset_ns and kept.follow_fraction == 0.9
    refused = refuse_unfollowed(r, 0.1)
    assert not refused.ok and refused.offset_ns == 0 and "10 % of its samples" in refused.reason
    assert refuse_unfollowed(r, 0.1, params=MotionParams(min_follow_fraction=0.0)).ok


def test_too_few_samples_or_no_motion_gives_no_estimate():
    st, m, rt, rv = _case(0.0, np.random.default_rng(5), n=5)
    r = estimate_motion_offset(st, m, rt, rv)
    assert not r.ok and "at least" in r.reason and r.precision_ns == np.inf
    st, m, rt, _ = _case(0.0, np.random.default_rng(5))
    still = np.tile([320.0, 256.0], (len(rt), 1))
    r = estimate_motion_offset(st, np.tile([320.0, 256.0], (len(st), 1)), rt, still)
    assert not r.ok and "still" in r.reason


def test_input_checks_and_keyword_only():
    st, m, rt, rv = _case(0.0, np.random.default_rng(6))
    with pytest.raises(ValueError):
        estimate_motion_offset(st, m, rt, rv[:, :1])
    with pytest.raises(ValueError):
        estimate_motion_offset(st, m, rt[::-1], rv)
    with pytest.raises(TypeError):
        estimate_motion_offset(st, m, rt, rv, MotionParams())  # type: ignore[misc]
    with pytest.raises(ValueError):
        MotionParams(min_lag_ms=10, max_lag_ms=-10)


def test_projection_known_answers():
    K = np.array([[500.0, 0, 320], [0, 500.0, 256], [0, 0, 1]])
    T = np.eye(4)  # camera at the world origin, looking along world z
    uv = project_points_px(np.array([[0.0, 0, 2], [1.0, -0.5, 5], [0, 0, -1]]), K=K, T_world_cam=T)
    np.testing.assert_allclose(uv[:2], [[320, 256], [420, 206]])
    assert np.isnan(uv[2]).all()
    # a box centred on the optical axis projects to a centred box
    c = project_box_centres_px(make_T(np.eye(3), [0.0, 0, 4])[None], half_extents_m=[0.2, 0.2, 0.1], K=K, T_world_cam=T)
    np.testing.assert_allclose(c, [[320, 256]], atol=1e-9)


def test_bias_linear_in_a_basis_is_absorbed():
    # The box centre sits 0.1 m off the body origin: the bias grows with the image scale f / z,
    # which changes as the drone approaches; a constant bias aliases that into the lag.
    rng = np.random.default_rng(7)
    ref_t = np.arange(0, 4.0, 0.01)
    scale = lambda t: 100.0 + 60.0 * t  # px per m, approaching
    cap = np.arange(0.3, 3.7, 1 / 30)
    off_ms = 20.0
    meas = _ref(cap) + 0.1 * scale(cap)[:, None] * np.array([1.0, 0.5]) + rng.normal(0, 0.3, (len(cap), 2))
    st = np.round((cap + off_ms / 1e3) * 1e9).astype(np.int64)
    rt = np.round(ref_t * 1e9).astype(np.int64)
    with_basis = estimate_motion_offset(st, meas, rt, _ref(ref_t), ref_basis=scale(ref_t)[:, None])
    constant = estimate_motion_offset(st, meas, rt, _ref(ref_t))
    assert abs(with_basis.offset_ns / 1e6 - off_ms) <= max(3 * with_basis.precision_ns / 1e6, 0.3)
    assert abs(constant.offset_ns / 1e6 - off_ms) > abs(with_basis.offset_ns / 1e6 - off_ms) + 1.0
    with pytest.raises(ValueError):
        estimate_motion_offset(st, meas, rt, _ref(ref_t), ref_basis=np.ones((3, 1)))


def test_a_round_airframe_projects_to_the_same_centre_whatever_its_heading():
    from scipy.spatial.transform import Rotation

    K = np.array([[800.0, 0, 320], [0, 800.0, 256], [0, 0, 1]])
    T_world_cam = make_T(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), [0.0, 0.0, 1.0])  # looking along +x
    poses = []
    for yaw in np.deg2rad([0.0, 20.0, 45.0, 70.0]):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
        T[:3, 3] = [4.0, 0.8, 1.3]
        poses.append(T)
    half = np.array([0.244, 0.244, 0.094])
    cyl = project_box_centres_px(np.array(poses), half_extents_m=half, K=K, T_world_cam=T_world_cam, shape="cylinder")
    box = project_box_centres_px(np.array(poses), half_extents_m=half, K=K, T_world_cam=T_world_cam)
    assert np.ptp(cyl[:, 0]) < 0.3  # px: the heading does not move a round body's box centre
    assert np.ptp(box[:, 0]) > 1.0  # a box's corners swing it by several px
    with pytest.raises(ValueError):
        project_box_centres_px(np.array(poses), half_extents_m=half, K=K, T_world_cam=T_world_cam, shape="sphere")


def test_an_empty_track_is_no_estimate_not_a_crash():
    t_ref = np.arange(0, 3_000_000_000, 10_000_000, dtype=np.int64)
    r = estimate_motion_offset(np.zeros(0, np.int64), np.zeros((0, 1)), t_ref, np.zeros((len(t_ref), 1)))
    assert not r.ok and "found 0" in r.reason
