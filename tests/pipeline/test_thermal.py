"""Thermal detector on synthetic frames with known answers."""

import numpy as np
import pytest

from uav_replay.pipeline import thermal as th
from uav_replay.pipeline.thermal import ThermalParams, detect_thermal, roi_around_box, yen_threshold


def _frame(rng: np.random.Generator, *, drone_xyxy=None, bg=90.0, noise=6.0) -> np.ndarray:
    img = rng.normal(bg, noise, (512, 640))
    if drone_xyxy is not None:
        x1, y1, x2, y2 = drone_xyxy
        img[y1 + 3:y2 - 3, x1 + 6:x2 - 6] = 170.0          # warm body
        for mx, my in ((x1, y1), (x2 - 6, y1), (x1, y2 - 6), (x2 - 6, y2 - 6)):
            img[my:my + 6, mx:mx + 6] = 240.0              # hot motors at the corners
    return np.clip(img, 0, 255).astype(np.uint8)


def test_yen_threshold_separates_two_modes():
    h = np.zeros(256)
    h[50:60] = 1000
    h[200:210] = 50
    t = yen_threshold(h)
    assert 59 <= t < 200


def test_yen_threshold_rejects_bad_histogram():
    with pytest.raises(ValueError):
        yen_threshold(np.zeros(10))
    with pytest.raises(ValueError):
        yen_threshold(np.zeros(256))


