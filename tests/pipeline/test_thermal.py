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


# -- the grey-level background model (AGC-normalised, never learnt under the track) ---------------

def _agc_frame(rng: np.random.Generator, *, drone_xy=None, plate=True, high: float = 1.0,
               shape=(256, 320), plate_t: float = 0.42, motor_t: float = 1.0) -> np.ndarray:
    """A scene in relative temperature (0..1) through a camera AGC: grey = 255 (T / high) ** 0.6.

    Background 0.28-0.34 (vertical gradient), a warm plate (``plate_t``) at rows 40-70, cols
    240-280; the drone (optional): body 0.55 on 36 x 20 px with hot motors (``motor_t``) at its
    corners (box ``[x, y, x + 36, y + 20]``).
    """
    h, w = shape
    t = np.linspace(0.28, 0.34, h, dtype=np.float32)[:, None] + 0.003 * rng.standard_normal(shape, np.float32)
    if plate:
        t[40:70, 240:280] = plate_t
    if drone_xy is not None:
        x, y = drone_xy
        t[y + 3:y + 17, x + 5:x + 31] = 0.55
        for mx, my in ((x, y), (x + 30, y), (x, y + 14), (x + 30, y + 14)):
            t[my:my + 6, mx:mx + 6] = motor_t
    return np.clip(255.0 * np.clip(t / high, 0, 1) ** 0.6, 0, 255).astype(np.uint8)


def _track_loop(frames, *, background, exclude_track: bool = True, dt_s: float = 1 / 30):
    """Detect -> track -> observe, as the runner does; yields (result, track output) per frame."""
    from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerParams

    tracker = BoxTracker(TrackerParams(birth_hits=2, max_misses=5))
    for k, img in enumerate(frames):
        res = detect_thermal(img, background=background)
        out = tracker.step(TrackerInput(dt_s, res.boxes_xyxy_px, res.scores))
        keep = out.box_xyxy_px if exclude_track and out.box_xyxy_px is not None else None
        background.observe(img, dt_s=0.0 if k == 0 else dt_s, exclude_xyxy_px=keep)
        yield res, out


