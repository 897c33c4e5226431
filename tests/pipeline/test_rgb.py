"""The RGB detector: architecture, shipped weights, detection on a fresh simulated recording."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uav_replay.app.weights import default_weights_path, load_detector
from uav_replay.errors import PipelineError
from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.rgb import (RgbArch, RgbDetector, RgbParams, blown_out, build_model, choose_candidate,
                                     make_weights_payload, normalise_exposure, search_window)


@pytest.fixture(scope="session")
def detector() -> RgbDetector:
    # The weights ship with the package: their absence is a failure (load_detector raises), not a skip.
    return load_detector()


def test_choose_candidate_follows_the_track() -> None:
    boxes = np.array([[0, 0, 10, 10], [100, 100, 120, 120], [105, 100, 125, 120], [300, 300, 310, 310]], float)
    scores = np.array([0.99, 0.85, 0.9, 0.95])
    assert choose_candidate(boxes, scores, None) == 0  # no prediction: best score
    assert choose_candidate(boxes, scores, np.array([100, 100, 120, 120])) == 1  # best IoU
    assert choose_candidate(boxes, scores, np.array([280, 280, 290, 290])) == 3  # no overlap: nearest centre
    same = np.array([[0, 0, 10, 10], [0, 0, 10, 10]], float)
    assert choose_candidate(same, np.array([0.81, 0.92]), np.array([0, 0, 10, 10])) == 1  # tie: higher score
    assert choose_candidate(np.zeros((0, 4)), np.zeros(0), np.array([0, 0, 1, 1])) is None
    with pytest.raises(ValueError, match="one score per box"):
        choose_candidate(boxes, scores[:2], None)


def test_search_window_is_centred_clipped_and_grows_with_the_box() -> None:
    shape = (1080, 1920, 3)
    np.testing.assert_array_equal(search_window(np.array([950, 530, 970, 550]), shape, crop_px=320, crop_context=2.0),
                                  [800, 380, 1120, 700])
    np.testing.assert_array_equal(search_window(np.array([0, 0, 20, 20]), shape, crop_px=320, crop_context=2.0),
                                  [0, 0, 320, 320])  # shifted inside, not cut
    np.testing.assert_array_equal(search_window(np.array([900, 400, 1100, 600]), shape, crop_px=320, crop_context=2.0),
                                  [800, 300, 1200, 700])  # 2 x 200 px box: 400 px window
    np.testing.assert_array_equal(search_window(np.array([0, 0, 900, 900]), shape, crop_px=320, crop_context=2.0),
                                  [0, 0, 1800, 1080])


def test_exposure_normalisation_brightens_dim_frames_only() -> None:
    rng = np.random.default_rng(0)
    dim = rng.integers(0, 12, size=(120, 160, 3), dtype=np.uint8)
    dim[40:60, 50:90] = 15  # a faint drone
    out = normalise_exposure(dim, target=180.0, max_gain=16.0)
    p99 = np.percentile(dim[::4, ::4].max(axis=2), 99.0)
    gain = 180.0 / p99
    np.testing.assert_allclose(out.astype(float), np.clip(np.round(dim * gain), 0, 255), atol=1.0)
    assert abs(float(np.percentile(out[::4, ::4].max(axis=2), 99.0)) - 180.0) <= gain  # reaches the target
    lit = rng.integers(0, 256, size=(120, 160, 3), dtype=np.uint8)
    assert normalise_exposure(lit, target=180.0, max_gain=16.0) is lit  # already bright: untouched
    black = np.zeros((8, 8, 3), np.uint8)
    black[0, 0] = 2
    assert normalise_exposure(black, target=180.0, max_gain=16.0).max() == 32  # capped at max_gain
    assert normalise_exposure(dim, target=0.0, max_gain=16.0) is dim  # off


def test_blown_out_box() -> None:
    img = np.full((100, 100, 3), 120, np.uint8)
    img[10:50, 10:50] = 255
    assert blown_out(img, np.array([10, 10, 50, 50]))
    assert not blown_out(img, np.array([0, 0, 60, 60]))  # 44 % saturated
    img[20, 20] = (255, 255, 200)  # one channel below the level: that pixel is not saturated
    assert blown_out(img, np.array([10, 10, 50, 50]))
    assert not blown_out(img, np.array([200, 200, 220, 220]))  # outside the image: nothing to judge


def test_weights_from_before_exposure_normalisation_load_without_it() -> None:
    d = RgbArch().to_dict()
    assert d["exposure_target"] > 0  # new training runs use it
    del d["exposure_target"], d["exposure_max_gain"]
    old = RgbArch.from_dict(d)
    assert old.exposure_target == 0.0  # the net was trained on unbrightened frames: feed it those


def test_architecture_builds_small_and_runs_at_native_scale() -> None:
    import torch

    model = build_model(RgbArch()).eval()
    n = sum(p.numel() for p in model.parameters())
    assert 1.0e6 < n < 3.0e6  # compact: fp16 weights of a few MB
    with torch.inference_mode():
        images, _ = model.transform([torch.zeros(3, 300, 500)])
        feats = model.backbone(images.tensors)
    assert tuple(images.image_sizes[0]) == (300, 500)  # no resize
    assert feats["0"].shape == (1, 96, 20, 32)  # one stride-16 map of 96 channels (padded to 320 x 512)
    assert model.rpn.anchor_generator.num_anchors_per_location() == [36]
    assert model.roi_heads.fg_bg_sampler.batch_size_per_image == 64


def test_compiled_backbone_detects_exactly_what_the_eager_one_does(detector: RgbDetector, fresh_lit_frames) -> None:
    eager = RgbDetector.from_state(detector.arch, detector.state, params=RgbParams(compile_backbone=False))
    assert not isinstance(eager.model.backbone, type(detector.model.backbone))  # one of them is compiled
    for f in fresh_lit_frames[:3]:
        img = cv2.imdecode(np.frombuffer(f.image, np.uint8), cv2.IMREAD_COLOR)
        for roi in (None, f.truth_xyxy_px):  # whole frame and a crop: one trace serves every input size
            a, b = detector.detect(img, roi_xyxy=roi), eager.detect(img, roi_xyxy=roi)
            np.testing.assert_allclose(a.candidates_xyxy_px, b.candidates_xyxy_px, atol=0.05)
            np.testing.assert_allclose(a.candidate_scores, b.candidate_scores, atol=1e-4)


def test_weights_errors(tmp_path: Path) -> None:
    import torch

    with pytest.raises(PipelineError, match="found no file"):
        load_detector(tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(PipelineError, match="cannot read detector weights"):
        load_detector(bad)
    torch.save({"format": "something else"}, bad)
    with pytest.raises(PipelineError, match="expected RGB detector weights"):
        load_detector(bad)
    payload = make_weights_payload(RgbArch(), build_model(RgbArch(feature_channels=64)).state_dict())
    torch.save(payload, bad)  # state of a 64-channel net labelled as the 96-channel architecture
    with pytest.raises(PipelineError, match="do not fit the architecture"):
        load_detector(bad)


def test_shipped_weights_load(detector: RgbDetector) -> None:
    path = default_weights_path()
    assert path.stat().st_size <= 20_000_000
    a = detector.arch  # the architecture the weights name (may predate the current defaults)
    assert min(a.anchor_sizes_px) == 16 and max(a.anchor_sizes_px) == 256 and a.feature_channels == 96
    assert detector.params == RgbParams() and detector.params.score_threshold == 0.8
    assert {"seed", "steps_done", "inputs"} <= set(detector.info)
    with pytest.raises(TypeError):
        detector.detect(np.zeros((64, 64, 3), np.uint8), np.array([0, 0, 4, 4]))  # roi is keyword-only
    r = detector.detect(np.zeros((64, 64, 3), np.uint8))
    assert r.candidates_xyxy_px.shape[1] == 4 and r.boxes_xyxy_px.shape[1] == 4
    assert np.all(r.scores >= 0.8) and len(r.candidate_scores) >= len(r.scores)


@pytest.fixture(scope="session")
def fresh_lit_frames(tmp_path_factory: pytest.TempPathFactory) -> list:
    """Lit frames (ISO < 6400) with the drone visible (< 50 % hidden, not blown out) of a 3 s default
    recording, seed 4242 (never used for training), every 6th frame. The 3 s hold a lights-off:
    some frames are nearly black while the auto-exposure catches up."""
    from uav_replay.app.labels import LabelParams, iter_recording_labels
    from uav_replay.app.simulate import load_scenario, simulate_to_file

    path = tmp_path_factory.mktemp("rgb") / "fresh_s4242.mcap"
    simulate_to_file(path, load_scenario("default"), seed=4242, duration_s=3.0)
    frames = list(iter_recording_labels(path, params=LabelParams(every_n=6)))
    lit = [f for f in frames if not f.dark and f.truth_xyxy_px is not None and f.truth_occlusion < 0.5]
    # not the few frames blown out white as the lights come back on (nothing of the drone to see)
    return [f for f in lit if not blown_out(cv2.imdecode(np.frombuffer(f.image, np.uint8), cv2.IMREAD_COLOR),
                                            f.truth_xyxy_px)]


def test_shipped_detector_finds_the_drone_full_frame_and_in_crops(detector: RgbDetector, fresh_lit_frames) -> None:
    assert len(fresh_lit_frames) >= 15
    rng = np.random.default_rng(5)
    full_ok, crop_ok, agree = [], [], []
    for f in fresh_lit_frames:
        img = cv2.imdecode(np.frombuffer(f.image, np.uint8), cv2.IMREAD_COLOR)
        truth = f.truth_xyxy_px[None]
        full = detector.detect(img)
        predicted = f.truth_xyxy_px + np.tile(rng.uniform(-15, 15, 2), 2)  # a tracker's imperfect prediction
        crop = detector.detect(img, roi_xyxy=predicted)
        assert crop.cropped and not full.cropped
        w = crop.window_xyxy_px
        assert w[2] - w[0] >= 320 and np.all(crop.candidates_xyxy_px[:, [0, 2]] >= w[0] - 1)  # mapped back
        full_ok.append(full.best is not None and box_iou_xyxy(full.best[0], truth)[0, 0] >= 0.5)
        crop_ok.append(crop.best is not None and box_iou_xyxy(crop.best[0], truth)[0, 0] >= 0.5)
        if full.best is not None and crop.best is not None:
            agree.append(box_iou_xyxy(full.best[0], crop.best[0])[0, 0] >= 0.7)
    assert np.mean(full_ok) >= 0.95, f"full-frame correct rate {np.mean(full_ok):.2f}"  # the goal
    assert np.mean(crop_ok) >= 0.95, f"crop correct rate {np.mean(crop_ok):.2f}"
    assert len(agree) >= 0.9 * len(fresh_lit_frames) and np.mean(agree) >= 0.9