def test_hot_blob_of_known_box_is_found():
    rng = np.random.default_rng(1)
    box = (300, 200, 340, 224)
    res = detect_thermal(_frame(rng, drone_xyxy=box))
    assert res.box_xyxy_px is not None
    np.testing.assert_allclose(res.box_xyxy_px, box, atol=2.0)
    assert len(res.boxes_xyxy_px) == 1 and 0 < res.score <= 1
    # intermediates for the frame command
    assert res.histogram.shape == (256,) and res.histogram.sum() == (512 // 2) * (640 // 2)
    assert res.raw_mask.shape == res.mask.shape == (512, 640)
    assert res.mask.sum() >= res.raw_mask.sum()
    assert any(c.accepted for c in res.candidates)


def test_closing_merges_the_motors_into_one_blob():
    rng = np.random.default_rng(2)
    img = np.clip(rng.normal(90, 4, (512, 640)), 0, 255).astype(np.uint8)
    for mx, my in ((300, 200), (307, 200), (300, 207), (307, 207)):   # 4 hot spots 3 px apart
        img[my:my + 4, mx:mx + 4] = 240
    merged = detect_thermal(img, params=ThermalParams(closing_px=7, min_area_px=20))
    apart = detect_thermal(img, params=ThermalParams(closing_px=0, min_area_px=20))
    assert merged.box_xyxy_px is not None
    np.testing.assert_allclose(merged.box_xyxy_px, (300, 200, 311, 211), atol=1.0)
    assert apart.box_xyxy_px is None  # each hot spot alone is under min_area_px


def test_empty_noisy_frame_gives_no_box():
    rng = np.random.default_rng(3)
    for _ in range(5):
        res = detect_thermal(_frame(rng))
        assert res.box_xyxy_px is None and len(res.boxes_xyxy_px) == 0 and res.boxes_xyxy_px.shape == (0, 4)


def test_smooth_gradient_frame_gives_no_box():
    # Yen marks a large part of a smooth frame as foreground: no blob may be accepted.
    y = np.linspace(60, 200, 512)[:, None] + np.zeros((1, 640))
    rng = np.random.default_rng(4)
    img = np.clip(y + rng.normal(0, 3, y.shape), 0, 255).astype(np.uint8)
    res = detect_thermal(img)
    assert res.histogram[res.yen_threshold + 1:].sum() > 0.1 * res.histogram.sum()  # Yen alone
    assert res.box_xyxy_px is None


def test_large_warm_fixture_is_rejected_but_drone_kept():
    rng = np.random.default_rng(5)
    img = _frame(rng, drone_xyxy=(100, 300, 140, 324))
    img[100:260, 400:560] = 200  # radiator: 160 x 160 px
    res = detect_thermal(img)
    assert res.box_xyxy_px is not None
    np.testing.assert_allclose(res.box_xyxy_px, (100, 300, 140, 324), atol=2.0)
    big = [c for c in res.candidates if c.area_px > 20000]
    assert big and all(th.REJECT_AREA_LARGE in c.reasons for c in big)


def test_text_row_is_rejected():
    rng = np.random.default_rng(6)
    img = np.clip(rng.normal(90, 4, (512, 640)), 0, 255).astype(np.uint8)
    for k in range(6):  # six glyph-like blocks on one line
        x = 100 + k * 14
        img[300:314, x:x + 9] = 250
    res = detect_thermal(img)
    assert res.box_xyxy_px is None
    assert any(th.REJECT_TEXT_ROW in c.reasons for c in res.candidates)


def test_roi_limits_the_search_and_keeps_full_frame_coordinates():
    rng = np.random.default_rng(7)
    img = _frame(rng, drone_xyxy=(300, 200, 340, 224))
    img[400:424, 500:540] = 240  # a second hot blob outside the ROI
    roi = roi_around_box(np.array([295, 195, 345, 230]), img.shape, scale=3.0)
    res = detect_thermal(img, roi_xyxy=roi)
    assert len(res.boxes_xyxy_px) == 1
    np.testing.assert_allclose(res.box_xyxy_px, (300, 200, 340, 224), atol=2.0)
    assert res.mask.shape == (roi[3] - roi[1], roi[2] - roi[0])


def test_options_are_keyword_only_and_input_checked():
    img = np.zeros((10, 10), np.uint8)
    with pytest.raises(TypeError):
        detect_thermal(img, ThermalParams())  # type: ignore[misc]
    with pytest.raises(ValueError):
        detect_thermal(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError):
        ThermalParams(min_area_px=0)


# -- static warm fixtures: hot-core preference and the static-heat model --------------------------

def _scene(rng: np.random.Generator, drone_x: int) -> np.ndarray:
    """A static uniform warm plate (brighter and larger than the drone's body) and a moving drone."""
    img = _frame(rng, drone_xyxy=(drone_x, 300, drone_x + 40, 324))
    img[100:140, 450:490] = 200  # the lamp: uniform, high contrast, no hot core
    return img


def test_hot_core_ranks_the_drone_above_a_uniform_warm_plate():
    res = detect_thermal(_scene(np.random.default_rng(8), 100))
    assert len(res.boxes_xyxy_px) == 2  # both pass every single-frame check
    np.testing.assert_allclose(res.box_xyxy_px, (100, 300, 140, 324), atol=2.0)
    plate = next(c for c in res.candidates if c.box_xyxy_px[0] >= 440)
    drone = next(c for c in res.candidates if c.box_xyxy_px[0] < 200)
    assert plate.core == pytest.approx(0.0, abs=0.01)  # uniform plate
    assert drone.core == pytest.approx((240 - 170) / (240 - 90), abs=0.05)  # motors over the body
    assert res.scores[0] > res.scores[1] and res.boxes_xyxy_px[1][0] == 450
    # without the core term the plate (contrast saturates both) would tie the drone
    flat = detect_thermal(_scene(np.random.default_rng(8), 100), params=ThermalParams(core_weight=0.0))
    assert flat.scores[0] == pytest.approx(flat.scores[1])


def test_static_model_rejects_a_fixture_and_keeps_the_moving_drone():
    rng = np.random.default_rng(9)
    model = th.StaticHeatModel((512, 640), params=th.StaticHeatParams(tau_s=1.0, warmup_s=0.5))
    p = ThermalParams(core_weight=0.0)  # the static model alone must separate them
    dt = 1 / 30
    found = []
    for k in range(45):  # 1.5 s; the drone moves 3 px per frame (90 px/s)
        x = 60 + 3 * k
        img = _scene(rng, x)
        res = detect_thermal(img, params=p, static=model)
        if k >= 20:  # after the warm-up: the plate is static heat, the drone is the only box
            plate = next(c for c in res.candidates if c.box_xyxy_px[0] >= 440)
            assert th.REJECT_STATIC in plate.reasons and plate.static_fraction > 0.9
            assert len(res.boxes_xyxy_px) == 1
            found.append(res.box_xyxy_px)
            np.testing.assert_allclose(res.box_xyxy_px, (x, 300, x + 40, 324), atol=2.0)
        model.observe(img, res.threshold, dt_s=0.0 if k == 0 else dt)
    assert len(found) == 25
    hot = model.hot_fraction
    assert hot.shape == (128, 160)
    assert hot[110 // 4, 470 // 4] == pytest.approx(1.0)
    assert hot[312 // 4, 100 // 4] < 0.5  # a pixel the drone crossed


def test_static_model_warmup_and_input_checks():
    model = th.StaticHeatModel((8, 8), params=th.StaticHeatParams(stride_px=2, warmup_s=0.1))
    assert model.static_cells() is None
    img = np.zeros((8, 8), np.uint8)
    img[:2, :2] = 200
    model.observe(img, 100, dt_s=0.0)
    assert model.static_cells() is None  # no time seen yet
    model.observe(img, 100, dt_s=0.2)
    cells = model.static_cells()
    assert cells is not None and cells.shape == (4, 4) and cells[0, 0] and cells.sum() == 1
    with pytest.raises(ValueError):
        model.observe(np.zeros((4, 4), np.uint8), 100, dt_s=0.1)
    with pytest.raises(ValueError):
        model.observe(img, 100, dt_s=-1.0)
    with pytest.raises(ValueError):
        detect_thermal(np.zeros((10, 10), np.uint8), static=model)
    with pytest.raises(TypeError):
        model.observe(img, 100, 0.1)  # type: ignore[misc]
    with pytest.raises(ValueError):
        th.StaticHeatParams(tau_s=0.0)


def test_hysteresis_joins_a_far_drones_motors_through_its_body():
    # A far drone: two hot motors 20 px apart on a thin, cooler body, and a warm fixture whose
    # graded levels pull Yen's threshold up to the body's level. Growing from the motors to the
    # floor (min_threshold 40) recovers the whole drone.
    rng = np.random.default_rng(10)
    img = rng.normal(25, 1.0, (512, 640))
    img[100:140, 500:540] = np.linspace(100, 168, 40)[None, :]  # fixture with a gradient
    img[200:208, 300:332] = 85.0                                # body, 32 x 8 px
    img[199:205, 300:306] = rng.uniform(170, 250, (6, 6))       # motors
    img[199:205, 326:332] = rng.uniform(170, 250, (6, 6))
    img = np.clip(img, 0, 255).astype(np.uint8)
    grown = detect_thermal(img)
    assert grown.threshold >= 85 and grown.grow_threshold == 40
    drone = [b for b in grown.boxes_xyxy_px if b[0] < 400]
    assert len(drone) == 1
    np.testing.assert_allclose(drone[0], (300, 199, 332, 208), atol=1.0)
    apart = detect_thermal(img, params=ThermalParams(grow=False))
    assert apart.grow_threshold is None
    widths = [b[2] - b[0] for b in apart.boxes_xyxy_px if b[0] < 400]
    assert len(widths) == 2 and max(widths) <= 7  # the two motors, each alone
