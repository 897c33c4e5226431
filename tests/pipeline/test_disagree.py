"""``pipeline.disagree``: which differences between two settings' results of one frame count."""

from __future__ import annotations

import numpy as np
import pytest

from uav_replay.pipeline.disagree import DisagreeParams, disagreement
from uav_replay.pipeline.frame import FrameResult
from uav_replay.pipeline.modality import ModalityDecision


def _fr(*, box=None, pos=None, modality="rgb", camera="thermal", index=4) -> FrameResult:
    fr = FrameResult(camera, index, 1_000, bundle=None)
    fr.detection_xyxy_px = None if box is None else np.asarray(box, float)
    fr.detection_score = 0.9 if box is not None else 0.0
    fr.position_m = None if pos is None else np.asarray(pos, float)
    fr.modality = ModalityDecision(100.0, modality, False, False, 0)
    return fr


def test_equal_results_agree() -> None:
    a = _fr(box=[10, 10, 50, 40], pos=[1, 2, 3])
    assert disagreement(a, _fr(box=[10, 10, 50, 40], pos=[1, 2, 3])) is None
    assert disagreement(_fr(), _fr()) is None  # neither looked, neither found


def test_each_kind_is_reported_with_what_differed() -> None:
    base = _fr(box=[10, 10, 50, 40], pos=[1, 2, 3])
    d = disagreement(base, _fr(pos=[1, 2, 3]))
    assert d.kinds == ("detection",) and d.details == ("A only: score 0.90",)
    d = disagreement(base, _fr(box=[45, 10, 85, 40], pos=[1, 2, 3]))
    assert d.kinds == ("box",) and d.details[0].startswith("boxes IoU 0.")
    d = disagreement(base, _fr(box=[10, 10, 50, 40], pos=[1, 2, 3], modality="thermal"))
    assert d.kinds == ("modality",) and "B thermal" in d.details[0]
    d = disagreement(base, _fr(box=[10, 10, 50, 40], pos=[1, 2, 3.3]))
    assert d.kinds == ("position",) and d.details == ("positions 0.30 m apart",)
    d = disagreement(base, _fr(box=[10, 10, 50, 40]))
    assert d.kinds == ("position",) and d.details == ("localized by A only",)
    assert d.text().startswith("A/B differ (position): thermal frame 4")


def test_thresholds_decide() -> None:
    a, b = _fr(box=[10, 10, 50, 40], pos=[1, 2, 3]), _fr(box=[20, 10, 60, 40], pos=[1, 2, 3.2])
    assert disagreement(a, b) is None  # IoU 0.6, 0.2 m
    d = disagreement(a, b, params=DisagreeParams(min_iou=0.7, max_position_m=0.1))
    assert d.kinds == ("box", "position")


def test_bad_use() -> None:
    with pytest.raises(ValueError, match="same frame"):
        disagreement(_fr(index=1), _fr(index=2))
    with pytest.raises(ValueError, match="min_iou"):
        DisagreeParams(min_iou=0.0)
    with pytest.raises(TypeError):
        disagreement(_fr(), _fr(), DisagreeParams())  # options are keyword-only
