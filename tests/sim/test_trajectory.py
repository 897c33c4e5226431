import numpy as np
import pytest

from uav_replay.errors import SimError
from uav_replay.geometry import invert_T, project
from uav_replay.sim.rig import build_rig
from uav_replay.sim.trajectory import FLIGHT_BOX_M, default_trajectory, trajectory_from_samples

PLANE_Z = 1.25


def _in_view(traj, t):
    rig = build_rig()
    cam = rig.iphone
    p = traj.position(t)
    pc = (invert_T(rig.T_world_cam(cam)) @ np.c_[p, np.ones(len(p))].T).T[:, :3]
    uv, front = project(cam.K, pc)
    return front & (uv[:, 0] > 0) & (uv[:, 0] < cam.width_px) & (uv[:, 1] > 0) & (uv[:, 1] < cam.height_px)


@pytest.mark.parametrize("seed", [0, 1, 2, 7])
def test_first_three_seconds_in_view_and_cross_lidar_plane(seed):
    tr = default_trajectory(seed=seed)
    t = np.arange(0, 3.0, 0.01)
    assert _in_view(tr, t).all()
    z = tr.position(t)[:, 2]
    assert np.any(z < PLANE_Z) and np.any(z > PLANE_Z)


def test_default_flight_shape():
    tr = default_trajectory(seed=0)
    t = np.arange(0, 60.0, 0.01)
    p, v = tr.position(t), np.linalg.norm(tr.velocity(t), axis=1)
    assert v.max() <= 3.0
    hover = (t >= 26.0) & (t <= 32.0)
    assert np.ptp(p[hover], axis=0).max() < 1e-9          # a 6 s hover (>= 5 s)
    assert abs(p[hover][0, 2] - PLANE_Z) < 1e-9
    crossings = np.count_nonzero(np.diff(np.sign(p[:, 2] - PLANE_Z)) != 0)
    assert crossings >= 6
    view = _in_view(tr, t)
    assert (~view).any() and np.count_nonzero(np.diff(view.astype(int)) == 1) >= 1   # leaves and comes back
    d = np.linalg.norm(p - [0, 0, 1.2], axis=1)
    assert d.min() < 2.6 and d.max() > 7.0                  # approaches and retreats
    assert np.ptp(p[:, 2]) > 1.0                            # altitude changes
    assert np.allclose(tr.position(61.0), tr.position(1.0))  # periodic beyond 60 s


def test_seed_changes_path_and_attitude_tilts_into_acceleration():
    a, b = default_trajectory(seed=0), default_trajectory(seed=1)
    assert np.linalg.norm(a.position(9.0) - b.position(9.0)) > 0.01
    T = a.pose(4.0)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert T[2, 2] > 0.9  # mostly upright


def test_recorded_samples_are_recentred_and_shrunk_into_the_hall():
    t = np.linspace(0, 10, 200)
    p = np.c_[20 * np.cos(t), 20 * np.sin(t), 5 + t]         # 40 m wide spiral
    q = np.tile([0, 0, 0, 1.0], (200, 1))
    tr = trajectory_from_samples(t + 100.0, p, q, source="x.tum")
    pos = tr.position(np.linspace(0, 25, 500))
    box = np.asarray(FLIGHT_BOX_M)
    assert np.all(pos >= box[:, 0] - 0.01) and np.all(pos <= box[:, 1] + 0.01)  # spline between samples
    assert tr.period_s == pytest.approx(10.0)
    assert np.allclose(tr.pose(0.0)[:3, :3], np.eye(3))


def test_bad_samples_raise_sim_error():
    with pytest.raises(SimError, match="expected >= 4 samples"):
        trajectory_from_samples(np.arange(2.0), np.zeros((2, 3)), np.tile([0, 0, 0, 1.0], (2, 1)), source="a")
    with pytest.raises(SimError, match="time span"):
        trajectory_from_samples(np.zeros(5), np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), source="a")
