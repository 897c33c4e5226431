"""The RGB detector's training loop: patches, augmentation, loss going down, determinism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uav_replay.pipeline.rgb_train import TrainParams, TrainSample, make_patch, train_detector


def synthetic_frame(rng: np.random.Generator, *, drone: bool, size_wh: tuple[int, int] = (640, 360)) -> TrainSample:
    """A textured background with (optionally) a drawn quadcopter: white body, dark arms, discs."""
    w, h = size_wh
    img = cv2.GaussianBlur(rng.integers(60, 190, (h, w, 3)).astype(np.uint8), (0, 0), 2.0)
    boxes = np.zeros((0, 4))
    if drone:
        bw = float(rng.uniform(40, 90))
        bh = 0.45 * bw
        x, y = float(rng.uniform(0, w - bw)), float(rng.uniform(0, h - bh))
        c = (int(x + bw / 2), int(y + bh / 2))
        for sx in (-1, 1):
            end = (int(c[0] + sx * bw * 0.4), int(y + bh * 0.25))
            cv2.line(img, c, end, (40, 40, 40), 3)
            cv2.ellipse(img, end, (int(bw * 0.1), int(bh * 0.12)), 0, 0, 360, (120, 120, 120), -1)
        cv2.ellipse(img, c, (int(bw * 0.2), int(bh * 0.25)), 0, 0, 360, (245, 245, 245), -1)
        cv2.line(img, (int(x + bw * 0.3), int(y + bh)), (int(x + bw * 0.7), int(y + bh)), (30, 30, 30), 2)
        boxes = np.array([[x, y, x + bw, y + bh]])
    return TrainSample(cv2.imencode(".png", img)[1].tobytes(), boxes, source="synthetic")


@pytest.fixture(scope="module")
def samples() -> list[TrainSample]:
    rng = np.random.default_rng(7)
    return [synthetic_frame(rng, drone=i % 3 != 2) for i in range(6)]


FAST = TrainParams(steps=12, batch_size=2, patch_px=160, warmup_steps=0, lr=2e-3, bn_recalib_batches=3, seed=3)


def test_patch_keeps_the_box_on_the_drone(samples: list[TrainSample]) -> None:
    """A drone crop contains the (scaled, maybe flipped) box, and the box covers the white body."""
    p = TrainParams(patch_px=160, p_drone_crop=1.0, noise_std_max=0.0, gain_range=(1.0, 1.0), contrast_jitter=0.0,
                    p_dim=0.0)
    rng = np.random.default_rng(0)
    s = samples[0]
    for _ in range(10):
        patch, boxes = make_patch(s, rng, p)
        assert patch.shape == (160, 160, 3) and patch.dtype == np.uint8
        assert boxes.shape == (1, 4)
        x1, y1, x2, y2 = boxes[0]
        assert 0 <= x1 < x2 <= 160 and 0 <= y1 < y2 <= 160
        assert max(x2 - x1, y2 - y1) <= 0.8 * 160 + 1e-3  # max_box_fraction
        inside = patch[int(y1):int(np.ceil(y2)), int(x1):int(np.ceil(x2))].min(axis=2)
        outside_white = (patch.min(axis=2) > 235).sum() - (inside > 235).sum()
        assert (inside > 235).sum() > 20 and outside_white == 0  # the white body lies inside the box


def test_negative_patch_has_no_box(samples: list[TrainSample]) -> None:
    patch, boxes = make_patch(samples[2], np.random.default_rng(1), TrainParams(patch_px=96))
    assert patch.shape == (96, 96, 3) and boxes.shape == (0, 4)


def test_a_few_steps_reduce_the_loss_and_seeded_runs_are_identical(samples: list[TrainSample]) -> None:
    a = train_detector(samples, params=FAST)
    b = train_detector(samples, params=FAST)
    assert np.array_equal(a.losses, b.losses)
    for k in a.state_dict:
        assert np.array_equal(a.state_dict[k].numpy(), b.state_dict[k].numpy()), k
    assert a.losses[-3:].mean() < 0.7 * a.losses[:2].mean(), a.losses
    c = train_detector(samples, params=TrainParams(**{**{f: getattr(FAST, f) for f in FAST.__dataclass_fields__},
                                                      "seed": 4, "steps": 2}))
    assert not np.array_equal(c.losses, a.losses[:2])


def test_rejects_data_without_any_drone(samples: list[TrainSample]) -> None:
    with pytest.raises(ValueError, match="at least one sample with a drone box"):
        train_detector([samples[2]], params=FAST)
    with pytest.raises(TypeError):
        train_detector(samples, FAST)  # options are keyword-only


def test_fine_tuning_starts_from_the_given_weights(samples: list[TrainSample]) -> None:
    """``init_state``: the run starts where the given weights are (its first loss is the trained
    run's last, not a random net's), and the given state is not changed."""
    from dataclasses import replace

    a = train_detector(samples, params=FAST)
    before = {k: v.clone() for k, v in a.state_dict.items()}
    tuned = train_detector(samples, params=replace(FAST, steps=3, lr=1e-4, seed=5), init_state=a.state_dict)
    scratch = train_detector(samples, params=replace(FAST, steps=3, lr=1e-4, seed=5))
    assert tuned.losses[0] < 0.7 * scratch.losses[0], (tuned.losses, scratch.losses)
    assert all(np.array_equal(before[k].numpy(), a.state_dict[k].numpy()) for k in before)
    with pytest.raises(RuntimeError):  # a state of another architecture does not load
        train_detector(samples, params=replace(FAST, steps=1), init_state={"nothing": a.state_dict[next(iter(a.state_dict))]})
