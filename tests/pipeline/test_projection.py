"""The drone's VICON pose projected into a camera: the hulls and the truth box they give."""

import numpy as np
import pytest

from uav_replay.geometry import R_BODY_OPTICAL, intrinsics_from_fov, make_T
from uav_replay.pipeline.projection import (PARTS, WARM_PARTS, DroneSizeModel, PartsHull, project_drone_box,
                                            truth_hulls)

K = intrinsics_from_fov(640, 512, np.deg2rad(45.0))


def _box(hull, distance_m=4.0):
    T_cam_drone = make_T(R_BODY_OPTICAL.T, [0.0, 0.0, distance_m])  # drone level, seen side-on
    return project_drone_box(K, np.zeros(5), T_cam_drone, hull, (640, 512))


def test_warm_parts_box_is_inside_the_airframe_box_and_narrower():
    full, _ = _box(DroneSizeModel())
    warm, vis = _box(PartsHull())
    assert vis == 1.0
    assert full[0] < warm[0] < warm[2] < full[2] and full[1] <= warm[1] < warm[3] < full[3]
    w_full, w_warm = (full[2] - full[0]) * 4.0 / K[0, 0], (warm[2] - warm[0]) * 4.0 / K[0, 0]
    # metres at 4 m: rotor tip to tip (0.49 m) vs motor to motor side-on (0.248 + a motor's 0.036)
    assert w_full == pytest.approx(0.49, abs=0.02) and w_warm == pytest.approx(0.284, abs=0.02)


def test_hulls_from_a_recordings_truth_metadata():
    h = truth_hulls({"thermal": {"warm_parts": ["motor", "body", "sky"]}, "drone": {"diagonal_m": 0.5}})
    assert h["thermal"] == PartsHull(("motor", "body")) and h["rgb"].diagonal_m == 0.5
    default = truth_hulls(None)
    assert default["thermal"] == PartsHull(WARM_PARTS) and default["rgb"] == DroneSizeModel()
    assert truth_hulls({"thermal": {"warm_parts": []}})["thermal"] == PartsHull()  # none named: the default
    assert PartsHull(PARTS).corners_m().shape[1] == 3
    with pytest.raises(ValueError, match="expected parts"):
        PartsHull(("wing",))


def test_behind_the_camera_or_outside_the_image_there_is_no_box():
    assert _box(DroneSizeModel(), distance_m=-3.0) == (None, 0.0)
    T_far_left = make_T(R_BODY_OPTICAL.T, [-40.0, 0.0, 4.0])
    assert project_drone_box(K, np.zeros(5), T_far_left, PartsHull(), (640, 512)) == (None, 0.0)
