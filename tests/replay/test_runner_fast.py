"""``replay.runner`` speed options: reduced whole-frame RGB search input, speculative decode-ahead."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from uav_replay.replay.runner import Runner, RunParams, _shrink
from uav_replay.replay.source import open_source
from uav_replay.schemas.records import CompressedImageRecord


def test_shrink_matches_reduced_jpeg_decode_size() -> None:
    rng = np.random.default_rng(1)
    for w, h in ((1920, 1080), (641, 359)):
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        ok, jpg = cv2.imencode(".jpg", img)
        rec = CompressedImageRecord(0, "cam", "jpeg", jpg.tobytes())
        for r in (2, 4):
            assert _shrink(img, r).shape == rec.decode(r).shape, (w, h, r)
    flat = np.full((8, 8), 7, np.uint8)
    flat[:2, :2] = 11
    small = _shrink(flat, 2)
    assert small.shape == (4, 4) and small[0, 0] == 11 and small[3, 3] == 7  # area average


def test_reduce_must_be_a_jpeg_scale() -> None:
    for bad in (0, 3, 16):
        with pytest.raises(ValueError, match="rgb_full_frame_reduce"):
            RunParams(rgb_full_frame_reduce=bad)


def test_decode_ahead_skips_rgb_frames_the_detector_will_not_see(sim_recording) -> None:
    """Thermal in use and the ISO outside the both-usable band: no decode; otherwise a reduced
    decode without a track (the whole-frame search) and a full one with a track."""
    from uav_replay.pipeline.modality import ModalityDecision

    with open_source(sim_recording) as src:
        runner = Runner(src, params=RunParams(cameras=("rgb", "thermal")))
        b = next(b for b in _bundles(runner) if b.camera == "rgb" and b.iso is not None)
        m = runner.params.modality
        full = runner._decode(b)
        first = runner._decode_ahead(b)  # no decision yet: decode, reduced (no track)
        assert first.reduce == 2 and first.image.shape[:2] == tuple(-(-s // 2) for s in full.shape[:2])
        runner._decision = ModalityDecision(m.iso_threshold * 4, "thermal", False, False, 0)
        dark = replace(b, iso=m.iso_threshold * 4)
        assert runner._decode_ahead(dark) is None
        runner._decision = ModalityDecision(b.iso, "rgb", False, False, 0)
        assert runner._decode_ahead(b).reduce == 2


def _bundles(runner):
    from uav_replay.replay.clock import estimate_clock
    from uav_replay.replay.sync import iter_bundles

    src = runner.source
    clock = estimate_clock(src, contract=src.contract)
    return iter_bundles(src, clock=clock, cameras=runner.cameras, contract=src.contract)
