"""A second-stage verifier: is what this box holds a drone, or a bird, an airplane, a lamp?

The first stages (Yen or local contrast on thermal, Faster R-CNN on RGB) find *something* small
and contrasted; on real outdoor video that is as often a bird, an airplane or a helicopter as a
drone (boxes on 72 % / 45 % of the frames of such clips, README). The verifier looks at the
box's patch only: a ``PATCH_PX`` square of the grey image around the box, ``context`` times its
longer side (so the outline and a ring of background are in it, at any range), normalised by its
own median and spread (so neither the camera's AGC nor its bit depth matters), scored by a small
CNN (:func:`build_net`, 4 convolutions, 34 k parameters, 0.7 ms a patch on this 2-core CPU).

One frame's verdict is noisy (a bird with its wings folded is a dark blob like a drone), so it is
used twice (:class:`TrackEvidence`):

* **gate**: a detection whose probability is under ``gate_p`` never reaches the tracker, so a
  track is not born on an airplane nor pulled off the drone onto a bird passing by;
* **evidence**: a track's box is reported only after ``min_obs`` observations whose mean clipped
  log-odds is at least ``min_mean_logit``; a track is judged over its whole life, not frame by
  frame, so one doubtful frame of a drone does not drop it and one drone-like frame of a bird
  does not show it.

Images are ``(H, W)`` uint8 grey (thermal) or the BGR frame's luma (RGB); boxes ``[x1, y1, x2, y2]``
in px of that image.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np

from uav_replay.errors import PipelineError

PATCH_PX = 32
WEIGHTS_KIND = "uav-replay-verifier"
WEIGHTS_VERSION = 1
MODALITIES = ("thermal", "visible")


@dataclass(frozen=True, slots=True)
class VerifierParams:
    """How the verifier's per-frame probabilities become a track's verdict (module docstring).

    :param gate_p: detections under this probability are not given to the tracker.
    :param min_obs: a track's box is reported after this many scored observations.
    :param min_mean_logit: ... when the mean of its clipped log-odds is at least this (0: p = 0.5).
    :param logit_clip: each observation's log-odds is clipped to +- this, so one confident frame
        cannot outvote many.
    """

    gate_p: float = 0.1
    min_obs: int = 3
    min_mean_logit: float = 0.0
    logit_clip: float = 4.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.gate_p < 1.0 and self.min_obs >= 1 and self.logit_clip > 0):
            raise ValueError(f"expected gate_p in [0, 1), min_obs >= 1, logit_clip > 0, found "
                             f"{self.gate_p}, {self.min_obs}, {self.logit_clip}")


@dataclass(frozen=True, slots=True)
class PatchGeometry:
    """Where a patch is cut: a square of ``context`` times the box's longer side (at least
    ``min_side_px``) centred on the box, resampled to ``PATCH_PX``."""

    context: float = 2.0
    min_side_px: float = 8.0


def extract_patches(gray_u8: np.ndarray, boxes_xyxy_px: np.ndarray, *,
                    geometry: PatchGeometry = PatchGeometry()) -> np.ndarray:
    """``(N, PATCH_PX, PATCH_PX)`` uint8 patches around ``boxes_xyxy_px`` ``(N, 4)``.

    Outside the image the border is replicated (a drone entering the view keeps its patch centred).
    """
    b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
    out = np.empty((len(b), PATCH_PX, PATCH_PX), np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(b):
        side = max(x2 - x1, y2 - y1, geometry.min_side_px) * geometry.context
        s = PATCH_PX / side
        m = np.array([[s, 0, PATCH_PX / 2 - (x1 + x2) / 2 * s], [0, s, PATCH_PX / 2 - (y1 + y2) / 2 * s]], np.float32)
        # INTER_AREA only applies when shrinking; a small box's patch is enlarged (linear)
        out[i] = cv2.warpAffine(gray_u8, m, (PATCH_PX, PATCH_PX), flags=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
    return out


def normalise_patches(patches_u8: np.ndarray) -> np.ndarray:
    """``(N, 1, P, P)`` float32: each patch minus its median over its standard deviation (+4 grey
    levels, so a flat patch of sky stays near 0 instead of blowing its noise up)."""
    p = np.asarray(patches_u8, np.float32).reshape(-1, PATCH_PX, PATCH_PX)
    flat = p.reshape(len(p), -1)
    med = np.median(flat, axis=1)[:, None, None] if len(p) else np.zeros((0, 1, 1), np.float32)
    sd = flat.std(axis=1)[:, None, None] if len(p) else np.zeros((0, 1, 1), np.float32)
    return ((p - med) / (sd + 4.0))[:, None]


def build_net(width: int = 12) -> Any:
    """The CNN: conv-BN-ReLU at ``width``, ``2 width``, ``4 width`` with 2x pooling between, one more
    ``4 width`` convolution, global average pooling, one logit."""
    import torch.nn as nn

    def block(i: int, o: int) -> nn.Module:
        return nn.Sequential(nn.Conv2d(i, o, 3, padding=1), nn.BatchNorm2d(o), nn.ReLU())

    w = int(width)
    return nn.Sequential(block(1, w), nn.MaxPool2d(2), block(w, 2 * w), nn.MaxPool2d(2), block(2 * w, 4 * w),
                         nn.MaxPool2d(2), block(4 * w, 4 * w), nn.AdaptiveAvgPool2d(1), nn.Flatten(),
                         nn.Linear(4 * w, 1), nn.Flatten(0))


def make_verifier_payload(modality: str, width: int, geometry: PatchGeometry, state_dict: dict[str, Any],
                          info: dict[str, Any]) -> dict[str, Any]:
    """What a verifier weights file holds (``torch.save``-able, loads with ``weights_only=True``)."""
    return {"kind": WEIGHTS_KIND, "version": WEIGHTS_VERSION, "modality": modality, "width": int(width),
            "geometry": asdict(geometry), "state_dict": state_dict, "info": info}


class CropVerifier:
    """The trained CNN for one modality. :meth:`probabilities` scores boxes of one image."""

    def __init__(self, net: Any, *, modality: str, geometry: PatchGeometry, info: dict[str, Any]) -> None:
        self.net = net.eval()
        self.modality = modality
        self.geometry = geometry
        self.info = info

    @staticmethod
    def from_payload(payload: Any, *, source: str = "verifier weights") -> "CropVerifier":
        """:raises PipelineError: ``payload`` is not a verifier's (another architecture, a detector's
        weights, another version), naming ``source``."""
        if not isinstance(payload, dict) or payload.get("kind") != WEIGHTS_KIND:
            found = payload.get("kind", "no kind") if isinstance(payload, dict) else type(payload).__name__
            raise PipelineError(f"{source}: expected {WEIGHTS_KIND} weights, found {found}")
        if payload.get("version") != WEIGHTS_VERSION or payload.get("modality") not in MODALITIES:
            raise PipelineError(f"{source}: expected {WEIGHTS_KIND} version {WEIGHTS_VERSION} for one of "
                                f"{', '.join(MODALITIES)}, found version {payload.get('version')} for "
                                f"{payload.get('modality')!r}")
        net = build_net(int(payload["width"]))
        try:
            net.load_state_dict(payload["state_dict"])
        except (RuntimeError, KeyError) as e:
            raise PipelineError(f"{source}: its tensors do not fit the verifier network ({str(e).splitlines()[0]})") \
                from None
        return CropVerifier(net, modality=payload["modality"], geometry=PatchGeometry(**payload["geometry"]),
                            info=dict(payload.get("info", {})))

    def probabilities(self, gray_u8: np.ndarray, boxes_xyxy_px: np.ndarray) -> np.ndarray:
        """``(N,)`` float64 probability that each box holds a drone."""
        b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
        if not len(b):
            return np.zeros(0)
        return self.score_patches(extract_patches(gray_u8, b, geometry=self.geometry))

    def score_patches(self, patches_u8: np.ndarray) -> np.ndarray:
        """``(N,)`` probabilities of ready-cut patches (:func:`extract_patches`)."""
        import torch

        x = torch.from_numpy(normalise_patches(patches_u8))
        with torch.inference_mode():
            return torch.sigmoid(self.net(x)).double().numpy().reshape(-1)


def luma(image: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint8 grey of a BGR frame (or the frame itself when it is grey already)."""
    img = np.asarray(image)
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return img[..., 0]
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


