"""RGB drone detector: a compact Faster R-CNN (torchvision detection classes) sized for CPU.

The network: mobilenet_v3_small features cut at stride 16 (48 channels) + a 1x1 conv to
``feature_channels``, one feature map, one anchor set (nine sizes 16-256 px, four aspect ratios) for
small distant drones, a two-layer box head, ~64 sampled RoIs per image. Random init: no
pretrained weights exist on this machine; the shipped weights come from ``uav-replay train``.

Images are fed at their native scale (the usual min/max-size resize of torchvision is switched
off): a drone of 60 px stays 60 px, in a crop and in the full frame alike, which is the scale the
training crops show it at.

Detection is track-guided: :meth:`RgbDetector.detect` with ``roi_xyxy`` (the tracker's predicted
box) searches a square window around it (``crop_px`` side, larger and downscaled to ``crop_px``
when the box is big); without it, the whole frame (re-acquisition). Every candidate above a
small floor is returned with its score, and the ones passing ``score_threshold`` (0.8, the
paper's) separately; when several pass, the caller chooses, e.g. with :func:`choose_candidate`.

torch is imported only inside functions and methods, so importing this module is free.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from uav_replay.errors import PipelineError

WEIGHTS_FORMAT = "uav_replay.rgb_detector"
WEIGHTS_VERSION = 1
# ImageNet statistics, RGB order, on [0, 1] pixels (what the network normalises with).
_IMAGE_MEAN = (0.485, 0.456, 0.406)
_IMAGE_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True, slots=True)
class RgbArch:
    """Architecture of the network; stored in the weights file so loading rebuilds the same net.

    :param feature_channels: channels of the single stride-16 feature map after the 1x1 conv.
    :param anchor_sizes_px: anchor side lengths, px at the network's input scale (steps of 1.5x:
        with steps of 2x no anchor reaches IoU 0.5 with most drone boxes).
    :param aspect_ratios: anchor height / width ratios (a drone seen from the side is ~0.4).
    :param rpn_fg_iou / rpn_bg_iou: anchors above / below these IoUs with a box are RPN
        positives / negatives (torchvision's 0.7 leaves about one positive per drone).
    :param representation_size: width of the two-layer box head.
    :param rpn_batch_size_per_image: anchors sampled per image for the RPN loss.
    :param box_batch_size_per_image: RoIs sampled per image for the box-head loss.
    :param rpn_pre_nms_top_n_train / rpn_post_nms_top_n_train: proposals kept while training
        (inference counts are :class:`RgbParams` settings).
    :param exposure_target: the network sees every input brightened so its 99th-percentile
        level reaches this (8-bit; gain >= 1, at most ``exposure_max_gain``; 0 = off, what
        weights saved before this setting existed were trained with). The iPhone's auto-exposure
        lags a lights-off by about half a second: frames then are nearly black while ISO is still
        below the thermal switch, and the drone is plain to see once brightened.
    :param exposure_max_gain: the largest brightening gain.
    """

    feature_channels: int = 96
    anchor_sizes_px: tuple[int, ...] = (16, 24, 32, 48, 64, 96, 128, 192, 256)
    aspect_ratios: tuple[float, ...] = (0.4, 0.7, 1.0, 2.0)
    rpn_fg_iou: float = 0.5
    rpn_bg_iou: float = 0.3
    representation_size: int = 256
    rpn_batch_size_per_image: int = 128
    box_batch_size_per_image: int = 64
    rpn_pre_nms_top_n_train: int = 600
    rpn_post_nms_top_n_train: int = 300
    exposure_target: float = 180.0
    exposure_max_gain: float = 16.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "RgbArch":
        known = set(RgbArch.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise PipelineError(f"detector weights name unknown architecture keys {sorted(unknown)}; "
                                f"expected a subset of {sorted(known)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        kw.setdefault("exposure_target", 0.0)  # weights from before exposure normalisation existed
        return RgbArch(**kw)


@dataclass(frozen=True, slots=True)
class RgbParams:
    """Inference settings.

    :param score_threshold: a candidate is accepted at or above this score (paper: 0.8).
    :param crop_px: side of the square window searched around a predicted box, px.
    :param crop_context: the window is at least ``crop_context`` times the predicted box's
        longer side; a window larger than ``crop_px`` is downscaled to ``crop_px``.
    :param full_frame_scale: scale applied to the whole frame when no box is predicted
        (1.0 = native; 0.5 = four times faster, drones under ~40 px get harder to see).
    :param candidate_floor: candidates below this score are not reported at all.
    :param max_candidates: at most this many candidates per call (highest scores first).
    :param nms_iou: IoU above which the box head's non-maximum suppression merges boxes.
    :param num_threads: torch intra-op threads (this machine has 2 cores).
    :param rpn_pre_nms_top_n / rpn_post_nms_top_n: proposals kept before / after the RPN's NMS
        (50 RoIs is plenty for one drone and halves the box head's cost against 100).
    :param compile_backbone: on CPU, run the backbone as a frozen TorchScript graph with
        ``optimize_for_inference`` (BatchNorm folded into the convolutions, oneDNN layouts): the
        same outputs to 1e-6, the backbone ~30 % faster here (`benchmarks/bench_rgb.py` times both).
    """

    score_threshold: float = 0.8
    crop_px: int = 320
    crop_context: float = 2.0
    full_frame_scale: float = 1.0
    candidate_floor: float = 0.05
    max_candidates: int = 20
    nms_iou: float = 0.5
    num_threads: int = 2
    rpn_pre_nms_top_n: int = 150
    rpn_post_nms_top_n: int = 50
    compile_backbone: bool = True


@dataclass(frozen=True, slots=True)
class RgbResult:
    """One frame's detections, all in full-image pixels ``[x1, y1, x2, y2]``.

    :param candidates_xyxy_px: ``(N, 4) float32``, every candidate above ``candidate_floor``,
        highest score first (what the ``frame`` debug command draws before the cut).
    :param candidate_scores: ``(N,) float32`` in [0, 1].
    :param boxes_xyxy_px: ``(M, 4) float32``, the candidates with score >= ``score_threshold``.
    :param scores: ``(M,) float32``.
    :param window_xyxy_px: ``(4,) int``, the image region searched (the whole frame or a crop).
    :param cropped: True when a window around a predicted box was searched.
    """

    candidates_xyxy_px: np.ndarray
    candidate_scores: np.ndarray
    boxes_xyxy_px: np.ndarray
    scores: np.ndarray
    window_xyxy_px: np.ndarray
    cropped: bool

    @property
    def best(self) -> tuple[np.ndarray, float] | None:
        """The highest-scoring accepted box and its score, or None when nothing passed the cut."""
        if len(self.scores) == 0:
            return None
        return self.boxes_xyxy_px[0], float(self.scores[0])


def build_model(arch: RgbArch = RgbArch(), *, num_classes: int = 2, nms_iou: float = 0.5,
                score_floor: float = 0.05, max_detections: int = 20, rpn_pre_nms_top_n_test: int = 150,
                rpn_post_nms_top_n_test: int = 50) -> Any:
    """Build the (randomly initialised) ``torchvision.models.detection.FasterRCNN``.

    :param num_classes: including background (2 = background + drone).
    :returns: a ``FasterRCNN`` whose transform does not resize (images keep their scale).
    """
    import torch
    from torch import nn
    from torchvision.models import mobilenet_v3_small
    from torchvision.models.detection import FasterRCNN
    from torchvision.models.detection.anchor_utils import AnchorGenerator
    from torchvision.models.detection.faster_rcnn import TwoMLPHead
    from torchvision.models.detection.rpn import RPNHead
    from torchvision.models.detection.transform import GeneralizedRCNNTransform
    from torchvision.ops import MultiScaleRoIAlign

    class _Backbone(nn.Module):
        def __init__(self, out_channels: int) -> None:
            super().__init__()
            features = mobilenet_v3_small(weights=None).features
            self.body = features[:9]  # stride 16, 48 channels
            self.proj = nn.Sequential(nn.Conv2d(48, out_channels, 1, bias=False), nn.BatchNorm2d(out_channels),
                                      nn.ReLU(inplace=True))
            self.out_channels = out_channels

        def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
            return {"0": self.proj(self.body(x))}

    class _NativeScaleTransform(GeneralizedRCNNTransform):
        """Normalise and batch without resizing: the detector works at the input's own scale."""

        def resize(self, image, target=None):  # noqa: D401 - torchvision's hook
            return image, target

    backbone = _Backbone(arch.feature_channels)
    anchors = AnchorGenerator(sizes=(tuple(arch.anchor_sizes_px),), aspect_ratios=(tuple(arch.aspect_ratios),))
    rpn_head = RPNHead(arch.feature_channels, anchors.num_anchors_per_location()[0])
    roi_pool = MultiScaleRoIAlign(featmap_names=["0"], output_size=7, sampling_ratio=2)
    box_head = TwoMLPHead(arch.feature_channels * 7 * 7, arch.representation_size)
    model = FasterRCNN(
        backbone, num_classes=None, rpn_anchor_generator=anchors, rpn_head=rpn_head, box_roi_pool=roi_pool,
        box_head=box_head,
        box_predictor=_predictor(arch.representation_size, num_classes),
        rpn_pre_nms_top_n_train=arch.rpn_pre_nms_top_n_train, rpn_post_nms_top_n_train=arch.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=rpn_pre_nms_top_n_test, rpn_post_nms_top_n_test=rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=arch.rpn_batch_size_per_image, box_batch_size_per_image=arch.box_batch_size_per_image,
        rpn_fg_iou_thresh=arch.rpn_fg_iou, rpn_bg_iou_thresh=arch.rpn_bg_iou,
        box_score_thresh=score_floor, box_nms_thresh=nms_iou, box_detections_per_img=max_detections,
    )
    model.transform = _NativeScaleTransform(min_size=320, max_size=4096, image_mean=list(_IMAGE_MEAN),
                                            image_std=list(_IMAGE_STD), size_divisible=32)
    return model


def _predictor(representation_size: int, num_classes: int) -> Any:
    from torchvision.models.detection.faster_rcnn import FastRCNNPredictor

    return FastRCNNPredictor(representation_size, num_classes)


def image_to_tensor(image_bgr: np.ndarray) -> Any:
    """``(H, W, 3) uint8`` BGR -> ``(3, H, W) float32`` RGB tensor on [0, 1]."""
    import torch

    if image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or image_bgr.dtype != np.uint8:
        raise ValueError(f"expected a (H, W, 3) uint8 BGR image, got {image_bgr.shape} {image_bgr.dtype}")
    rgb = np.ascontiguousarray(image_bgr[:, :, ::-1].transpose(2, 0, 1))
    return torch.from_numpy(rgb).float().div_(255.0)


def network_input(image_bgr: np.ndarray, arch: RgbArch) -> Any:
    """What the network is fed, in training and at inference alike: the image brightened by
    :func:`normalise_exposure` as ``arch`` says, as a ``(3, H, W)`` RGB tensor on [0, 1]."""
    return image_to_tensor(normalise_exposure(image_bgr, target=arch.exposure_target,
                                              max_gain=arch.exposure_max_gain))


def normalise_exposure(image_bgr: np.ndarray, *, target: float, max_gain: float) -> np.ndarray:
    """Brighten a dim image so its 99th-percentile level reaches ``target`` (8-bit levels).

    The gain is ``clip(target / p99, 1, max_gain)``, the percentile taken over every 4th pixel's
    brightest channel; a frame already that bright is returned as it is (same array). Pure
    gain, saturating at 255: noise grows with the signal, as it does with a longer exposure.

    :param image_bgr: ``(H, W, 3) uint8``. :param target: 0 disables it.
    """
    if target <= 0:
        return image_bgr
    level = float(np.percentile(image_bgr[::4, ::4].max(axis=2), 99.0))
    gain = min(max_gain, target / max(level, 1.0))
    if gain <= 1.0:
        return image_bgr
    return cv2.convertScaleAbs(image_bgr, alpha=gain)


def blown_out(image_bgr: np.ndarray, box_xyxy_px: np.ndarray, *, level: int = 250, fraction: float = 0.9) -> bool:
    """Whether the box's region is saturated: at least ``fraction`` of its pixels are ``level`` or
    brighter in every channel, so nothing of the drone can be seen (auto-exposure overshooting
    for a moment when the lights come back on). Evaluations leave such frames out of the frames
    "with the drone visible"; brightening cannot help here, unlike with a dim frame.
    """
    h, w = image_bgr.shape[:2]
    x1, y1, x2, y2 = np.asarray(box_xyxy_px, np.float64).reshape(4)
    x1, x2 = int(np.clip(np.floor(x1), 0, w)), int(np.clip(np.ceil(x2), 0, w))
    y1, y2 = int(np.clip(np.floor(y1), 0, h)), int(np.clip(np.ceil(y2), 0, h))
    region = image_bgr[y1:y2, x1:x2]
    if region.size == 0:
        return False
    return bool(np.mean(region.min(axis=2) >= level) >= fraction)


def search_window(predicted_xyxy_px: np.ndarray, image_shape: tuple[int, ...], *, crop_px: int,
                  crop_context: float) -> np.ndarray:
    """The square window searched around a predicted box, clipped to the image.

    :param predicted_xyxy_px: ``(4,)`` predicted box, full-image px.
    :param image_shape: ``(H, W[, C])`` of the frame.
    :returns: ``(4,) int64`` ``[x1, y1, x2, y2]``; its side is ``max(crop_px, crop_context *
        longer box side)``, shrunk to the image size, shifted (not cut) to stay inside the image.
    """
    h, w = int(image_shape[0]), int(image_shape[1])
    b = np.asarray(predicted_xyxy_px, np.float64).reshape(4)
    side = max(float(crop_px), crop_context * max(b[2] - b[0], b[3] - b[1]))
    side_x, side_y = int(round(min(side, w))), int(round(min(side, h)))
    cx, cy = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
    x1 = int(np.clip(round(cx - side_x / 2), 0, w - side_x))
    y1 = int(np.clip(round(cy - side_y / 2), 0, h - side_y))
    return np.array([x1, y1, x1 + side_x, y1 + side_y], np.int64)


def choose_candidate(boxes_xyxy_px: np.ndarray, scores: np.ndarray,
                     predicted_xyxy_px: np.ndarray | None) -> int | None:
    """Index of the candidate most consistent with a track's prediction, or None if there is none.

    With no prediction, the highest score wins. Otherwise the candidate with the highest IoU
    with the prediction; if none overlaps it, the one whose centre is nearest the prediction's
    centre (in units of the prediction's diagonal). Ties go to the higher score.

    :param boxes_xyxy_px: ``(N, 4)`` candidates; :param scores: ``(N,)``.
    :param predicted_xyxy_px: ``(4,)`` predicted box, or None.
    """
    from uav_replay.geometry import box_iou_xyxy

    boxes = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
    s = np.asarray(scores, np.float64).reshape(-1)
    if len(boxes) != len(s):
        raise ValueError(f"expected one score per box, got {len(boxes)} boxes and {len(s)} scores")
    if len(boxes) == 0:
        return None
    if predicted_xyxy_px is None:
        return int(np.argmax(s))
    p = np.asarray(predicted_xyxy_px, np.float64).reshape(4)
    iou = box_iou_xyxy(boxes, p[None])[:, 0]
    if iou.max() > 0:
        return int(np.lexsort((-s, -iou))[0])
    centres = 0.5 * (boxes[:, :2] + boxes[:, 2:])
    diag = max(float(np.hypot(p[2] - p[0], p[3] - p[1])), 1.0)
    dist = np.hypot(*(centres - 0.5 * (p[:2] + p[2:])).T) / diag
    return int(np.lexsort((-s, dist))[0])


def state_from_weights(payload: Any) -> tuple[RgbArch, dict[str, Any], dict[str, Any]]:
    """Check a loaded weights payload; returns ``(arch, state_dict, info)``.

    :raises PipelineError: for anything that is not this detector's weights file.
    """
    if not isinstance(payload, dict) or payload.get("format") != WEIGHTS_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise PipelineError(f"expected RGB detector weights (format {WEIGHTS_FORMAT!r}), found {found!r}")
    if payload.get("version") != WEIGHTS_VERSION:
        raise PipelineError(f"expected detector weights version {WEIGHTS_VERSION}, found {payload.get('version')!r}")
    return RgbArch.from_dict(payload.get("arch", {})), payload["state_dict"], dict(payload.get("info", {}))


def make_weights_payload(arch: RgbArch, state_dict: dict[str, Any], info: dict[str, Any] | None = None, *,
                         half: bool = True) -> dict[str, Any]:
    """The dict ``uav-replay train`` saves: floating tensors in fp16 (halves the file), the rest as is."""
    sd = {k: (v.detach().to("cpu").half() if half and v.is_floating_point() else v.detach().to("cpu"))
          for k, v in state_dict.items()}
    return {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "arch": arch.to_dict(), "state_dict": sd,
            "info": dict(info or {})}


class RgbDetector:
    """A loaded detector. Build with :meth:`from_state`; from a weights file with
    :func:`uav_replay.app.weights.load_detector`.

    Not thread-safe (one torch model); call :meth:`detect` once per frame.
    """

    def __init__(self, model: Any, arch: RgbArch, params: RgbParams, info: dict[str, Any], device: str,
                 state: dict[str, Any] | None = None) -> None:
        self.model = model
        self.state = state or {}  # the weights (fp32), for building variants: from_state(arch, state)
        self.arch = arch
        self.params = params
        self.info = info
        self.device = device

    @staticmethod
    def from_state(arch: RgbArch, state_dict: dict[str, Any], *, params: RgbParams = RgbParams(),
                   info: dict[str, Any] | None = None, device: str = "cpu") -> "RgbDetector":
        """A detector from an in-memory state dict (fp16 or fp32 tensors)."""
        set_threads(params.num_threads)
        model = build_model(arch, nms_iou=params.nms_iou, score_floor=params.candidate_floor,
                            max_detections=params.max_candidates, rpn_pre_nms_top_n_test=params.rpn_pre_nms_top_n,
                            rpn_post_nms_top_n_test=params.rpn_post_nms_top_n)
        sd = {k: v.float() if v.is_floating_point() else v for k, v in state_dict.items()}
        try:
            model.load_state_dict(sd)
        except RuntimeError as e:
            first = str(e).splitlines()[0] if str(e) else "mismatch"
            raise PipelineError(f"detector weights do not fit the architecture they name: {first}") from None
        model.eval().to(device)
        state = {k: v.detach().clone() for k, v in model.state_dict().items()}  # before the backbone is frozen
        if params.compile_backbone and device == "cpu":
            model.backbone = _frozen_backbone(model.backbone)
        return RgbDetector(model, arch, params, dict(info or {}), device, state)

    def _run(self, image_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import torch

        with torch.inference_mode():
            out = self.model([network_input(image_bgr, self.arch).to(self.device)])[0]
        return out["boxes"].float().cpu().numpy().reshape(-1, 4), out["scores"].float().cpu().numpy().reshape(-1)

    def detect(self, image_bgr: np.ndarray, *, roi_xyxy: np.ndarray | None = None) -> RgbResult:
        """Detect the drone in one frame.

        :param image_bgr: ``(H, W, 3) uint8`` BGR frame (e.g. 1080x1920).
        :param roi_xyxy: ``(4,)`` predicted drone box in full-image px (from a tracker); the
            search is limited to a window around it (:func:`search_window`). None searches the
            whole frame (scaled by ``full_frame_scale``).
        :returns: candidates and accepted boxes mapped back to full-image px.
        """
        p = self.params
        h, w = image_bgr.shape[:2]
        if roi_xyxy is None:
            window = np.array([0, 0, w, h], np.int64)
            scale = float(p.full_frame_scale)
        else:
            window = search_window(roi_xyxy, image_bgr.shape, crop_px=p.crop_px, crop_context=p.crop_context)
            side = max(int(window[2] - window[0]), int(window[3] - window[1]))
            scale = min(1.0, p.crop_px / side)
        patch = image_bgr[window[1]:window[3], window[0]:window[2]]
        if scale != 1.0:
            size = (max(1, int(round(patch.shape[1] * scale))), max(1, int(round(patch.shape[0] * scale))))
            patch = cv2.resize(patch, size, interpolation=cv2.INTER_AREA)
        boxes, scores = self._run(patch)
        if len(boxes):
            sx = (window[2] - window[0]) / patch.shape[1]
            sy = (window[3] - window[1]) / patch.shape[0]
            boxes = boxes * np.array([sx, sy, sx, sy], np.float32) + np.array(
                [window[0], window[1], window[0], window[1]], np.float32)
        order = np.argsort(-scores, kind="stable")
        boxes, scores = boxes[order].astype(np.float32), scores[order].astype(np.float32)
        keep = scores >= p.score_threshold
        return RgbResult(boxes, scores, boxes[keep], scores[keep], window, roi_xyxy is not None)


def _frozen_backbone(backbone: Any) -> Any:
    """``backbone`` traced, frozen and optimised for inference (TorchScript); the eager module if that fails.

    The backbone is a plain stack of convolutions without data-dependent control flow, so one trace
    at any input size serves every size (crops and whole frames alike). torch 2.14 marks TorchScript
    deprecated (a FutureWarning, silenced here); a torch without it falls back to eager.
    """
    import warnings

    import torch

    try:
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            traced = torch.jit.trace(backbone.eval(), torch.zeros(1, 3, 320, 320), strict=False)
            frozen = torch.jit.optimize_for_inference(torch.jit.freeze(traced))
    except (RuntimeError, torch.jit.Error):  # an unusual torch build: stay eager, only slower
        return backbone
    frozen.out_channels = backbone.out_channels
    return frozen


def set_threads(num_threads: int) -> None:
    """Set torch's intra-op threads (and one inter-op thread where torch still allows it)."""
    import torch

    if torch.get_num_threads() != num_threads:
        torch.set_num_threads(num_threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # only allowed before the first parallel work; keep what is set
        pass
