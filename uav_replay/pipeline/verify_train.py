"""Training the crop verifier (:mod:`uav_replay.pipeline.verify`) from labelled patches.

Patches come from :mod:`uav_replay.app.verify_data` (what the first stage boxed on labelled clips,
and the labels themselves). Classes are balanced by sampling (a drone clip yields far more
patches than a bird clip); each batch is augmented with the symmetries a small airborne object
has no preferred orientation under (90-degree rotations, mirror), a contrast gain and noise.
One-cycle AdamW; about 25 ms a step of 128 patches on this 2-core CPU.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from uav_replay.pipeline.verify import build_net, normalise_patches


@dataclass(frozen=True, slots=True)
class VerifierTrainParams:
    """:param steps: optimiser steps. :param batch: patches per step. :param lr: peak learning rate.
    :param width: network width (:func:`build_net`). :param noise: std of the added noise, in
    normalised units. :param gain: contrast gain drawn from ``[1 - gain, 1 + gain]``."""

    steps: int = 1200
    batch: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-3
    width: int = 12
    noise: float = 0.1
    gain: float = 0.3
    seed: int = 0


@dataclass(slots=True)
class VerifierTrainResult:
    state_dict: dict[str, Any]
    losses: list[float] = field(default_factory=list)


def train_verifier(patches_u8: np.ndarray, labels: np.ndarray, *, params: VerifierTrainParams = VerifierTrainParams(),
                   progress: Callable[[int, float], None] | None = None) -> VerifierTrainResult:
    """Fit :func:`build_net` to ``(N, P, P)`` uint8 patches and ``(N,)`` 0/1 labels (1 = a drone).

    :param progress: called after every step with ``(step, loss)``.
    :raises ValueError: no patch of one of the classes.
    """
    import torch
    import torch.nn.functional as F

    y = np.asarray(labels, np.float32).reshape(-1)
    n_pos, n_neg = int((y > 0.5).sum()), int((y <= 0.5).sum())
    if n_pos == 0 or n_neg == 0:
        raise ValueError(f"expected drone and non-drone patches, found {n_pos} and {n_neg}")
    p = params
    torch.manual_seed(p.seed)
    gen = torch.Generator().manual_seed(p.seed)
    x_all = torch.from_numpy(normalise_patches(patches_u8))
    y_all = torch.from_numpy(y)
    weight = torch.where(y_all > 0.5, 1.0 / n_pos, 1.0 / n_neg)  # each class half of every batch, on average
    net = build_net(p.width)
    opt = torch.optim.AdamW(net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, p.lr, total_steps=p.steps)
    out = VerifierTrainResult({})
    net.train()
    for step in range(p.steps):
        idx = torch.multinomial(weight, p.batch, replacement=True, generator=gen)
        x = torch.rot90(x_all[idx], int(torch.randint(4, (1,), generator=gen)), (2, 3))
        if torch.rand(1, generator=gen) < 0.5:
            x = x.flip(3)
        g = 1 - p.gain + 2 * p.gain * torch.rand(len(x), 1, 1, 1, generator=gen)
        x = x * g + p.noise * torch.randn(x.shape, generator=gen)
        loss = F.binary_cross_entropy_with_logits(net(x), y_all[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        out.losses.append(float(loss.detach()))
        if progress is not None:
            progress(step, out.losses[-1])
    net.eval()
    out.state_dict = {k: v.detach().clone() for k, v in net.state_dict().items()}
    return out
