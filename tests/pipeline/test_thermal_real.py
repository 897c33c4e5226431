"""Thermal detector + tracker on the 85 real Anti-UAV frames (one fixed configuration)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers import SHARED_DATA, require_data
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal import ThermalParams, detect_thermal, roi_around_box
from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerParams

DATA = SHARED_DATA / "antiuav-thermal"
# The overlay's fixed place on these frames: two text lines and the top ruler (y < 95 px).
OVERLAY_Y_MAX_PX = 95
# The frames are every 25th frame of one sequence (about 1 s apart) in four runs.
DT_S = 1.0
PARAMS = ThermalParams()
TRACK = TrackerParams(birth_hits=1, max_misses=2)


def _frames():
    require_data(DATA / "images", "real thermal frames")
    def key(p: Path):
        parts = p.stem.split("_")
        return int(parts[-2]), int(parts[-1])
    out = []
    for img in sorted((DATA / "images").glob("*.jpg"), key=key):
        grey = cv2.imread(str(img), cv2.IMREAD_GRAYSCALE)
        _, cx, cy, w, h = map(float, (DATA / "labels" / f"{img.stem}.txt").read_text().split())
        H, W = grey.shape
        out.append((img.stem, grey, np.array([(cx - w / 2) * W, (cy - h / 2) * H, (cx + w / 2) * W, (cy + h / 2) * H])))
    return out


@pytest.fixture(scope="module")
def frames():
    f = _frames()
    assert len(f) == 85
    return f


def test_detector_and_tracker_find_the_drone_in_80_percent(frames):
    tracker = BoxTracker(TRACK)
    found = 0
    for _, grey, truth in frames:
        res = None
        if tracker.has_track:  # search around the track first, the whole frame to re-acquire
            pred = tracker.predict_box_xyxy_px(DT_S)
            res = detect_thermal(grey, params=PARAMS, roi_xyxy=roi_around_box(pred, grey.shape, scale=4.0, min_size_px=96))
        if res is None or res.box_xyxy_px is None:
            res = detect_thermal(grey, params=PARAMS)
        out = tracker.step(TrackerInput(DT_S, res.boxes_xyxy_px, res.scores))
        if out.box_xyxy_px is not None and box_iou_xyxy(out.box_xyxy_px, truth)[0, 0] >= 0.3:
            found += 1
    assert found >= 0.8 * len(frames), f"found the drone in {found}/{len(frames)} frames"


def test_accepted_boxes_never_overlap_the_overlay(frames):
    for name, grey, _ in frames:
        res = detect_thermal(grey, params=PARAMS)
        assert res.box_xyxy_px is not None, name
        assert np.all(res.boxes_xyxy_px[:, 1] >= OVERLAY_Y_MAX_PX), name
        # the overlay is there and was looked at: text candidates rejected as text
        assert any(c.box_xyxy_px[3] < OVERLAY_Y_MAX_PX and not c.accepted for c in res.candidates), name


def test_frames_without_the_drone_give_no_overlay_box(frames):
    with_box = []
    for name, grey, truth in frames:
        m = np.zeros_like(grey)
        x1, y1, x2, y2 = truth.astype(int)
        m[max(y1 - 4, 0):y2 + 5, max(x1 - 4, 0):x2 + 5] = 1
        blank = cv2.inpaint(grey, m, 5, cv2.INPAINT_TELEA)
        res = detect_thermal(blank, params=PARAMS)
        assert np.all(res.boxes_xyxy_px[:, 1] >= OVERLAY_Y_MAX_PX), name
        if res.box_xyxy_px is not None:
            with_box.append(name)
    # The text overlay never gives a box; the few frames that keep one hold a second, real warm
    # object (a soft hot spot in 1_2_575 well below the overlay).
    assert len(with_box) <= 2, with_box


def test_background_model_never_arms_on_stills_one_second_apart(frames):
    # The runner's background model, fed these frames at their real spacing, stays disarmed: the
    # detections are exactly those without it.
    from uav_replay.pipeline.thermal import ThermalBackground

    models: dict[tuple[int, int], ThermalBackground] = {}
    for name, grey, _ in frames:
        bg = models.setdefault(grey.shape, ThermalBackground(grey.shape))
        res = detect_thermal(grey, params=PARAMS, background=bg)
        plain = detect_thermal(grey, params=PARAMS)
        assert res.background_fit is None and not bg.armed, name
        np.testing.assert_array_equal(res.boxes_xyxy_px, plain.boxes_xyxy_px)
        bg.observe(grey, dt_s=DT_S, exclude_xyxy_px=res.boxes_xyxy_px[:1])
