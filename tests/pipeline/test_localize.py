"""Localisation: a box of known size at known depth back-projects to the known point."""

import numpy as np
import pytest

from uav_replay.geometry import R_BODY_OPTICAL, intrinsics_from_fov, make_T, project, transform_points, invert_T
from uav_replay.pipeline.localize import (AssociationParams, DroneSize, FusionFilter, FusionMeasurement,
                                          LocalizeParams, PaperCalibration, WidthCalibration, WidthCalibrationParams,
                                          associate_cluster, finite_difference_velocity, localize_geometric,
                                          localize_paper, remove_motion_blur, shape_ratio)

K = intrinsics_from_fov(640, 512, np.deg2rad(45.0))
# Camera 1.2 m above the world origin looking along +x (optical z = world x).
T_WORLD_CAM = make_T(R_BODY_OPTICAL, [0.0, 0.0, 1.2])
DRONE = DroneSize(width_m=0.3, height_m=0.15)


def _box_of(p_world, drone=DRONE):
    """The box of a body of the drone's width and height at ``p_world``: the images of its
    extreme points across the line of sight (horizontally and vertically), around the centre's image."""
    p_cam = transform_points(invert_T(T_WORLD_CAM), p_world)[0]
    (u, v), = project(K, p_cam[None])[0]
    x, y = p_cam[0] / p_cam[2], p_cam[1] / p_cam[2]
    across_h = np.array([1.0, 0.0, -x]) / np.hypot(1.0, x)  # horizontal, perpendicular to the ray
    across_v = np.array([0.0, 1.0, -y]) / np.hypot(1.0, y)
    ends_h = project(K, np.array([p_cam - across_h * drone.width_m / 2, p_cam + across_h * drone.width_m / 2]))[0]
    ends_v = project(K, np.array([p_cam - across_v * drone.height_m / 2, p_cam + across_v * drone.height_m / 2]))[0]
    w, h = ends_h[1, 0] - ends_h[0, 0], ends_v[1, 1] - ends_v[0, 1]
    return np.array([u - w / 2, v - h / 2, u + w / 2, v + h / 2])


def test_known_box_at_known_depth_back_projects_to_the_point():
    p = np.array([5.0, 0.7, 1.6])
    est = localize_geometric(_box_of(p), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE)
    assert est.range_source == "size"
    np.testing.assert_allclose(est.position_world_m, p, atol=1e-4)  # to the box's second-order perspective
    assert est.depth_m == pytest.approx(5.0, abs=1e-4)
    mean = localize_geometric(_box_of(p), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE,
                              params=LocalizeParams(size_from="mean"))
    np.testing.assert_allclose(mean.position_world_m, p, atol=1e-4)


def test_a_box_off_the_optical_axis_is_wider_and_the_range_allows_for_it():
    # 20 degrees off the axis the body looks sqrt(1 + tan^2) = 6.4 % wider than at the centre
    p = np.array([5.0, 5.0 * np.tan(np.deg2rad(20.0)), 1.2])
    est = localize_geometric(_box_of(p), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE)
    assert est.depth_m == pytest.approx(5.0, abs=1e-3)
    naive = localize_geometric(_box_of(p), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE,
                               params=LocalizeParams(oblique=False))
    assert naive.depth_m == pytest.approx(5.0 * np.cos(np.deg2rad(20.0)), rel=1e-3)  # 6 % short


