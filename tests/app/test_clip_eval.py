"""The thermal detector + tracker on two real Svanström training clips (outdoors, moving camera).

Training clips only: the held-out ones are for ``benchmarks/bench_thermal_heldout.py``'s figures.
"""

import pytest

from tests.helpers import SHARED_DATA, require_data
from uav_replay.app.clip_eval import score_clip
from uav_replay.app.clips import Split, list_clips
from uav_replay.pipeline.thermal import ThermalParams, clip_params

DATA = SHARED_DATA / "svanstrom-train"
CLIPS = ("IR_DRONE_014", "IR_DRONE_050")  # the drone above a bright tree line, 300 frames each


@pytest.fixture(scope="module")
def clips():
    require_data(DATA / "Video_IR", "real thermal clips")
    found = {c.name: c for c in list_clips(DATA, "thermal", split=Split.TRAIN)}
    assert set(CLIPS) <= set(found)
    return [found[n] for n in CLIPS]


def test_local_method_boxes_the_airframe_where_yen_does_not(clips):
    for c in clips:
        r = score_clip(c, clip_params())
        assert r.labelled > 200 and r.hits >= 0.85 * r.labelled, r
        y = score_clip(c, ThermalParams())  # the paper's global threshold takes the tree line
        assert y.hits <= 0.2 * y.labelled, y
