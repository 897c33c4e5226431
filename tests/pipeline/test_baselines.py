"""Baselines on synthetic frames: MOG2 finds a new blob, KCF follows a textured patch."""

import numpy as np

from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.baselines import KcfTracker, Mog2Detector


def test_mog2_largest_blob_box():
    rng = np.random.default_rng(0)
    det = Mog2Detector()
    for _ in range(30):
        det.step(rng.integers(0, 20, (120, 160), dtype=np.uint8))
    f = rng.integers(0, 20, (120, 160), dtype=np.uint8)
    f[30:40, 40:60] = 200
    f[80:83, 100:103] = 200
    r = det.step(f)
    np.testing.assert_allclose(r.box_xyxy_px, [40, 30, 60, 40])


def test_kcf_follows_a_moving_patch():
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 60, (240, 320, 3), dtype=np.uint8)
    patch = rng.integers(120, 255, (24, 40, 3), dtype=np.uint8)
    def frame(x):
        f = bg.copy()
        f[100:124, x:x + 40] = patch
        return f
    kcf = KcfTracker()
    assert kcf.step(frame(100)).box_xyxy_px is None  # not initialised
    kcf.init(frame(100), np.array([100, 100, 140, 124]))
    for k in range(1, 11):
        r = kcf.step(frame(100 + 2 * k))
    assert box_iou_xyxy(r.box_xyxy_px, np.array([120, 100, 160, 124]))[0, 0] > 0.7
