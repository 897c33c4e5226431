"""Lidar background, clustering and the two length formulas on scans with known answers."""

import numpy as np
import pytest

from uav_replay.pipeline.lidar import LidarBackground, LidarParams, segment_scan

ANGLES = np.deg2rad(np.linspace(-90.0, 90.0, 721))
INC = np.deg2rad(0.25)


def _learnt(rng, n=40, wall=8.0):
    bg = LidarBackground(721)
    for _ in range(n):
        bg.observe(wall + rng.normal(0, 0.04, 721))
    assert bg.ready
    return bg


def test_cluster_of_known_np_d_and_l():
    rng = np.random.default_rng(0)
    bg = _learnt(rng)
    r = 8.0 + rng.normal(0, 0.04, 721)
    r[400:416] = 4.0                    # N_p = 16 beams at D = 4 m
    r[10], r[20] = np.nan, np.inf       # invalid and out-of-range returns are never foreground
    res = segment_scan(r, ANGLES, background=bg)
    assert len(res.clusters) == 1
    c = res.clusters[0]
    assert (c.first_beam, c.last_beam, c.n_points) == (400, 415, 16)
    assert c.mean_range_m == pytest.approx(4.0)
    assert c.length_m == pytest.approx(2 * 4.0 * np.tan(15 * INC / 2))
    assert c.length_paper_m == pytest.approx(2 * 4.0 * np.tan(np.deg2rad(16 / 4)))
    assert c.length_paper_m / c.length_m == pytest.approx(2.13, abs=0.01)  # the paper's ~2x fault
    mid = np.mean(ANGLES[400:416])
    np.testing.assert_allclose(c.centre_lidar_m[:2], [4 * np.mean(np.cos(ANGLES[400:416])),
                                                      4 * np.mean(np.sin(ANGLES[400:416]))], atol=1e-9)
    assert c.bearing_rad == pytest.approx(mid)
    assert res.foreground_mask.sum() == 16 and not res.valid_mask[10] and not res.valid_mask[20]
    paper = segment_scan(r, ANGLES, background=bg, params=LidarParams(length_formula="paper"))
    assert paper.clusters[0].length_m == pytest.approx(c.length_paper_m)


def test_small_clusters_dropped_and_range_jumps_split():
    rng = np.random.default_rng(1)
    bg = _learnt(rng)
    r = 8.0 + rng.normal(0, 0.04, 721)
    r[100:109] = 3.0                    # 9 beams: under the paper's 10
    r[300:315] = 3.0
    r[315:330] = 5.0                    # adjacent but 2 m further: a second object
    res = segment_scan(r, ANGLES, background=bg)
    assert res.n_dropped_small == 1
    assert [(c.first_beam, c.n_points) for c in res.clusters] == [(300, 15), (315, 15)]
    assert segment_scan(r, ANGLES, background=bg, params=LidarParams(min_points=5)).n_dropped_small == 0


def test_background_ignores_a_passing_drone_and_follows_slowly():
    rng = np.random.default_rng(2)
    bg = LidarBackground(721)
    for k in range(40):
        r = 6.0 + rng.normal(0, 0.04, 721)
        r[200 + k * 5:215 + k * 5] = 3.0   # drone moves across while learning
        bg.observe(r)
    assert np.nanmax(np.abs(bg.ranges_m - 6.0)) < 0.2
    empty = segment_scan(6.0 + rng.normal(0, 0.04, 721), ANGLES, background=bg)
    assert empty.clusters == () and empty.foreground_mask.sum() == 0
    before = bg.ranges_m[0]
    bg.observe(np.full(721, 7.0), empty.foreground_mask)
    assert bg.ranges_m[0] == pytest.approx(before + 0.01 * (7.0 - before))


def test_shape_errors():
    bg = LidarBackground(721)
    with pytest.raises(ValueError):
        bg.observe(np.zeros(10))
    with pytest.raises(ValueError):
        LidarParams(length_formula="other")


def test_scan_ranges_follow_the_messages_own_limits():
    from uav_replay.pipeline.lidar import scan_ranges_m

    raw = np.array([0.001, 0.0, 0.02, 0.5, 59.0, 61.0, np.nan, np.inf], np.float32)
    r = scan_ranges_m(raw, range_min_m=0.023, range_max_m=60.0)  # a UTM-30LX's driver: 0.001 m = no echo
    assert np.isnan(r[:3]).all() and np.isnan(r[6])
    assert r[3] == pytest.approx(0.5) and r[4] == pytest.approx(59.0) and r[5] == np.inf and r[7] == np.inf
    unset = scan_ranges_m(raw, range_min_m=0.0, range_max_m=0.0)  # no limits stated: only negatives go
    assert unset[5] == pytest.approx(61.0) and unset[0] == pytest.approx(0.001)
    assert raw[0] == np.float32(0.001)  # the message's array is left as it was
