import numpy as np
from scipy.spatial.transform import Rotation

from uav_replay.geometry import make_T, quat_from_T, quat_to_matrix


def test_quat_to_matrix_matches_scipy_for_random_and_unnormalised_quaternions():
    rng = np.random.default_rng(0)
    qs = rng.normal(size=(200, 4)) * rng.uniform(0.1, 10.0, size=(200, 1))  # any norm, any sign
    for q in qs:
        np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_quat_to_matrix_of_known_rotations():
    np.testing.assert_allclose(quat_to_matrix([0, 0, 0, 1]), np.eye(3), atol=1e-15)
    # 90 degrees about z: x -> y
    s = np.sqrt(0.5)
    np.testing.assert_allclose(quat_to_matrix([0, 0, s, s]) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_make_T_round_trips_through_quat_from_T():
    q = np.array([0.1, -0.3, 0.5, 0.8])
    q /= np.linalg.norm(q)
    T = make_T(q, [1.0, 2.0, 3.0])
    q2 = quat_from_T(T)
    assert np.allclose(q2, q) or np.allclose(q2, -q)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3])
