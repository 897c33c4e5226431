"""Training loop of the RGB detector (pure: samples in memory, state dict out; no file I/O).

Each step draws a batch of square patches (``patch_px``) from the samples, at the scale the
detector meets at inference: most patches are crops around a labelled drone (the track-guided
window), the rest random crops of any frame, so backgrounds, frames without the drone and dark
frames (negatives: samples with no boxes) teach it what not to fire on. Augmentation: image
scale (log-uniform in ``scale_range``), horizontal flip, brightness/contrast gain, dimming
(the half second after a lights-off, when auto-exposure has not caught up: a nearly black 8-bit
frame that the network sees brightened, see :func:`uav_replay.pipeline.rgb.normalise_exposure`)
and sensor noise (stronger on dark frames).

Deterministic for a seed on CPU: every random draw comes from an ``np.random.Generator`` made
from the seed, and torch's own draws (weight init, the RPN/RoI samplers) run under
``torch.random.fork_rng`` seeded with it, so the global RNG of the caller is left untouched.
Uses CUDA when ``device="cuda"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from uav_replay.geometry import box_iou_xyxy
from uav_replay.pipeline.rgb import RgbArch, RgbDetector, build_model, network_input, set_threads


@dataclass(frozen=True, slots=True)
class TrainSample:
    """One labelled frame.

    :param image: ``(H, W, 3) uint8`` BGR, or its encoded bytes (JPEG/PNG, decoded when drawn,
        so thousands of 1080p frames fit in memory).
    :param boxes_xyxy_px: ``(N, 4) float`` drone boxes ``[x1, y1, x2, y2]`` px; ``(0, 4)`` for a
        negative (no drone, or a dark frame the RGB detector should stay silent on).
    :param dark: the frame was taken in the dark (ISO at or above the switch threshold).
    :param source: where it came from (file and frame), for summaries.
    """

    image: np.ndarray | bytes = field(repr=False)
    boxes_xyxy_px: np.ndarray
    dark: bool = False
    source: str = ""

    def decode(self) -> np.ndarray:
        if isinstance(self.image, np.ndarray):
            return self.image
        img = cv2.imdecode(np.frombuffer(self.image, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot decode the image of sample {self.source!r} ({len(self.image)} bytes)")
        return img


@dataclass(frozen=True, slots=True)
class TrainParams:
    """Training settings (defaults: ~25-40 min on 2 CPU cores).

    :param steps: optimiser steps. :param batch_size: patches per step.
    :param patch_px: side of the square training patches (the inference crop size).
    :param lr: peak AdamW learning rate after ``warmup_steps`` of linear warm-up, cosine decay to 0.
    :param p_drone_crop: probability that a patch of a positive frame is centred near the drone.
    :param scale_range: image scale drawn log-uniformly before cropping (0.5 = half size).
    :param max_box_fraction: crops around the drone keep its box under this fraction of the patch.
    :param p_flip: horizontal flip probability.
    :param gain_range: brightness gain; contrast is jittered by +-``contrast_jitter``.
    :param p_dim / dim_range: probability that a patch is dimmed, and the dimming gain range
        (applied in 8-bit, so the quantisation of a dim JPEG is there too).
    :param noise_std_max: max Gaussian noise std (8-bit levels) on lit frames; dark ones get up to 2x.
    :param min_visible: a box cut by the patch border is kept when this fraction of it stays inside.
    :param bn_recalib_batches: after the last step, BatchNorm statistics are recomputed over this
        many batches (cumulative average, no gradients). The running averages kept while training
        lag the fast-changing weights of a from-scratch run so far that the net in eval mode
        fires on nothing; recomputed statistics fix that (0: keep the running averages).
    :param seed: makes the run reproducible.
    """

    steps: int = 2000
    batch_size: int = 8
    patch_px: int = 320
    lr: float = 1.5e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 50
    grad_clip: float = 10.0
    p_drone_crop: float = 0.7
    scale_range: tuple[float, float] = (0.5, 1.5)
    max_box_fraction: float = 0.8
    p_flip: float = 0.5
    gain_range: tuple[float, float] = (0.6, 1.4)
    contrast_jitter: float = 0.2
    p_dim: float = 0.15
    dim_range: tuple[float, float] = (0.04, 0.3)
    noise_std_max: float = 8.0
    min_visible: float = 0.5
    bn_recalib_batches: int = 50
    seed: int = 0


@dataclass(frozen=True, slots=True)
class TrainResult:
    """What :func:`train_detector` returns.

    :param state_dict: the trained weights (fp32, CPU tensors).
    :param losses: ``(steps,) float64`` total loss per step; :param loss_parts: per-part arrays.
    """

    arch: RgbArch
    params: TrainParams
    state_dict: dict[str, Any] = field(repr=False)
    losses: np.ndarray = field(repr=False)
    loss_parts: dict[str, np.ndarray] = field(repr=False)


def _crop_window(rng: np.random.Generator, img_hw: tuple[int, int], boxes: np.ndarray, p: TrainParams,
                 around: np.ndarray | None) -> tuple[np.ndarray, float]:
    """Pick ``(window_xyxy in source px (float), scale)`` for one patch."""
    h, w = img_hw
    lo, hi = p.scale_range
    scale = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if around is not None:
        long_side = max(float(around[2] - around[0]), float(around[3] - around[1]), 1.0)
        scale = min(scale, p.max_box_fraction * p.patch_px / long_side)
    side = p.patch_px / scale
    if around is not None:
        # Window containing the whole box, uniformly placed among those positions.
        x_lo, x_hi = around[2] - side, around[0]
        y_lo, y_hi = around[3] - side, around[1]
        x1 = rng.uniform(min(x_lo, x_hi), max(x_lo, x_hi))
        y1 = rng.uniform(min(y_lo, y_hi), max(y_lo, y_hi))
    else:
        x1 = rng.uniform(0, max(w - side, 0))
        y1 = rng.uniform(0, max(h - side, 0))
    return np.array([x1, y1, x1 + side, y1 + side]), scale


def _extract(image: np.ndarray, window: np.ndarray, patch_px: int) -> np.ndarray:
    """Resample ``window`` (source px, may reach outside the image: black) to ``patch_px``^2."""
    s = patch_px / (window[2] - window[0])
    M = np.array([[s, 0, -window[0] * s], [0, s, -window[1] * s]], np.float64)
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    return cv2.warpAffine(image, M, (patch_px, patch_px), flags=interp, borderMode=cv2.BORDER_CONSTANT)


def make_patch(sample: TrainSample, rng: np.random.Generator, p: TrainParams,
               image: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One augmented training patch: ``((patch_px, patch_px, 3) uint8 BGR, (K, 4) float32 boxes)``."""
    img = sample.decode() if image is None else image
    boxes = np.asarray(sample.boxes_xyxy_px, np.float64).reshape(-1, 4)
    around = None
    if len(boxes) and rng.random() < p.p_drone_crop:
        around = boxes[rng.integers(len(boxes))]
    window, _ = _crop_window(rng, img.shape[:2], boxes, p, around)
    patch = _extract(img, window, p.patch_px)
    s = p.patch_px / (window[2] - window[0])
    out = (boxes - np.array([window[0], window[1], window[0], window[1]])) * s
    if len(out):
        clipped = np.clip(out, 0, p.patch_px)
        area = np.prod(np.clip(out[:, 2:] - out[:, :2], 1e-6, None), axis=1)
        vis = np.prod(np.clip(clipped[:, 2:] - clipped[:, :2], 0, None), axis=1) / area
        size_ok = np.min(clipped[:, 2:] - clipped[:, :2], axis=1) >= 2.0
        out = clipped[(vis >= p.min_visible) & size_ok]
    if rng.random() < p.p_flip:
        patch = patch[:, ::-1]
        out = out.copy()
        out[:, [0, 2]] = p.patch_px - out[:, [2, 0]]
    patch = _photometric(patch, rng, p, dark=sample.dark)
    return patch, out.astype(np.float32).reshape(-1, 4)


