"""``app.runner`` speed options: reduced whole-frame RGB search input, speculative decode-ahead."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from uav_replay.app.runner import Runner, RunParams, _shrink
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
        first = runner.decode_ahead(b)  # no decision yet: decode, reduced (no track)
        assert first.reduce == 2 and first.image.shape[:2] == tuple(-(-s // 2) for s in full.shape[:2])
        runner._decision = ModalityDecision(m.iso_threshold * 4, "thermal", False, False, 0)
        dark = replace(b, iso=m.iso_threshold * 4)
        assert runner.decode_ahead(dark) is None
        runner._decision = ModalityDecision(b.iso, "rgb", False, False, 0)
        assert runner.decode_ahead(b).reduce == 2


def _bundles(runner):
    from uav_replay.replay.clock import estimate_clock
    from uav_replay.replay.sync import iter_bundles

    src = runner.source
    clock = estimate_clock(src, contract=src.contract)
    return iter_bundles(src, clock=clock, cameras=runner.cameras, contract=src.contract)


def test_rgb_detect_every_coasts_the_track_between_detections(sim_recording) -> None:
    """With a track held, the detector runs on every 2nd RGB frame only; the track's prediction
    still follows the drone on the frames between, and the detections stay correct."""
    params = RunParams(cameras=("rgb",), end_s=1.2)
    with open_source(sim_recording) as src:
        every = list(Runner(src, params=params).frames_iter())
    with open_source(sim_recording) as src:
        runner = Runner(src, params=replace(params, rgb_detect_every=2))
        coasted = list(runner.frames_iter())
    assert [f.t_ns for f in coasted] == [f.t_ns for f in every]  # every frame is still delivered
    ran = [f for f in coasted if f.rgb is not None]
    skipped = [f for f in coasted if f.rgb is None]
    assert len(skipped) >= 0.4 * len(coasted) and all(f.index % 2 == 1 for f in skipped)
    assert runner.stage_s["detect_rgb"][0] == len(ran)
    assert runner.summary(recording="x")["detection"]["rgb"]["correct_rate"] >= 0.9
    # the next detection after a coasted frame predicts over both frame intervals
    hits = [f for f in ran if f.truth_xyxy_px is not None and f.track is not None
            and f.track.predicted_box_xyxy_px is not None]
    from uav_replay.geometry import box_iou_xyxy
    ious = [box_iou_xyxy(f.track.predicted_box_xyxy_px, f.truth_xyxy_px[None])[0, 0] for f in hits]
    assert len(hits) > 10 and np.median(ious) > 0.6