def test_background_keeps_a_hovering_tracked_drone_for_10_s():
    rng = np.random.default_rng(11)
    box = (140, 150, 176, 170)
    frames = (_agc_frame(rng, drone_xy=box[:2]) for _ in range(300))  # 10 s at 30 fps, not moving
    bg = th.ThermalBackground((256, 320))
    hits = 0
    for k, (res, out) in enumerate(_track_loop(frames, background=bg)):
        if k >= 2:
            assert out.box_xyxy_px is not None, k
            np.testing.assert_allclose(out.box_xyxy_px, box, atol=2.0)
            hits += 1
        if k >= 60:  # armed and trusted: the plate is background, the drone is not
            assert res.background_fit is not None
            plate = next(c for c in res.candidates if c.box_xyxy_px[0] >= 230)
            assert th.REJECT_BACKGROUND in plate.reasons and plate.background_fraction > 0.9
            drone = next(c for c in res.candidates if c.box_xyxy_px[0] < 200)
            assert drone.accepted and drone.background_fraction == 0.0
    assert hits == 298
    st = bg.params.stride_px
    assert bg.armed and not bg.trusted[160 // st, 158 // st] and bg.trusted[55 // st, 260 // st]


def test_background_learns_a_hovering_drone_when_the_track_is_not_excluded():
    # The same flight without excluding the track: the hovering drone fades into the background
    # (what the exclusion prevents) - shows the hover test above can fail.
    rng = np.random.default_rng(11)
    frames = (_agc_frame(rng, drone_xy=(140, 150)) for _ in range(150))
    bg = th.ThermalBackground((256, 320), params=th.BackgroundParams(tau_s=1.0))
    last = [out for _, out in _track_loop(frames, background=bg, exclude_track=False)][-30:]
    assert all(o.box_xyxy_px is None for o in last)


def test_plate_revealed_by_an_agc_change_is_background():
    # While the hot drone is in view the AGC compresses the warm plate under the contrast test;
    # when the drone leaves, the AGC rescales (high 1.0 -> 0.55) and the plate looks like a target.
    rng = np.random.default_rng(12)
    n_in, n_out = 75, 45
    highs = [1.0] * n_in + [0.55 + 0.45 * np.exp(-k / 9) for k in range(n_out)]  # AGC tau 0.3 s
    frames = [_agc_frame(rng, drone_xy=(20 + 2 * k, 160) if k < n_in else None, high=h) for k, h in enumerate(highs)]
    plate0 = next(c for c in detect_thermal(frames[0]).candidates if c.box_xyxy_px[0] >= 230)
    assert plate0.reasons == (th.REJECT_CONTRAST,)  # hidden while the drone drives the AGC
    revealed = detect_thermal(frames[-1])  # without the model the revealed plate is the target
    assert revealed.box_xyxy_px is not None and revealed.box_xyxy_px[0] == 240
    bg = th.ThermalBackground((256, 320))
    for k, (res, out) in enumerate(_track_loop(frames, background=bg)):
        if k >= n_in + 15:  # the AGC has rescaled: the plate passes every single-frame test
            plate = next(c for c in res.candidates if c.box_xyxy_px[0] >= 230)
            assert plate.reasons == (th.REJECT_BACKGROUND,), k
            assert res.box_xyxy_px is None and out.box_xyxy_px is None, k
            assert res.background_fit.gain > 1.2
        elif 40 <= k < n_in:
            assert out.box_xyxy_px is not None and out.box_xyxy_px[1] == pytest.approx(160, abs=2)


def test_background_fit_recovers_gain_and_offset():
    rng = np.random.default_rng(13)
    base = np.clip(np.linspace(40, 200, 320)[None, :] + rng.normal(0, 1.0, (256, 320)), 0, 255)
    bg = th.ThermalBackground((256, 320), params=th.BackgroundParams(warmup_frames=3))
    for k in range(3):
        bg.observe(base.astype(np.uint8), dt_s=1 / 30)
    assert bg.armed
    img = base * 1.2 - 15.0
    img[100:140, 100:160] = 250  # a target: an outlier of the fit
    fit = bg.fit(np.clip(img, 0, 255).astype(np.uint8))
    assert fit.gain == pytest.approx(1.2, abs=0.02) and fit.offset == pytest.approx(-15.0, abs=2.0)
    assert fit.delta == pytest.approx(12.0) and fit.samples == 16 * 20 - 2 * 3  # every grid point but the target's


def test_background_needs_consecutive_video_rate_frames():
    rng = np.random.default_rng(14)
    bg = th.ThermalBackground((256, 320))
    for k in range(40):  # stills one second apart (the real Anti-UAV frames): never armed
        bg.observe(_agc_frame(rng), dt_s=1.0)
        assert not bg.armed and bg.fit(_agc_frame(rng)) is None
    res = detect_thermal(_agc_frame(rng, drone_xy=(100, 100)), background=bg)
    assert res.background_fit is None and all(c.background_fraction == 0.0 for c in res.candidates)
    for k in range(15):
        bg.observe(_agc_frame(rng), dt_s=1 / 30)
    assert bg.armed
    bg.observe(_agc_frame(rng), dt_s=0.5)  # a gap restarts the warm-up
    assert not bg.armed


def test_background_input_checks():
    bg = th.ThermalBackground((8, 8))
    img = np.zeros((8, 8), np.uint8)
    with pytest.raises(ValueError):
        bg.observe(np.zeros((4, 4), np.uint8), dt_s=0.1)
    with pytest.raises(ValueError):
        bg.observe(img, dt_s=-1.0)
    with pytest.raises(TypeError):
        bg.observe(img, 0.1)  # type: ignore[misc]
    with pytest.raises(ValueError):
        detect_thermal(np.zeros((10, 10), np.uint8), background=bg)
    with pytest.raises(ValueError):
        th.BackgroundParams(stride_px=2, fit_stride_px=5)
    with pytest.raises(ValueError):
        th.BackgroundParams(trust_s=-1.0)
    with pytest.raises(ValueError):
        ThermalParams(merge_gap=-1.0)


# -- a close drone: motors and body apart under the threshold ------------------------------------

def _close_drone(rng: np.random.Generator) -> np.ndarray:
    """A drone 134 x 67 px: the body (76 x 67) and two motors (20 x 40) 3-7 px beside it."""
    img = rng.normal(90, 4, (512, 640))
    img[340:407, 237:313] = 200   # body
    img[342:382, 206:226] = 250   # left motor
    img[342:382, 320:340] = 250   # right motor
    return np.clip(img, 0, 255).astype(np.uint8)


def test_close_drones_parts_give_one_union_box():
    rng = np.random.default_rng(15)
    res = detect_thermal(_close_drone(rng))
    assert len(res.boxes_xyxy_px) == 1
    np.testing.assert_allclose(res.box_xyxy_px, (206, 340, 340, 407), atol=1.0)
    apart = detect_thermal(_close_drone(np.random.default_rng(15)), params=ThermalParams(merge_gap=0.0))
    assert len(apart.boxes_xyxy_px) == 3
    # body and motor side by side are not a line of text (too tall for glyphs)
    assert all(c.accepted for c in apart.candidates if c.area_px > 500)
    as_text = detect_thermal(_close_drone(np.random.default_rng(15)), params=ThermalParams(text_max_height_px=100))
    assert any(th.REJECT_TEXT_ROW in c.reasons for c in as_text.candidates)


def test_merge_near_boxes_known_groups():
    boxes = np.array([[0, 0, 10, 10], [12, 0, 20, 10], [40, 0, 50, 10], [100, 100, 110, 110], [22, 2, 30, 8]], float)
    out, sc = th.merge_near_boxes(boxes, np.array([0.2, 0.9, 0.5, 0.4, 0.1]), gap=0.25, min_gap_px=2.0)
    np.testing.assert_array_equal(out, [[0, 0, 30, 10], [40, 0, 50, 10], [100, 100, 110, 110]])
    np.testing.assert_array_equal(sc, [0.9, 0.5, 0.4])
    one, s1 = th.merge_near_boxes(boxes[:1], np.array([0.3]), gap=0.25)
    assert one.shape == (1, 4) and s1.tolist() == [0.3]


def test_a_large_blob_in_a_track_window_is_not_too_large():
    # max_area_fraction applies to the whole frame: a window ~3x the target holds a blob > 5 % of it.
    rng = np.random.default_rng(16)
    img = _frame(rng, drone_xyxy=(300, 200, 356, 232))
    roi = roi_around_box(np.array([300, 200, 356, 232]), img.shape, scale=2.0)
    res = detect_thermal(img, roi_xyxy=roi)
    area = (roi[2] - roi[0]) * (roi[3] - roi[1])
    assert res.box_xyxy_px is not None and res.candidates[0].area_px > 0.05 * area
    np.testing.assert_allclose(res.box_xyxy_px, (300, 200, 356, 232), atol=2.0)


def _armed(rng: np.random.Generator) -> th.ThermalBackground:
    """A background model that has learnt the plate scene for 2 s at 30 fps (no drone)."""
    bg = th.ThermalBackground((256, 320))
    for k in range(60):
        bg.observe(_agc_frame(rng), dt_s=0.0 if k == 0 else 1 / 30)
    assert bg.armed
    return bg


def test_drone_entering_at_the_frame_edge_is_kept_with_an_armed_model():
    rng = np.random.default_rng(17)
    bg = _armed(rng)
    img = _agc_frame(rng, drone_xy=(0, 150))  # touching the frame's left edge
    alone = detect_thermal(img)
    assert alone.box_xyxy_px is None
    assert [c.reasons for c in alone.candidates if c.box_xyxy_px[0] == 0] == [(th.REJECT_BORDER,)]
    res = detect_thermal(img, background=bg)
    np.testing.assert_allclose(res.box_xyxy_px, (0, 150, 36, 170), atol=1.0)
    # inside a track window the window's own edge still rejects (a cut blob is partial)
    win = detect_thermal(img, background=bg, roi_xyxy=np.array([10, 120, 120, 200]))
    assert win.box_xyxy_px is None and any(th.REJECT_BORDER in c.reasons for c in win.candidates)


def test_drone_in_front_of_a_warm_plate_is_cut_from_it():
    rng = np.random.default_rng(18)
    bg = _armed(rng)
    img = _agc_frame(rng, drone_xy=(262, 60))  # overlaps the plate's lower right corner
    plain = detect_thermal(img)
    assert plain.box_xyxy_px is not None and plain.box_xyxy_px[0] == 240  # one blob: plate + drone
    res = detect_thermal(img, background=bg)
    assert len(res.boxes_xyxy_px) == 1
    np.testing.assert_allclose(res.box_xyxy_px, (262, 60, 298, 80), atol=2.5)
    assert res.candidates[[c.accepted for c in res.candidates].index(True)].background_fraction > 0.5
