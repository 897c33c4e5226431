import numpy as np

from uav_replay.sim.lighting import auto_exposure, dark_segments_s, segments_where
from uav_replay.sim.scenario import scenario_preset


def _frames(duration, rate=60.0):
    return np.arange(int(duration * rate)) / rate


def test_dark_segment_scales_with_duration():
    p = scenario_preset("default").lighting
    assert dark_segments_s(p, 4.0) == [(2.2, 3.0)]
    assert dark_segments_s(p, 60.0) == [(33.0, 45.0)]


def test_iso_high_exactly_inside_dark_segment_and_settles():
    p = scenario_preset("default").lighting
    t = _frames(4.0)
    e = auto_exposure(t, p, 4.0)
    high = e.iso >= p.iso_threshold
    assert np.all(~high[(t < 2.2) | (t >= 3.0)])
    assert np.all(high[(t >= 2.2 + p.ae_settle_s) & (t < 3.0)])
    assert np.allclose(e.iso[t < 2.0], 100.0) and np.allclose(e.exposure_time_s[t < 2.0], 1 / 120)
    # dark frames are dark: brightness well below the lit one
    assert e.brightness[(t > 2.8) & (t < 3.0)].max() < 0.3
    assert segments_where(t, high)[0][1] < 3.0


def test_night_is_dark_throughout():
    p = scenario_preset("night").lighting
    e = auto_exposure(_frames(2.0), p, 2.0)
    assert np.all(e.iso >= p.iso_threshold) and not e.lights_on.any()


def test_segments_where():
    t = np.arange(6.0)
    assert segments_where(t, np.array([0, 1, 1, 0, 1, 1], bool)) == [(1.0, 2.0), (4.0, 5.0)]
