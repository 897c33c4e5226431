"""The local-contrast thermal method (``ThermalParams(method="local")``) on synthetic outdoor frames."""

import numpy as np
import pytest

from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline import thermal as th
from uav_replay.pipeline.thermal import ThermalParams, clip_params, detect_thermal
from uav_replay.pipeline.thermal_track import ThermalTracker

LOCAL = ThermalParams(method=th.METHOD_LOCAL)


def _sky(rng: np.random.Generator, *, drone_xy=None, trees: bool = True) -> np.ndarray:
    """320 x 256 outdoor frame: sky darkening towards the horizon, a bright busy tree line, a
    small drone (optional, airframe 16 x 8 px: a warm body with four hot motors at its corners).

    :returns: ``(256, 320)`` uint8; the drone's airframe is ``[x, y, x + 16, y + 8]`` px.
    """
    img = np.linspace(100, 70, 256)[:, None] + np.zeros((1, 320)) + rng.normal(0, 1.5, (256, 320))
    if trees:
        img[190:230] = 150 + 60 * (rng.random((40, 320)) > 0.5)  # trunks and gaps, very warm
        img[230:] = 120 + rng.normal(0, 4, (26, 320))  # the field
    if drone_xy is not None:
        x, y = drone_xy
        img[y + 2:y + 6, x + 3:x + 13] = 150  # body
        for mx, my in ((x, y), (x + 13, y), (x, y + 5), (x + 13, y + 5)):
            img[my:my + 3, mx:mx + 3] = 230  # motors: hot spots apart from each other
    return np.clip(img, 0, 255).astype(np.uint8)


def test_local_boxes_the_whole_airframe_beside_a_busy_tree_line():
    rng = np.random.default_rng(1)
    img = _sky(rng, drone_xy=(150, 80))
    truth = np.array([150, 80, 166, 88], float)
    res = detect_thermal(img, params=LOCAL)
    assert len(res.boxes_xyxy_px) == 1  # motors and body: one box
    assert box_iou_xyxy(res.box_xyxy_px, truth)[0, 0] > 0.8
    # the grown mask holds the body between the motors, not only the hot spots
    assert res.mask[84, 158] and not res.mask[70, 158]


def test_local_gives_nothing_on_sky_and_trees_alone():
    rng = np.random.default_rng(2)
    for _ in range(5):
        res = detect_thermal(_sky(rng), params=LOCAL)
        assert res.box_xyxy_px is None and res.boxes_xyxy_px.shape == (0, 4)


def test_clip_margin_is_added_around_the_grown_box():
    rng = np.random.default_rng(3)
    img = _sky(rng, drone_xy=(100, 60), trees=False)
    plain = detect_thermal(img, params=ThermalParams(method=th.METHOD_LOCAL, local_min_contrast=100.0))
    clip = detect_thermal(img, params=clip_params())
    mx, my = th.CLIP_BOX_MARGIN_PX
    np.testing.assert_allclose(clip.box_xyxy_px, plain.box_xyxy_px + np.array([-mx / 2, -my / 2, mx / 2, my / 2]))


def test_local_rejects_a_faint_blob_and_a_large_one():
    rng = np.random.default_rng(4)
    img = _sky(rng, trees=False)
    img[50:58, 50:66] = np.clip(img[50:58, 50:66].astype(int) + 40, 0, 255).astype(np.uint8)  # faint: contrast 40
    img[120:170, 150:250] = 220  # large warm region (5000 px > clip max_area_px 600)
    res = detect_thermal(img, params=clip_params())
    assert res.box_xyxy_px is None
    reasons = {r for c in res.candidates for r in c.reasons}
    assert th.REJECT_CONTRAST in reasons and th.REJECT_AREA_LARGE in reasons


def test_local_roi_keeps_full_frame_coordinates():
    rng = np.random.default_rng(5)
    img = _sky(rng, drone_xy=(200, 40))
    full = detect_thermal(img, params=LOCAL)
    win = detect_thermal(img, params=LOCAL, roi_xyxy=np.array([170, 10, 250, 90]))
    np.testing.assert_allclose(win.box_xyxy_px, full.box_xyxy_px, atol=1.0)


def test_tracker_follows_a_moving_drone_over_the_tree_line():
    rng = np.random.default_rng(6)
    tr = ThermalTracker(params=LOCAL)
    hits = 0
    for k in range(60):
        x, y = 40 + 3 * k, 120 + (k % 10)
        out = tr.step(_sky(rng, drone_xy=(x, y)), dt_s=1 / 30)
        box = out.track.box_xyxy_px
        hits += box is not None and box_iou_xyxy(box, np.array([x, y, x + 16, y + 8], float))[0, 0] >= 0.5
    assert hits >= 54  # all but the first frames (birth needs 2 hits) and a few of 60


def test_local_params_are_checked():
    with pytest.raises(ValueError):
        ThermalParams(method="otsu")
    with pytest.raises(ValueError):
        ThermalParams(local_median_cells=4)
    with pytest.raises(ValueError):
        ThermalParams(local_grow_frac=1.5)
    with pytest.raises(TypeError):
        ThermalTracker(ThermalParams())  # type: ignore[misc]
