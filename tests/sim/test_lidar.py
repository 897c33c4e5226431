import numpy as np
import pytest

from uav_replay.geometry import make_T
from uav_replay.sim.hall import default_hall
from uav_replay.sim.lidar import LidarModel
from uav_replay.sim.rig import build_rig
from uav_replay.sim.scenario import LidarParams

FAR = make_T(np.eye(3), [9.0, 3.0, 3.5])  # drone far out of the scan plane


@pytest.fixture(scope="module")
def lidar():
    return LidarModel(default_hall(), build_rig(), LidarParams())


def test_beam_layout_and_plane(lidar):
    assert len(lidar.angles_rad) == 721
    assert np.rad2deg(lidar.angles_rad[[0, 360, 720]]) == pytest.approx([-90.0, 0.0, 90.0])
    assert lidar.plane_z_m == pytest.approx(1.25)


def test_static_ranges_have_known_answers(lidar):
    r = lidar.true_ranges(FAR)
    assert r[360] == pytest.approx(10.0 - 0.08)        # straight ahead: far wall
    assert r[720] == pytest.approx(4.0)                # +90 deg: left wall
    assert r[0] == pytest.approx(4.0)                  # -90 deg: right wall
    door = np.rad2deg(lidar.angles_rad[np.isinf(r) | (r > 30)])
    assert door.min() > 5.0 and door.max() < 13.0 and len(door) > 20   # the open doorway
    # the pillar (6, 2, r 0.2) is seen at atan2(2, 5.92)
    k = int(round(np.rad2deg(np.arctan2(2.0, 6.0 - 0.08)) / 0.25)) + 360
    assert r[k] == pytest.approx(np.hypot(5.92, 2.0) - 0.2, abs=0.01)


def test_drone_in_plane_is_seen_with_its_body_cross_section(lidar):
    T = make_T(np.eye(3), [3.0, 0.0, 1.25])
    r = lidar.true_ranges(T)
    assert r[360] == pytest.approx(3.0 - 0.08 - 0.125, abs=1e-6)    # front of the body shell
    hit = np.nonzero(r < 3.5)[0]
    width = 2 * 2.92 * np.tan(np.deg2rad((hit.max() - hit.min()) * 0.25 / 2))
    assert 0.15 < width < 0.45                                    # shell plus arms, not rotor discs
    above = lidar.true_ranges(make_T(np.eye(3), [3.0, 0.0, 1.6]))
    assert np.array_equal(above, lidar.true_ranges(FAR))          # out of the plane: not seen


def test_scan_conventions(lidar):
    s = lidar.scan(FAR, np.random.default_rng(0), stamp_ns=5, frame_id="hokuyo")
    r = s.ranges_m
    assert r.dtype == np.float32 and len(r) == 721 and s.range_max_m == 30.0
    assert np.isposinf(r).sum() > 20                      # doorway: +inf past range_max
    finite = np.isfinite(r)
    err = r[finite] - lidar.true_ranges(FAR)[finite]
    assert np.abs(err).max() < 0.08 and 0.005 < err.std() < 0.03
    assert s.angle_increment_rad == pytest.approx(np.deg2rad(0.25))
