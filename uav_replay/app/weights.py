"""The RGB detector's weights file: where the shipped one lives and how a file becomes a detector.

File I/O stays here (``pipeline/`` never opens files); :meth:`RgbDetector.from_state` builds the
detector from what is read.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from uav_replay.errors import PipelineError
from uav_replay.pipeline.rgb import RgbDetector, RgbParams, state_from_weights
from uav_replay.pipeline.verify import CropVerifier


def default_weights_path() -> Path:
    """The shipped weights: ``uav_replay/pipeline/weights/rgb_detector.pt``."""
    return Path(str(resources.files("uav_replay.pipeline") / "weights" / "rgb_detector.pt"))


def load_detector(weights_path: str | Path | None = None, *, params: RgbParams = RgbParams(),
                  device: str = "cpu") -> RgbDetector:
    """Load weights written by ``uav-replay train``.

    :param weights_path: a ``.pt`` file; None means the shipped weights.
    :raises PipelineError: missing, unreadable or incompatible weights.
    """
    import torch
    from torch.torch_version import TorchVersion  # a str subclass early train runs stored

    path = default_weights_path() if weights_path is None else Path(weights_path)
    if not path.is_file():
        raise PipelineError(f"expected detector weights at {path}, found no file")
    try:
        with torch.serialization.safe_globals([TorchVersion]):
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a bad file
        raise PipelineError(f"cannot read detector weights {path}: {type(e).__name__}") from None
    arch, sd, info = state_from_weights(payload)
    return RgbDetector.from_state(arch, sd, params=params, info=info, device=device)


def default_verifier_path(modality: str) -> Path:
    """The shipped crop verifier of ``modality``: ``uav_replay/pipeline/weights/<modality>_verifier.pt``."""
    return Path(str(resources.files("uav_replay.pipeline") / "weights" / f"{modality}_verifier.pt"))


def load_verifier(path: str | Path | None = None, *, modality: str = "thermal") -> CropVerifier:
    """Load a crop verifier written by ``uav-replay train --verifier``.

    :param path: a ``.pt`` file; None or ``"shipped"`` (``RunParams``' word for it) means the shipped
        verifier of ``modality``.
    :raises PipelineError: missing, unreadable or not a verifier's weights (exit 6), or one trained
        for the other modality.
    """
    import torch


    path = default_verifier_path(modality) if path in (None, "shipped") else Path(path)
    if not path.is_file():
        raise PipelineError(f"expected verifier weights at {path}, found no file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many kinds for a bad file
        raise PipelineError(f"cannot read verifier weights {path}: {type(e).__name__}") from None
    v = CropVerifier.from_payload(payload, source=str(path))
    if v.modality != modality:
        raise PipelineError(f"{path}: expected a {modality} verifier, found one for {v.modality}")
    return v