def _photometric(patch: np.ndarray, rng: np.random.Generator, p: TrainParams, *, dark: bool) -> np.ndarray:
    x = patch.astype(np.float32)
    gain = rng.uniform(*p.gain_range)
    contrast = 1.0 + rng.uniform(-p.contrast_jitter, p.contrast_jitter)
    mean = float(x.mean())
    x = (x - mean) * contrast + mean * gain
    if rng.random() < p.p_dim:
        x = np.round(np.clip(x, 0, 255) * rng.uniform(*p.dim_range))
    noise_std = rng.uniform(0, p.noise_std_max) * (2.0 if dark else 1.0)
    if noise_std > 0.5:
        x += rng.normal(0.0, noise_std, size=x.shape).astype(np.float32)
    return np.clip(x, 0, 255).astype(np.uint8)


def _lr_at(step: int, p: TrainParams) -> float:
    if step < p.warmup_steps:
        return p.lr * (step + 1) / p.warmup_steps
    t = (step - p.warmup_steps) / max(1, p.steps - p.warmup_steps)
    return p.lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))


ProgressFn = Callable[[int, dict[str, float], Any], None]


def train_detector(samples: Sequence[TrainSample], *, params: TrainParams = TrainParams(),
                   arch: RgbArch = RgbArch(), device: str = "cpu", num_threads: int = 2,
                   progress: ProgressFn | None = None, init_state: dict[str, Any] | None = None) -> TrainResult:
    """Train a detector on ``samples``, from scratch or from ``init_state`` (fine-tuning).

    :param samples: labelled frames; at least one must have a box.
    :param init_state: weights to start from (a state dict of ``arch``, fp16 or fp32); None:
        random init. Fine-tuning keeps the BatchNorm recalibration at the end: the statistics of
        the new data replace the old ones.
    :param device: ``"cpu"`` or ``"cuda"`` (deterministic only on CPU).
    :param progress: called after every step with ``(step, {"loss": ..., part: ...}, model)``
        (the CLI draws its progress bar and saves checkpoints from it).
    :raises ValueError: no positive sample, or an empty sample list.
    """
    import torch

    if not samples:
        raise ValueError("expected at least one training sample, got none")
    positives = [i for i, s in enumerate(samples) if len(np.asarray(s.boxes_xyxy_px).reshape(-1, 4))]
    if not positives:
        raise ValueError(f"expected at least one sample with a drone box, got {len(samples)} negatives")
    set_threads(num_threads)
    rng = np.random.default_rng([params.seed, 0x5267])
    devices = [torch.device(device).index or 0] if device.startswith("cuda") else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(params.seed)
        model = build_model(arch)
        if init_state is not None:
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in init_state.items()})
        model = model.to(device)
        model.train()
        decay, no_decay = [], []
        for name, prm in model.named_parameters():
            (no_decay if prm.ndim <= 1 else decay).append(prm)
        opt = torch.optim.AdamW([{"params": decay, "weight_decay": params.weight_decay},
                                 {"params": no_decay, "weight_decay": 0.0}], lr=params.lr)
        losses = np.zeros(params.steps)
        parts: dict[str, np.ndarray] = {}
        for step in range(params.steps):
            for g in opt.param_groups:
                g["lr"] = _lr_at(step, params)
            idx = rng.integers(len(samples), size=params.batch_size)
            images, targets = [], []
            for i in idx:
                patch, boxes = make_patch(samples[int(i)], rng, params)
                images.append(network_input(patch, arch).to(device))
                targets.append({"boxes": torch.from_numpy(boxes).to(device),
                                "labels": torch.ones(len(boxes), dtype=torch.int64, device=device)})
            loss_dict = model(images, targets)
            loss = sum(loss_dict.values())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), params.grad_clip)
            opt.step()
            values = {k: float(v.detach()) for k, v in loss_dict.items()}
            losses[step] = float(loss.detach())
            for k, v in values.items():
                parts.setdefault(k, np.zeros(params.steps))[step] = v
            if progress is not None:
                progress(step, {"loss": losses[step], **values}, model)
        recalibrate_batchnorm(model, samples, params=params, arch=arch, rng=rng,
                              batches=params.bn_recalib_batches, device=device)
        state = {k: v.detach().to("cpu").clone() for k, v in model.state_dict().items()}
    return TrainResult(arch, params, state, losses, parts)


