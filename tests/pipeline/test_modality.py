"""Modality switch: threshold, band and hold-count hysteresis."""

import pytest

from uav_replay.pipeline.modality import RGB, THERMAL, ModalityParams, ModalitySwitch


def test_switches_after_hold_frames_and_ignores_one_noisy_frame():
    sw = ModalitySwitch(ModalityParams(iso_threshold=6400, band_iso=1600, hold_frames=3))
    seq = [100, 9000, 100, 100, 8000, 8000, 8000, 8000, 6000, 5000, 5000, 5000]
    got = [sw.step(i) for i in seq]
    assert [d.modality for d in got] == [RGB] * 6 + [THERMAL] * 5 + [RGB]
    assert [d.switched for d in got].count(True) == 2 and got[6].switched and got[11].switched
    assert got[8].both_usable and not got[0].both_usable  # 6000 is inside [5600, 7200)


def test_zero_band_single_frame_is_the_plain_threshold():
    sw = ModalitySwitch(ModalityParams(band_iso=0, hold_frames=1))
    assert [sw.step(i).modality for i in (6399, 6400, 6399)] == [RGB, THERMAL, RGB]


def test_bad_params():
    with pytest.raises(ValueError):
        ModalityParams(hold_frames=0)
    with pytest.raises(ValueError):
        ModalityParams(start="ir")