def test_a_box_of_the_drone_s_proportions_has_its_shape_and_a_partial_one_does_not():
    for p in (np.array([5.0, 0.7, 1.6]), np.array([4.0, 4.0 * np.tan(np.deg2rad(20.0)), 0.6])):
        box = _box_of(p)
        q = shape_ratio(box, K=K, drone=DRONE)
        assert q == pytest.approx(1.0, abs=2e-3)  # off the axis too
        assert LocalizeParams().accepts_shape(q)
        c, w, h = (box[:2] + box[2:]) / 2, box[2] - box[0], box[3] - box[1]
        # the motors alone: a fifth of the width, half the height -> 0.4x the drone's proportions
        motors = np.r_[c - [w / 10, h / 4], c + [w / 10, h / 4]]
        q = shape_ratio(motors, K=K, drone=DRONE)
        assert q == pytest.approx(0.4, rel=1e-2)
        assert not LocalizeParams().accepts_shape(q)
        assert LocalizeParams(max_shape_ratio=None).accepts_shape(q)
        # a quarter wider (the heading turning the rotors side-on) is still the drone
        wide = np.r_[c - [w * 0.625, h / 2], c + [w * 0.625, h / 2]]
        q = shape_ratio(wide, K=K, drone=DRONE)
        assert q == pytest.approx(1.25, rel=1e-2)
        assert LocalizeParams().accepts_shape(q) and LocalizeParams().accepts_shape(1 / q)
        assert not LocalizeParams(max_shape_ratio=1.2).accepts_shape(q)
    with pytest.raises(ValueError, match="max_shape_ratio"):
        LocalizeParams(max_shape_ratio=0.8)


def test_box_centre_below_the_tracked_origin_is_corrected():
    p = np.array([5.0, 0.7, 1.6])  # the tracked origin; the box's centre is 42 mm below it
    hanging = DroneSize(width_m=0.3, height_m=0.15, centre_up_m=-0.042)
    est = localize_geometric(_box_of(p - [0, 0, 0.042]), K=K, T_world_cam=T_WORLD_CAM, drone=hanging)
    np.testing.assert_allclose(est.position_world_m, p, atol=1e-4)
    np.testing.assert_allclose(transform_points(T_WORLD_CAM, est.position_cam_m)[0], p, atol=1e-4)
    plain = localize_geometric(_box_of(p - [0, 0, 0.042]), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE)
    assert plain.position_world_m[2] == pytest.approx(p[2] - 0.042, abs=1e-4)  # without it: too low


def test_motion_blur_is_taken_off_the_box():
    blurred = np.array([100.0, 50.0, 160.0, 80.0])  # 60 x 30 px, the drone moving 600 px/s to the right
    sharp = remove_motion_blur(blurred, np.array([-600.0, 0.0]), 1 / 60)  # 10 px of smear, either direction
    np.testing.assert_allclose(sharp, [105.0, 50.0, 155.0, 80.0])
    np.testing.assert_allclose(remove_motion_blur(blurred, np.array([1e5, 1e5]), 0.01), [115, 57.5, 145, 72.5])
    np.testing.assert_allclose(remove_motion_blur(blurred, np.array([600.0, 0.0]), 0.0), blurred)  # no shutter time


def test_width_calibration_learns_the_apparent_width_from_lidar_sightings():
    cal = WidthCalibration(0.30, WidthCalibrationParams(window=4, min_samples=3))
    seen = DroneSize(width_m=0.36, height_m=0.15)  # the drone looks wider than configured
    for i, x in enumerate([4.0, 5.0, 6.0]):
        p = np.array([x, 0.2 * i, 1.2])
        assert cal.width_m == 0.30  # the configured width until min_samples sightings
        est = localize_geometric(_box_of(p, seen), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE, lidar_point_world_m=p,
                                 params=LocalizeParams(lidar_surface_offset_m=0.0))
        cal.observe(est, K)
        cal.observe(localize_geometric(_box_of(p, seen), K=K, T_world_cam=T_WORLD_CAM, drone=DRONE), K)  # no lidar
    assert cal.samples == 3 and cal.width_m == pytest.approx(0.36, rel=1e-4)  # seen off the axis, too
    q = np.array([7.0, -0.4, 1.5])  # out of the plane: range from size with the learnt width is right
    est = localize_geometric(_box_of(q, seen), K=K, T_world_cam=T_WORLD_CAM, drone=DroneSize(cal.width_m, 0.15))
    np.testing.assert_allclose(est.position_world_m, q, atol=1e-3)


