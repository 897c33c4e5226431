"""``app.report`` helpers."""

from __future__ import annotations

import numpy as np


def test_envelope_keeps_every_spike_in_few_points() -> None:
    from uav_replay.app.report import _envelope

    t = np.arange(100_000) / 1000.0
    y = np.full(len(t), 33.3)
    y[[5, 40_000, 99_999]] = [250.0, 0.5, 80.0]  # one late message, one burst, a spike at the end
    y[70_000] = np.nan
    et, ey = _envelope(t, y, max_points=1000)
    assert len(et) <= 1000 and np.all(np.diff(et) >= 0)
    for v in (250.0, 0.5, 80.0):
        assert v in ey
    short_t, short_y = _envelope(t[:10], y[:10])
    np.testing.assert_array_equal(short_y, y[:10])  # small series are drawn as they are
