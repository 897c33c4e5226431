"""Bundles: interpolated poses against a known path, ISO / truth / scan matching, windows, counts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tests.replay.timing_data import T0_NS, Faults, drone_position, drone_yaw, write_timed_recording
from uav_replay.replay.clock import ClockOverride, estimate_clock
from uav_replay.replay.source import open_source
from uav_replay.replay.sync import interpolate_pose, iter_bundles
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import TransformRecord

# known latency floors make the corrected clock exact (no identifiability bias)
FLOORS = {"iphone": ClockOverride(latency_floor_ms=12.0), "flir": ClockOverride(latency_floor_ms=8.0),
          "hokuyo": ClockOverride(latency_floor_ms=2.0)}


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("sync") / "s.mcap"
    faults = Faults(gaps={Role.LIDAR: [(1.0, 1.5)]})
    write_timed_recording(path, duration_s=3.0, seed=2, faults=faults)
    with open_source(path) as src:
        clock = estimate_clock(src, overrides=FLOORS)
        stream = iter_bundles(src, clock=clock)
        bundles = list(stream)
    return path, clock, bundles, stream.stats


def test_every_frame_is_bundled_on_the_host_clock(rec):
    _, _, bundles, stats = rec
    assert stats.frames == {"rgb": 180, "thermal": 90}
    for b in bundles:
        period = 1e9 / (60 if b.camera == "rgb" else 30)
        k = round((b.t_ns - T0_NS) / period)
        assert abs(b.t_ns - (T0_NS + k * period)) < 0.5e6  # capture time within 0.5 ms


def test_poses_are_interpolated_at_frame_time(rec):
    _, _, bundles, _ = rec
    inside = [b for b in bundles if b.T_world_drone is not None]
    assert len(inside) >= len(bundles) - 2
    for b in inside:
        t_s = (b.t_ns - T0_NS) * 1e-9
        # the path is linear in x and z; y = sin(t) deviates from its chord by < 1.3e-5 m at 100 Hz
        assert np.abs(b.T_world_drone.translation_m - drone_position(t_s)).max() < 2e-5
        yaw = Rotation.from_quat(b.T_world_drone.rotation_xyzw).as_euler("xyz")[2]
        assert yaw == pytest.approx(drone_yaw(t_s), abs=1e-4)
        assert b.T_world_rig.translation_m[2] == pytest.approx(1.2)


def test_iso_truth_and_scan_matching(rec):
    _, clock, bundles, stats = rec
    rgb = [b for b in bundles if b.camera == "rgb"]
    for b in rgb:
        assert b.exposure.stamp_ns == b.stamp_ns and b.iso == b.truth.boxes[0].x_min + 100  # same frame index
    assert stats.without_iso == {} and stats.without_truth == {"thermal": 90}
    for b in bundles:
        if b.scan is not None:
            assert abs(b.scan_dt_ns) <= 12_500_000
            assert b.scan_dt_ns == clock.to_host_ns("hokuyo", b.scan.stamp_ns) - b.t_ns
    lost = [b for b in bundles if 1.0 + 0.02 <= (b.t_ns - T0_NS) * 1e-9 < 1.5 - 0.02]
    assert lost and all(b.scan is None for b in lost)
    assert sum(stats.without_scan.values()) >= len(lost)
    assert all(b.camera_info is not None for b in rgb) and all(b.tf_static is not None for b in bundles)


def test_window_reads_context_from_before_it(rec):
    path, clock, bundles, _ = rec
    lo, hi = T0_NS + 2_000_000_000, T0_NS + 2_500_000_000
    with open_source(path) as src:
        win = list(iter_bundles(src, clock=clock, start_ns=lo, end_ns=hi, cameras=("rgb",)))
    expected = [b for b in bundles if b.camera == "rgb" and lo <= b.log_time_ns < hi]
    assert [b.stamp_ns for b in win] == [b.stamp_ns for b in expected]
    assert all(w.iso == e.iso and w.scan_dt_ns == e.scan_dt_ns for w, e in zip(win, expected))
    assert np.allclose(win[0].T_world_drone.translation_m, expected[0].T_world_drone.translation_m)
    assert win[0].camera_info is not None and win[0].tf_static is not None


def test_interpolate_pose_edges():
    a = TransformRecord(0, "world", "phantom", np.zeros(3), np.array([0.0, 0, 0, 1]))
    b = TransformRecord(10, "world", "phantom", np.array([1.0, 2.0, 3.0]),
                        Rotation.from_euler("z", 1.0).as_quat())
    s = [(0, a), (10, b)]
    mid = interpolate_pose(s, 5)
    assert np.allclose(mid.translation_m, [0.5, 1.0, 1.5])
    assert Rotation.from_quat(mid.rotation_xyzw).as_euler("xyz")[2] == pytest.approx(0.5)
    assert interpolate_pose(s, -1) is None and interpolate_pose(s, 11) is None
    assert interpolate_pose(s, 5, max_gap_ns=5) is None and interpolate_pose([], 0) is None
    assert interpolate_pose(s, 10).stamp_ns == 10


def test_unknown_camera_and_keyword_only(rec):
    path, clock, _, _ = rec
    with open_source(path) as src:
        with pytest.raises(ValueError, match="unknown camera"):
            iter_bundles(src, clock=clock, cameras=("ir",))
        with pytest.raises(TypeError):
            iter_bundles(src, clock)  # type: ignore[misc]


def test_slerp_matches_scipy_on_random_pairs_including_opposite_signs_and_near_equal():
    from scipy.spatial.transform import Rotation, Slerp

    from uav_replay.replay.sync import slerp_xyzw

    rng = np.random.default_rng(5)
    pairs = [(rng.normal(size=4), rng.normal(size=4)) for _ in range(200)]
    q = rng.normal(size=4)
    pairs += [(q, q + 1e-7), (q, -q * 2.0)]  # nearly equal; the same rotation with the other sign
    for a, b in pairs:
        u = float(rng.uniform())
        ref = Slerp([0.0, 1.0], Rotation.from_quat([a, b]))(u).as_matrix()
        got = Rotation.from_quat(slerp_xyzw(a, b, u)).as_matrix()
        np.testing.assert_allclose(got, ref, atol=1e-9)