def test_lidar_range_is_used_in_plane_and_ignored_off_the_ray():
    p = np.array([4.0, -0.5, 1.2])
    box = _box_of(p, DroneSize(0.6, 0.3))   # wrong size: the lidar range must win
    est = localize_geometric(box, K=K, T_world_cam=T_WORLD_CAM, drone=DRONE, lidar_point_world_m=p,
                             params=LocalizeParams(lidar_surface_offset_m=0.0))
    assert est.range_source == "lidar" and est.ray_miss_m < 1e-9
    np.testing.assert_allclose(est.position_world_m, p, atol=1e-9)
    far = localize_geometric(box, K=K, T_world_cam=T_WORLD_CAM, drone=DRONE, lidar_point_world_m=p + [0, 2.0, 0])
    assert far.range_source == "size" and far.ray_miss_m > 1.0


def test_paper_method_chain():
    # in plane: D from the lidar, scale L / l
    box = np.array([340.0, 236.0, 380.0, 260.0])  # centre (360, 248), width 40 px
    cal = PaperCalibration.from_crossing(D_m=4.0, L_m=0.3, box_xyxy_px=box)
    assert (cal.D_c_m, cal.l_c_px, cal.L_c_m) == (4.0, 40.0, 0.3)
    est = localize_paper(box, K=K, T_world_cam=T_WORLD_CAM, calibration=cal, lidar_D_m=4.0, lidar_L_m=0.3)
    np.testing.assert_allclose(est.C_P_px, [40.0, -8.0])
    np.testing.assert_allclose(est.C_R_m, [40 * 0.3 / 40, -8 * 0.3 / 40])
    assert est.in_plane and est.D_m == 4.0
    np.testing.assert_allclose(est.position_world_m, [4.0, -0.3, 1.2 + 0.06])
    # out of plane, half the box width: twice the calibration distance
    small = np.array([350.0, 242.0, 370.0, 254.0])
    out = localize_paper(small, K=K, T_world_cam=T_WORLD_CAM, calibration=cal)
    assert not out.in_plane and out.D_m == pytest.approx(8.0) and out.L_m == 0.3


def test_fusion_filter_smooths_and_estimates_velocity():
    rng = np.random.default_rng(0)
    ff = FusionFilter()
    v = np.array([1.0, -0.5, 0.2])
    dt = 1 / 30
    errs = []
    for k in range(150):
        truth = np.array([3.0, 0.0, 1.5]) + v * dt * k
        meas = [FusionMeasurement(truth + rng.normal(0, 0.08, 3), "rgb")]
        if k % 2 == 0:
            meas.append(FusionMeasurement(truth + rng.normal(0, 0.05, 3), "lidar"))
        out = ff.step(dt, meas)
        errs.append(np.linalg.norm(out.position_world_m - truth))
    assert np.mean(errs[50:]) < 0.06            # below the single-measurement noise (~0.13 m)
    np.testing.assert_allclose(out.velocity_world_m_s, v, atol=0.25)
    assert out.n_updates == 2 or out.n_updates == 1
    coast = ff.step(dt)
    assert coast.n_updates == 0 and coast.P_post[0, 0] > out.P_post[0, 0]
    with pytest.raises(ValueError):
        ff.step(dt, [FusionMeasurement(np.zeros(3), "sonar")])


def test_finite_difference_velocity():
    np.testing.assert_allclose(finite_difference_velocity([0, 0, 0], 0, [1, 2, 3], 500_000_000), [2, 4, 6])
    with pytest.raises(ValueError):
        finite_difference_velocity([0, 0, 0], 5, [1, 1, 1], 5)
    with pytest.raises(ValueError):
        DroneSize(0.0, 0.1)


# The lidar 0.2 m below the camera, its plane level (lidar frame = world axes, origin at z 1.0).
T_WORLD_LIDAR = make_T(np.eye(3), [0.0, 0.0, 1.0])