class TrackEvidence:
    """Accumulates the verifier's verdicts per track id (module docstring)."""

    def __init__(self, params: VerifierParams = VerifierParams()) -> None:
        self.params = params
        self._sum: dict[int, float] = {}
        self._n: dict[int, int] = {}

    def gate(self, probabilities: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: the detections that may reach the tracker."""
        return np.asarray(probabilities, np.float64) >= self.params.gate_p

    def observe(self, track_id: int, probability: float) -> bool:
        """Add one observation of ``track_id``; True when the track is (now) verified."""
        p = min(max(float(probability), 1e-6), 1 - 1e-6)
        c = self.params.logit_clip
        self._sum[track_id] = self._sum.get(track_id, 0.0) + float(np.clip(np.log(p / (1 - p)), -c, c))
        self._n[track_id] = self._n.get(track_id, 0) + 1
        return self.verified(track_id)

    def verified(self, track_id: int) -> bool:
        n = self._n.get(track_id, 0)
        return n >= self.params.min_obs and self._sum[track_id] / n >= self.params.min_mean_logit

    def mean_logit(self, track_id: int) -> float | None:
        """The track's mean clipped log-odds so far, None before its first observation."""
        n = self._n.get(track_id, 0)
        return self._sum[track_id] / n if n else None


class TrackVerifier:
    """A :class:`CropVerifier` and one stream's :class:`TrackEvidence`: what a detect-track loop
    calls around its tracker step (the runner's and :class:`ThermalTracker`'s)."""

    def __init__(self, verifier: CropVerifier, params: VerifierParams = VerifierParams()) -> None:
        self.verifier = verifier
        self.evidence = TrackEvidence(params)

    def gate_scores(self, gray_u8: np.ndarray, boxes_xyxy_px: np.ndarray,
                    scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(scores, probabilities)``, both ``(N,)``: scores of the gated detections set to -1
        (below any tracker's ``min_score``, indices kept) and each detection's probability."""
        prob = self.verifier.probabilities(gray_u8, boxes_xyxy_px)
        s = np.asarray(scores, np.float64).reshape(-1)
        return np.where(self.evidence.gate(prob), s, -1.0), prob

    def judge(self, track_id: int | None, chosen_index: int, probabilities: np.ndarray) -> bool:
        """Add the chosen detection's probability to the track's evidence (a coasting step adds
        nothing); True when the track's box may be reported."""
        if track_id is None:
            return False
        if chosen_index >= 0:
            return self.evidence.observe(track_id, float(probabilities[chosen_index]))
        return self.evidence.verified(track_id)


class VerifiedDetector:
    """An RGB detector whose accepted boxes must also pass the verifier, frame by frame (a
    box under ``min_p`` is dropped from ``boxes_xyxy_px``; the candidates stay as they were).
    Same ``detect`` as :class:`~uav_replay.pipeline.rgb.RgbDetector`, so evaluation code takes either."""

    def __init__(self, detector: Any, verifier: CropVerifier, *, min_p: float = 0.5) -> None:
        if verifier.modality != "visible":
            raise PipelineError(f"expected a visible verifier for the RGB detector, found one for {verifier.modality}")
        self.detector = detector
        self.verifier = verifier
        self.min_p = float(min_p)

    @property
    def info(self) -> dict[str, Any]:
        return self.detector.info

    @property
    def params(self) -> Any:
        """The wrapped detector's :class:`~uav_replay.pipeline.rgb.RgbParams`."""
        return self.detector.params

    def detect(self, image_bgr: np.ndarray, *, roi_xyxy: np.ndarray | None = None) -> Any:
        r = self.detector.detect(image_bgr, roi_xyxy=roi_xyxy)
        if not len(r.scores):
            return r
        keep = self.verifier.probabilities(luma(image_bgr), r.boxes_xyxy_px) >= self.min_p
        return replace(r, boxes_xyxy_px=r.boxes_xyxy_px[keep], scores=r.scores[keep])