def recalibrate_batchnorm(model: Any, samples: Sequence[TrainSample], *, params: TrainParams, arch: RgbArch,
                          rng: np.random.Generator, batches: int, device: str = "cpu") -> None:
    """Recompute every BatchNorm's running mean/var from ``batches`` batches of training patches.

    Cumulative average (momentum None) over the backbone's forward passes in train mode, no
    gradients; the model is left in train mode. ``batches = 0`` does nothing.
    """
    import torch

    if batches <= 0:
        return
    bns = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        for _ in range(batches):
            idx = rng.integers(len(samples), size=params.batch_size)
            images = [network_input(make_patch(samples[int(i)], rng, params)[0], arch).to(device) for i in idx]
            batch, _ = model.transform(images)
            model.backbone(batch.tensors)
    for m, mom in zip(bns, saved):
        m.momentum = mom


@dataclass(frozen=True, slots=True)
class EvalResult:
    """Detection figures over labelled samples.

    :param correct_rate: fraction of positive samples whose best accepted box has IoU >=
        ``iou_min`` with the label (the paper's correct rate).
    :param n_positive / n_negative: counts evaluated.
    :param false_positives: accepted boxes matching no label, summed over all samples.
    :param mean_score: mean score of the correct detections (NaN when none).
    :param ious: ``(n_positive,)`` IoU of each positive sample's best accepted box (0 if none).
    :param negatives_with_box: negative samples with at least one accepted box (a bird or a
        lamp taken for the drone).
    """

    correct_rate: float
    n_positive: int
    n_negative: int
    false_positives: int
    mean_score: float
    ious: np.ndarray = field(repr=False)
    negatives_with_box: int = 0


