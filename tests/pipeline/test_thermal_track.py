"""ThermalTracker and its warm-fixture cue on synthetic AGC frames (a fixed camera indoors)."""

import numpy as np
import pytest

from tests.pipeline.test_thermal import _agc_frame
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.thermal_track import FixtureCue, FixtureParams, ThermalTracker

DT_S = 1 / 30


def _hall(rng: np.random.Generator, *, drone_xy=None) -> np.ndarray:
    """320 x 256 frame through an AGC whose top is the lamp: a uniform plate hotter than the drone
    (relative temperature 1.0, rows 40-70, cols 240-280), in view from the first frame; the drone
    (optional): a cool body with four motors (0.8) at its corners, apart (box ``[x, y, x + 36, y + 20]``).
    """
    return _agc_frame(rng, drone_xy=drone_xy, plate_t=1.0, motor_t=0.8)


def _flight(rng, n: int = 240, enter: int = 30):
    """The lamp alone for ``enter`` frames, then the drone crossing the hall (``(frame, truth)``)."""
    for k in range(n):
        xy = (20 + (k - enter) % 240, 150 + int(20 * np.sin(k / 20))) if k >= enter else None
        yield _hall(rng, drone_xy=xy), (np.array([xy[0], xy[1], xy[0] + 36, xy[1] + 20], float) if xy else None)


def _on_drone(fixtures):
    rng = np.random.default_rng(1)
    tr = ThermalTracker(fixtures=fixtures)
    on_drone = on_lamp = after = 0
    found = []
    for k, (img, truth) in enumerate(_flight(rng)):
        st = tr.step(img, dt_s=DT_S)
        box = st.track.box_xyxy_px
        found.append(st.fixture_found)
        if k >= 90:  # 3 s: the drone has been in view for 2 s
            after += 1
            on_drone += box is not None and box_iou_xyxy(box, truth)[0, 0] >= 0.5
            on_lamp += box is not None and box[0] >= 230 and box[1] < 70
    return on_drone / after, on_lamp / after, found


def test_a_fixture_hotter_than_the_drone_holds_the_track_without_the_cue():
    drone, lamp, _ = _on_drone(None)
    assert lamp > 0.9 and drone < 0.1


def test_the_fixture_cue_frees_the_track_for_the_drone():
    drone, lamp, found = _on_drone(FixtureParams())
    assert drone >= 0.9 and lamp == 0.0
    assert sum(found) == 1 and found.index(True) < 60  # the lamp, once, within the first 2 s


def test_a_drone_hovering_from_the_first_frame_is_not_a_fixture():
    rng = np.random.default_rng(2)
    tr = ThermalTracker()
    truth = np.array([100, 150, 136, 170], float)
    hits = 0
    for k in range(150):  # 5 s, not moving: its motors make a hot core, the lamp's plate has none
        st = tr.step(_hall(rng, drone_xy=(100, 150)), dt_s=DT_S)
        hits += st.track.box_xyxy_px is not None and box_iou_xyxy(st.track.box_xyxy_px, truth)[0, 0] >= 0.5
    assert hits >= 140
    assert all(box_iou_xyxy(z, truth)[0, 0] < 0.1 for z in tr.fixtures.zones)


def test_fixture_params_and_keyword_only_options():
    with pytest.raises(ValueError):
        FixtureParams(max_core=2.0)
    with pytest.raises(ValueError):
        FixtureParams(still_s=0.0)
    cue = FixtureCue()
    assert cue.withhold(np.zeros((0, 4))).shape == (0,)
    with pytest.raises(TypeError):
        ThermalTracker(None)  # type: ignore[misc]