def _associate(box, centres, lengths, **kw):
    return associate_cluster(box, K=K, T_world_cam=T_WORLD_CAM, T_world_lidar=T_WORLD_LIDAR, drone=DRONE,
                             centres_world_m=np.asarray(centres, float).reshape(-1, 3),
                             lengths_m=np.asarray(lengths, float), beam_increment_rad=np.deg2rad(0.25),
                             localize=LocalizeParams(lidar_surface_offset_m=0.0), **kw)


def test_a_cluster_is_the_drones_only_when_it_agrees_with_the_camera():
    p = np.array([5.0, 0.3, 1.0])  # in the lidar plane
    box = _box_of(p)
    a = _associate(box, [p], [0.25])
    assert a.index == 0 and a.reason == "" and a.size_range_m == pytest.approx(np.linalg.norm(p - [0, 0, 1.2]), rel=1e-3)
    # of several that agree, the one closest in range; a wall behind it and a person beside it do not count
    o = np.array([0.0, 0.0, 1.2])  # the camera
    wall, person, near = o + 1.6 * (p - o), p + [0, 1.5, 0], p + [0.15, 0.05, 0]
    assert _associate(box, [wall, person, near, p], [4.0, 0.45, 0.2, 0.25]).index == 3
    assert _associate(box, [wall], [4.0]).reason == "range"
    assert _associate(box, [person], [0.45]).reason == "bearing"
    assert _associate(box, [p], [1.5]).reason == "extent"  # on the ray at the right range, but 1.5 m long
    assert _associate(box, [], []).reason == "no cluster"


def test_no_cluster_when_the_cameras_range_puts_the_drone_out_of_the_plane():
    q = np.array([5.0, 0.3, 2.2])  # 1.2 m above the lidar plane: whatever the scan holds is not the drone
    a = _associate(_box_of(q), [[5.0, 0.3, 1.0]], [0.25])
    assert a.index == -1 and a.reason == "plane"
    # 0.2 m below the plane at the range from size, but the ray descends: within that range's
    # error (k sigma) the drone may be in the plane (so the clusters are looked at)
    near = np.array([5.0, 0.3, 0.8])
    assert _associate(_box_of(near), [[5.0, 0.3, 1.0]], [0.25]).reason not in ("plane", "")
    assert _associate(_box_of(near), [[5.0, 0.3, 1.0]], [0.25], params=AssociationParams(k_sigma=0.5)).reason == "plane"


def test_the_range_gate_widens_with_the_size_uncertainty():
    p = np.array([5.0, 0.3, 1.0])
    box = _box_of(p)
    o = np.array([0.0, 0.0, 1.2])
    behind = o + 1.2 * (p - o)  # 20 % further along the ray
    assert _associate(box, [behind], [0.25]).index == 0  # within 3 sigma (5.5 % and 2 px on a 46 px box)
    tight = AssociationParams(size_range_rel_std=0.01, box_px_std=0.5)
    assert _associate(box, [behind], [0.25], params=tight).reason == "range"


def test_a_cluster_that_came_from_off_the_ray_is_not_the_drone():
    from uav_replay.pipeline.lidar import ClusterHistory

    p = np.array([5.0, 0.3, 1.0])
    box = _box_of(p)
    hist = ClusterHistory()
    person = p + [0.0, 1.0, 0.0]
    for step in range(11):  # a person walks into the line of sight, 0.1 m a scan
        hist.step([person - [0.0, 0.1 * step, 0.0]])
        a = _associate(box, [person - [0.0, 0.1 * step, 0.0]], [0.25], seen_off_ray=hist.seen_off_ray)
        hist.mark(a.off_ray)
    assert a.index == -1 and a.reason == "history"  # on the ray now, but it walked in from the side
    hist.step(np.zeros((0, 3)))  # the person gone: every chain ends
    assert len(hist.seen_off_ray) == 0
    hist.step([p])  # the drone's own cluster, appearing where the camera sees it
    assert not hist.seen_off_ray[0] and _associate(box, [p], [0.25], seen_off_ray=hist.seen_off_ray).index == 0