def evaluate_detector(detector: RgbDetector, samples: Sequence[TrainSample], *, iou_min: float = 0.5,
                      crop: bool = False, rng: np.random.Generator | None = None,
                      jitter_px: float = 0.0) -> EvalResult:
    """Run ``detector`` on every sample and score it against the labels.

    :param crop: search a window around the label (as a tracker's prediction would give),
        shifted by up to ``jitter_px`` px drawn from ``rng``; negatives are then searched in a
        window around the frame centre. False: the full frame.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    ious, scores, fps, n_neg, neg_boxed = [], [], 0, 0, 0
    for s in samples:
        img = s.decode()
        truth = np.asarray(s.boxes_xyxy_px, np.float64).reshape(-1, 4)
        roi = None
        if crop:
            if len(truth):
                roi = truth[0] + np.tile(rng.uniform(-jitter_px, jitter_px, 2), 2)
            else:
                h, w = img.shape[:2]
                roi = np.array([w / 2 - 20, h / 2 - 20, w / 2 + 20, h / 2 + 20])
        r = detector.detect(img, roi_xyxy=roi)
        iou = box_iou_xyxy(r.boxes_xyxy_px, truth) if len(truth) and len(r.scores) else np.zeros((len(r.scores), 0))
        fps += int(np.sum(iou.max(axis=1, initial=0.0) < iou_min)) if len(r.scores) else 0
        if len(truth):
            best = float(iou[0, 0]) if len(r.scores) else 0.0
            ious.append(best)
            if best >= iou_min:
                scores.append(float(r.scores[0]))
        else:
            n_neg += 1
            neg_boxed += int(len(r.scores) > 0)
    ious_a = np.asarray(ious, np.float64)
    rate = float(np.mean(ious_a >= iou_min)) if len(ious_a) else float("nan")
    return EvalResult(rate, len(ious_a), n_neg, fps, float(np.mean(scores)) if scores else float("nan"), ious_a,
                      neg_boxed)
