"""The crop verifier: patches, the track's evidence, weights files, and a network that learns."""

import numpy as np
import pytest

from tests.helpers import constant_verifier
from uav_replay.errors import PipelineError
from uav_replay.pipeline.verify import (PATCH_PX, CropVerifier, PatchGeometry, TrackEvidence, TrackVerifier,
                                        VerifierParams, build_net, extract_patches, make_verifier_payload,
                                        normalise_patches)
from uav_replay.pipeline.verify_train import VerifierTrainParams, train_verifier


def test_patch_is_centred_on_the_box_with_its_context():
    img = np.zeros((100, 200), np.uint8)
    img[40:50, 120:140] = 255  # a 20 x 10 px box
    p = extract_patches(img, np.array([[120.0, 40.0, 140.0, 50.0]]), geometry=PatchGeometry(context=2.0))[0]
    assert p.shape == (PATCH_PX, PATCH_PX)
    # the box's longer side (20 px) is half the patch: the bright part spans the middle 16 columns
    cols = np.flatnonzero(p[PATCH_PX // 2] > 127)
    assert cols.min() in (7, 8, 9) and cols.max() in (22, 23, 24)
    rows = np.flatnonzero(p[:, PATCH_PX // 2] > 127)
    assert rows.min() in (11, 12, 13) and rows.max() in (18, 19, 20)
    assert p[0, 0] == 0 and p[-1, -1] == 0


def test_patch_of_a_box_off_the_image_replicates_the_border():
    img = np.full((50, 50), 90, np.uint8)
    p = extract_patches(img, np.array([[-10.0, -10.0, 5.0, 5.0]]))
    assert p.shape == (1, PATCH_PX, PATCH_PX) and (p == 90).all()
    assert extract_patches(img, np.zeros((0, 4))).shape == (0, PATCH_PX, PATCH_PX)


def test_normalised_patches_ignore_gain_and_offset():
    rng = np.random.default_rng(1)
    p = rng.integers(60, 120, (3, PATCH_PX, PATCH_PX)).astype(np.uint8)
    a = normalise_patches(p)
    b = normalise_patches((p.astype(int) + 40).astype(np.uint8))
    assert a.shape == (3, 1, PATCH_PX, PATCH_PX) and np.allclose(a, b, atol=1e-5)
    flat = normalise_patches(np.full((1, PATCH_PX, PATCH_PX), 200, np.uint8))
    assert np.allclose(flat, 0)


def test_track_evidence_needs_min_obs_and_a_mean_above_even():
    ev = TrackEvidence(VerifierParams(min_obs=3, logit_clip=4.0))
    assert not ev.observe(1, 0.99) and not ev.observe(1, 0.99)
    assert ev.observe(1, 0.99)  # third observation
    # a bird: one confident frame among doubtful ones does not verify it (clipped log-odds)
    for p in (0.999999, 0.2, 0.2, 0.2, 0.2):
        ok = ev.observe(2, p)
    assert not ok and ev.mean_logit(2) < 0
    assert ev.mean_logit(3) is None and not ev.verified(3)
    assert list(ev.gate(np.array([0.05, 0.1, 0.5]))) == [False, True, True]
    with pytest.raises(ValueError, match="min_obs"):
        VerifierParams(min_obs=0)


def _toy(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Compact bright blobs (label 1) against thin bright bars (label 0), on noise."""
    x = rng.normal(100, 6, (n, PATCH_PX, PATCH_PX))
    y = rng.integers(0, 2, n)
    for i in range(n):
        cy, cx = rng.integers(12, 20, 2)
        if y[i]:
            x[i, cy - 3:cy + 3, cx - 3:cx + 3] += 80
        else:
            x[i, cy, 4:28] += 80
    return np.clip(x, 0, 255).astype(np.uint8), y


def test_train_verifier_learns_and_the_payload_round_trips():
    rng = np.random.default_rng(0)
    x, y = _toy(400, rng)
    res = train_verifier(x, y, params=VerifierTrainParams(steps=60, batch=64, width=6, lr=5e-3))
    assert res.losses[-1] < res.losses[0]
    payload = make_verifier_payload("thermal", 6, PatchGeometry(), res.state_dict, {"note": "toy"})
    v = CropVerifier.from_payload(payload)
    xt, yt = _toy(200, np.random.default_rng(5))
    p = v.score_patches(xt)
    assert p.shape == (200,) and float(np.mean((p >= 0.5) == (yt == 1))) >= 0.9
    with pytest.raises(ValueError, match="drone and non-drone"):
        train_verifier(x[y == 1], y[y == 1], params=VerifierTrainParams(steps=1))


def test_foreign_payloads_give_one_line_errors():
    with pytest.raises(PipelineError, match="w.pt: expected uav-replay-verifier weights, found no kind"):
        CropVerifier.from_payload(build_net(4).state_dict(), source="w.pt")
    good = make_verifier_payload("thermal", 4, PatchGeometry(), build_net(4).state_dict(), {})
    with pytest.raises(PipelineError, match="version 1"):
        CropVerifier.from_payload({**good, "version": 99})
    with pytest.raises(PipelineError, match="do not fit the verifier network"):
        CropVerifier.from_payload({**good, "width": 8})
    with pytest.raises(PipelineError, match="^x: expected uav-replay-verifier weights, found list$"):
        CropVerifier.from_payload([1, 2], source="x")


def test_track_verifier_gates_and_judges():
    tv = TrackVerifier(constant_verifier(-3.0), VerifierParams(gate_p=0.1))  # p = sigmoid(-3) ~ 0.05 for all
    img = np.zeros((64, 64), np.uint8)
    scores, prob = tv.gate_scores(img, np.array([[10.0, 10, 20, 20], [30, 30, 40, 40]]), np.array([0.9, 0.8]))
    assert np.allclose(prob, 1 / (1 + np.exp(3)), atol=1e-4) and list(scores) == [-1.0, -1.0]
    assert not tv.judge(None, -1, prob) and not any(tv.judge(7, 0, prob) for _ in range(5))


def test_verified_detector_drops_the_boxes_the_verifier_rejects():
    from tests.helpers import SHARED_DATA, require_data
    from uav_replay.app.clips import Split, iter_clip, list_clips
    from uav_replay.app.weights import load_detector
    from uav_replay.pipeline.verify import VerifiedDetector

    root = SHARED_DATA / "svanstrom-train"
    require_data(root / "Video_V", "real visible clips")
    clip = next(c for c in list_clips(root, "visible", split=Split.TRAIN) if c.name == "V_DRONE_002")
    det = load_detector(None)
    imgs = [f.image for f in iter_clip(clip, every=40, labelled_only=True)][:6]
    plain = [det.detect(im) for im in imgs]
    assert sum(len(r.scores) for r in plain) >= 3
    yes = VerifiedDetector(det, constant_verifier(5.0, "visible"))
    no = VerifiedDetector(det, constant_verifier(-5.0, "visible"), min_p=0.5)
    for im, r in zip(imgs, plain):
        ry, rn = yes.detect(im), no.detect(im)
        assert np.allclose(ry.boxes_xyxy_px, r.boxes_xyxy_px) and len(rn.scores) == 0
        assert np.allclose(rn.candidates_xyxy_px, r.candidates_xyxy_px)  # candidates are kept for review
    assert yes.info is det.info
    with pytest.raises(PipelineError, match="expected a visible verifier"):
        VerifiedDetector(det, constant_verifier(0.0, "thermal"))
