"""Thermal drone detector: Yen's maximum-correlation threshold, closing, components, validity checks.

The paper thresholds the 8-bit thermal frame with Yen's method (Yen, Chang & Chang 1995) and
takes the drone's box from the foreground. Yen always returns a threshold, so on a frame without
a target it marks a large part of the scene as foreground (17-84 % of pixels on real clips).
This module therefore scores every connected component and accepts only blobs that look like a
small hot object: bounded area, contrast against their surroundings, fill ratio, aspect, and not
a line of thin text strokes (the on-screen overlay of real Anti-UAV frames). Every intermediate is
kept in :class:`ThermalResult` for the ``frame`` debug command.

Static warm fixtures (a lamp, a radiator, a VICON camera) pass every single-frame test. Two cues
separate them from the drone: the drone has a hot core (its motors) on a warm body where a fixture
is a uniform plate (the ``core`` term of the score), and a fixture is hot in the same place frame
after frame. :class:`StaticHeatModel` keeps, per coarse cell, how persistently it has been above
the threshold over the last seconds; the caller feeds it once per frame and passes it to
:func:`detect_thermal`, which rejects blobs lying mostly on persistently hot cells.

Pixel coordinates: origin at the top-left corner, boxes ``[x1, y1, x2, y2]`` px with ``x2``/``y2``
exclusive (a one-pixel blob at column 3 spans ``x1 = 3, x2 = 4``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# Reasons a candidate blob is rejected (stable strings: tests and the ``frame`` command use them).
REJECT_AREA_SMALL = "area_small"
REJECT_AREA_LARGE = "area_large"
REJECT_FILL = "fill_low"
REJECT_ASPECT = "aspect"
REJECT_CONTRAST = "contrast_low"
REJECT_BORDER = "touches_border"
REJECT_TEXT_STROKE = "thin_strokes"
REJECT_TEXT_ROW = "text_row"
REJECT_EXCLUDED = "excluded_zone"
REJECT_FG_FRACTION = "foreground_fraction"
REJECT_STATIC = "static_heat"


@dataclass(frozen=True, slots=True)
class ThermalParams:
    """Tuning of :func:`detect_thermal`; the defaults are the one configuration used everywhere.

    :param closing_px: side of the elliptical closing kernel that merges the motors' hot spots
        and the warm body into one blob (0 disables closing).
    :param hist_stride: the histogram samples every ``hist_stride``-th row and column of the
        whole frame (also with an ROI, so the threshold does not depend on the window).
    :param min_threshold: lower bound on the grey level used as threshold; Yen's value is raised
        to it (keeps a cold, flat frame from becoming all foreground).
    :param noise_k: the threshold is also at least ``median + noise_k * sigma`` of the frame's
        grey levels (sigma from the MAD): Yen can put its threshold inside the background's own
        noise when the target is tiny against a large warm fixture (0 disables).
    :param min_area_px / max_area_px: accepted blob area (pixels of the closed mask).
    :param min_side_px: the box's width and height must both be at least this (px).
    :param max_area_fraction: also reject blobs larger than this fraction of the searched area.
    :param min_fill: blob area / box area.
    :param max_aspect: max(w/h, h/w) of the box.
    :param min_contrast: blob's 90th-percentile grey minus the median of a ring around its box.
    :param ring_px: width of that ring (px), at least; it grows with the box (quarter of its size).
    :param max_fg_fraction: when Yen's foreground covers more than this fraction of the frame
        threshold is refined (Yen again on the histogram above it, up to ``max_refinements``
        times); if it still does, the frame is declared empty.
    :param reject_border: reject blobs whose box touches the border of the searched area (large
        warm regions at the image edge; blobs cut by the ROI, which are partial).
    :param stroke_max_px: a blob whose raw-mask pixels are all within this distance of the mask
        edge (distance-transform maximum) is thin strokes, i.e. text, unless it is small enough
        that a distant drone looks the same (``stroke_min_area_px``).
    :param stroke_min_area_px: the stroke test applies to blobs at least this big.
    :param text_row_min: a blob with at least this many similar-height neighbours side by side on
        the same text line is part of an overlay.
    :param exclude_xyxy_px: fixed zones (e.g. a known overlay) whose blobs are never accepted;
        ``()`` = none. Each entry ``(x1, y1, x2, y2)`` px.
    :param core_weight: weight of the hot-core term in the score: ``score = base * (1 - w + w *
        core)``, ``core = (max - median) / (max - ring median)`` inside the blob, in [0, 1] (0 for a
        uniform warm plate, near 1 for motors on a cooler body).
    :param grow: hysteresis: when Yen's threshold is above the floor (``min_threshold`` and the
        noise floor), blobs seeded above it grow into connected pixels above the floor.
    :param grow_max_fg_fraction: ... only when at most this fraction of the frame is above the floor.
    :param max_static_fraction: with a :class:`StaticHeatModel`, a blob whose sampled pixels are
        more than this fraction on static cells is rejected (``REJECT_STATIC``).
    """

    closing_px: int = 5
    hist_stride: int = 2
    min_threshold: int = 40
    noise_k: float = 4.0
    min_area_px: int = 20
    min_side_px: int = 4
    max_area_px: int = 12000
    max_area_fraction: float = 0.05
    min_fill: float = 0.18
    max_aspect: float = 4.0
    min_contrast: float = 35.0
    ring_px: int = 4
    max_fg_fraction: float = 0.5
    max_refinements: int = 3
    reject_border: bool = True
    stroke_max_px: float = 1.5
    stroke_min_area_px: int = 60
    text_row_min: int = 1
    exclude_xyxy_px: tuple[tuple[int, int, int, int], ...] = ()
    core_weight: float = 0.4
    max_static_fraction: float = 0.5
    grow: bool = True
    grow_max_fg_fraction: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 <= self.core_weight <= 1.0 or not 0.0 <= self.max_static_fraction <= 1.0:
            raise ValueError(f"expected core_weight and max_static_fraction in [0, 1], found "
                             f"{self.core_weight}, {self.max_static_fraction}")
        if self.closing_px < 0 or self.min_area_px < 1 or self.max_area_px < self.min_area_px:
            raise ValueError(f"expected closing_px >= 0 and 1 <= min_area_px <= max_area_px, found "
                             f"{self.closing_px}, {self.min_area_px}, {self.max_area_px}")


@dataclass(frozen=True, slots=True)
class BlobCandidate:
    """One connected component of the closed mask and why it was (not) accepted.

    :param box_xyxy_px: ``(4,)`` float64 full-image box, ``x2``/``y2`` exclusive.
    :param contrast: 90th-percentile grey inside minus ring median (grey levels).
    :param stroke_px: distance-transform maximum of the raw mask inside the blob (px).
    :param row_neighbours: similar blobs beside it on one line (text test).
    :param score: detection confidence in [0, 1] (contrast, size and hot core); 0 when rejected.
    :param reasons: rejection reasons (``REJECT_*``); empty when accepted.
    :param core: hot-core measure in [0, 1] (see ``ThermalParams.core_weight``); nan when skipped.
    :param static_fraction: fraction of the blob's sampled pixels on static cells of the
        :class:`StaticHeatModel` (0 without a model; nan when skipped).
    """

    box_xyxy_px: np.ndarray
    area_px: int
    fill: float
    aspect: float
    contrast: float
    stroke_px: float
    row_neighbours: int
    score: float
    reasons: tuple[str, ...]
    core: float = float("nan")
    static_fraction: float = 0.0

    @property
    def accepted(self) -> bool:
        return not self.reasons


@dataclass(frozen=True, slots=True)
class ThermalResult:
    """Everything :func:`detect_thermal` computed for one frame.

    :param histogram: ``(256,)`` int64 histogram of the whole frame (sampled, see ``hist_stride``).
    :param threshold: grey level used; foreground (blob seeds) is ``image > threshold``.
    :param grow_threshold: the floor blobs grew to (hysteresis), or None when they did not grow.
    :param yen_threshold: Yen's first value, before ``min_threshold`` and refinement.
    :param raw_mask / mask: ``(h, w)`` uint8 {0, 1} masks of the searched area (ROI or full frame),
        before and after closing (above ``grow_threshold`` when it is set).
    :param roi_xyxy_px: the searched area ``(4,)`` int, full frame when no ROI was given.
    :param candidates: every component of at least 2 px, with stats and rejection reasons.
    :param boxes_xyxy_px / scores: ``(K, 4)`` / ``(K,)`` accepted boxes (full-image px), best first.
    :param box_xyxy_px / score: the best accepted box, or None / 0.0 when the frame has no target.
    """

    histogram: np.ndarray = field(repr=False)
    threshold: int
    yen_threshold: int
    fg_fraction: float
    raw_mask: np.ndarray = field(repr=False)
    mask: np.ndarray = field(repr=False)
    roi_xyxy_px: np.ndarray
    candidates: tuple[BlobCandidate, ...]
    boxes_xyxy_px: np.ndarray
    scores: np.ndarray
    box_xyxy_px: np.ndarray | None
    score: float
    frame_rejection: str | None
    grow_threshold: int | None = None


def yen_threshold(histogram: np.ndarray) -> int:
    """Yen's maximum-correlation threshold of a 256-bin histogram (vectorised).

    Maximises ``TC(t) = -ln(sum_{i<=t} p_i^2 / P(t)^2) - ln(sum_{i>t} p_i^2 / (1 - P(t))^2)``.
    Foreground is ``grey > t``. A histogram with a single occupied bin returns that bin.

    :param histogram: ``(256,)`` counts (any non-negative numbers).
    """
    h = np.asarray(histogram, np.float64).reshape(-1)
    if h.shape != (256,):
        raise ValueError(f"expected a (256,) histogram, found shape {h.shape}")
    total = h.sum()
    if total <= 0:
        raise ValueError("expected a histogram with at least one count, found all zeros")
    p = h / total
    P = np.cumsum(p)
    sq = p * p
    below = np.cumsum(sq)
    above = np.cumsum(sq[::-1])[::-1]
    Pt = P[:-1]
    num = (Pt * (1.0 - Pt)) ** 2
    den = below[:-1] * above[1:]
    valid = (num > 0) & (den > 0)
    if not np.any(valid):
        return int(np.flatnonzero(h)[-1])
    crit = np.full(255, -np.inf)
    crit[valid] = np.log(num[valid] / den[valid])
    return int(np.argmax(crit))


def _noise_floor(hist: np.ndarray, k: float) -> int:
    """``median + k * 1.4826 * MAD`` of the grey levels (from the histogram); 0 when ``k <= 0``."""
    if k <= 0:
        return 0
    c = np.cumsum(hist)
    half = c[-1] / 2.0
    med = int(np.searchsorted(c, half))
    dev = np.abs(np.arange(256) - med)
    cd = np.cumsum(np.bincount(dev, weights=hist, minlength=256))
    mad = int(np.searchsorted(cd, half))
    return int(min(med + k * 1.4826 * max(mad, 1), 254))


def roi_around_box(box_xyxy_px: np.ndarray, image_shape: tuple[int, int], *, scale: float = 3.0,
                   min_size_px: int = 64) -> np.ndarray:
    """Search window around a (predicted) box: ``scale`` times its size, at least ``min_size_px``.

    :returns: ``(4,)`` int ``[x1, y1, x2, y2]`` clipped to the ``(H, W)`` image.
    """
    b = np.asarray(box_xyxy_px, np.float64).reshape(4)
    cx, cy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2
    hw = max((b[2] - b[0]) * scale, min_size_px) / 2
    hh = max((b[3] - b[1]) * scale, min_size_px) / 2
    H, W = image_shape
    x1, y1 = int(np.clip(np.floor(cx - hw), 0, W - 1)), int(np.clip(np.floor(cy - hh), 0, H - 1))
    x2, y2 = int(np.clip(np.ceil(cx + hw), x1 + 1, W)), int(np.clip(np.ceil(cy + hh), y1 + 1, H))
    return np.array([x1, y1, x2, y2], np.int64)


@dataclass(frozen=True, slots=True)
class StaticHeatParams:
    """Tuning of :class:`StaticHeatModel`.

    :param stride_px: cell size: the model samples every ``stride_px``-th row and column (px).
    :param tau_s: time constant of the running hot-fraction average (s).
    :param static_level: a cell is static when its running hot fraction is at least this.
    :param warmup_s: no cell is static before the model has seen this much time (s).
    """

    stride_px: int = 4
    tau_s: float = 2.0
    static_level: float = 0.85
    warmup_s: float = 0.5

    def __post_init__(self) -> None:
        if self.stride_px < 1 or not self.tau_s > 0 or not 0.0 < self.static_level <= 1.0 or self.warmup_s < 0:
            raise ValueError(f"expected stride_px >= 1, tau_s > 0, 0 < static_level <= 1, warmup_s >= 0, found "
                             f"{self.stride_px}, {self.tau_s}, {self.static_level}, {self.warmup_s}")


class StaticHeatModel:
    """Where the scene is hot frame after frame: a slow running average of ``image > threshold``.

    Per cell (every ``stride_px``-th pixel) it keeps the fraction of recent frames in which the
    pixel was above the frame's threshold, averaged with time constant ``tau_s`` (the plain mean of
    the frames seen while fewer than ``tau_s`` worth have been). A static fixture reaches 1; a
    moving drone covers a cell for a fraction of a second and stays low. Limitation: a drone that
    hovers on the same pixels for several ``tau_s`` becomes background too.

    Call :meth:`observe` once per frame *after* detecting in it (the detection uses the past).
    """

    def __init__(self, shape_px: tuple[int, int], *, params: StaticHeatParams = StaticHeatParams()) -> None:
        """:param shape_px: ``(H, W)`` of the frames that will be observed."""
        self.params = params
        self.shape_px = (int(shape_px[0]), int(shape_px[1]))
        s = params.stride_px
        self._hot = np.zeros(((self.shape_px[0] + s - 1) // s, (self.shape_px[1] + s - 1) // s), np.float32)
        self._n = 0
        self._seen_s = 0.0

    @property
    def hot_fraction(self) -> np.ndarray:
        """``(ceil(H / s), ceil(W / s))`` float32 running hot fraction in [0, 1] (a copy)."""
        return self._hot.copy()

    def observe(self, image_u8: np.ndarray, threshold: int, *, dt_s: float) -> None:
        """Add one frame: ``image_u8`` ``(H, W)`` uint8, hot where ``> threshold``; ``dt_s`` since the last (s)."""
        img = np.asarray(image_u8)
        if img.ndim == 3:
            img = img[..., 0]
        if img.shape != self.shape_px:
            raise ValueError(f"expected a frame of shape {self.shape_px}, found {img.shape}")
        if dt_s < 0 or not np.isfinite(dt_s):
            raise ValueError(f"expected dt_s >= 0, found {dt_s}")
        s = self.params.stride_px
        hot = (img[::s, ::s] > threshold).astype(np.float32)
        self._n += 1
        if self._n > 1:
            self._seen_s += float(dt_s)
        a = max(1.0 / self._n, 1.0 - float(np.exp(-float(dt_s) / self.params.tau_s)))
        self._hot += np.float32(a) * (hot - self._hot)

    def static_cells(self) -> np.ndarray | None:
        """``(ceil(H / s), ceil(W / s))`` bool static cells, or None while warming up."""
        if self._n == 0 or self._seen_s < self.params.warmup_s:
            return None
        return self._hot >= self.params.static_level


def _text_row_counts(boxes: np.ndarray) -> np.ndarray:
    """For each box, how many other boxes of similar height sit beside it on the same line."""
    n = len(boxes)
    if n < 2:
        return np.zeros(n, np.int64)
    h = boxes[:, 3] - boxes[:, 1]
    cy = (boxes[:, 1] + boxes[:, 3]) / 2
    hi, hj = h[:, None], h[None, :]
    same_line = np.abs(cy[:, None] - cy[None, :]) < 0.35 * np.maximum(hi, hj)
    similar = (np.minimum(hi, hj) / np.maximum(np.maximum(hi, hj), 1)) > 0.55
    gap = np.maximum(boxes[None, :, 0] - boxes[:, None, 2], boxes[:, None, 0] - boxes[None, :, 2])
    near = gap < 1.5 * np.maximum(hi, hj)
    m = same_line & similar & near & (np.minimum(hi, hj) >= 5)
    np.fill_diagonal(m, False)
    counts = m.sum(axis=1)
    # Punctuation (dots, hyphens, colons) on a text line: smaller than the line's glyphs, inside
    # their vertical extent and next to one of them.
    line = counts > 0
    inside = ((boxes[:, None, 1] >= boxes[None, :, 1] - 0.2 * hj)
              & (boxes[:, None, 3] <= boxes[None, :, 3] + 0.2 * hj) & (hi < hj))
    punct = inside & (gap < hj) & line[None, :]
    np.fill_diagonal(punct, False)
    return counts + punct.sum(axis=1)


def detect_thermal(image_u8: np.ndarray, *, params: ThermalParams = ThermalParams(),
                   roi_xyxy: np.ndarray | None = None, static: StaticHeatModel | None = None) -> ThermalResult:
    """Detect the drone in one thermal frame.

    :param image_u8: ``(H, W)`` uint8 grey frame (a 3-channel grey frame is accepted and its first
        channel used).
    :param params: tuning; see :class:`ThermalParams`.
    :param roi_xyxy: ``(4,)`` ``[x1, y1, x2, y2]`` px search window (e.g. from the track), or None
        for the full frame. Blob statistics are computed inside the window only (the threshold
        always comes from the whole frame).
    :param static: the recording's :class:`StaticHeatModel` (fed with the previous frames), or
        None: then no blob is rejected as static heat.
    :returns: a :class:`ThermalResult`; ``box_xyxy_px`` is None when no blob passes the checks.
    """
    img = np.asarray(image_u8)
    if img.ndim == 3:
        img = img[..., 0]
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"expected a (H, W) uint8 image, found shape {img.shape} dtype {img.dtype}")
    H, W = img.shape
    if static is not None and static.shape_px != (H, W):
        raise ValueError(f"expected a static model of shape {(H, W)}, found {static.shape_px}")
    if roi_xyxy is None:
        roi = np.array([0, 0, W, H], np.int64)
    else:
        r = np.asarray(roi_xyxy, np.float64).reshape(4)
        x1, y1 = int(np.clip(r[0], 0, W - 1)), int(np.clip(r[1], 0, H - 1))
        roi = np.array([x1, y1, int(np.clip(r[2], x1 + 1, W)), int(np.clip(r[3], y1 + 1, H))], np.int64)
    ox, oy = int(roi[0]), int(roi[1])
    sub = img[oy:int(roi[3]), ox:int(roi[2])]
    if not sub.flags.c_contiguous:
        sub = np.ascontiguousarray(sub)
    # The threshold comes from the whole frame (sampled every ``hist_stride`` px): Yen inside a
    # small window around the drone would split it into its hot spots.
    st_ = max(int(params.hist_stride), 1)
    hsrc = img if st_ == 1 else np.ascontiguousarray(img[::st_, ::st_])
    hist = cv2.calcHist([hsrc], [0], None, [256], [0, 256]).reshape(256).astype(np.int64)
    yen = yen_threshold(hist)
    floor = max(params.min_threshold, _noise_floor(hist, params.noise_k))
    thr = max(yen, floor)
    fg_fraction = float(hist[thr + 1:].sum()) / hsrc.size
    # A target of a few dozen pixels leaves the histogram unimodal and Yen splits the background
    # itself: re-apply Yen to the part above the threshold until the foreground is plausible.
    for _ in range(params.max_refinements):
        if fg_fraction <= params.max_fg_fraction or thr >= 254 or hist[thr + 1:].sum() == 0:
            break
        upper = hist.copy()
        upper[:thr + 1] = 0
        thr = max(yen_threshold(upper), thr + 1)
        fg_fraction = float(hist[thr + 1:].sum()) / hsrc.size
    seed = raw = (sub > thr).view(np.uint8)
    # Hysteresis: when Yen sits above the noise floor (hot motors on a smaller, cooler body), blobs
    # grow from the pixels above Yen's threshold into the connected pixels above the floor, so
    # the body joins its motors. Only while the floor's foreground stays small.
    grow = params.grow and floor < thr and hist[floor + 1:].sum() <= params.grow_max_fg_fraction * hsrc.size
    low = floor if grow else None
    if low is not None:
        raw = (sub > low).view(np.uint8)
    if params.closing_px > 1:
        mask = _close_occupied(raw, params.closing_px)
    else:
        mask = raw
    empty4 = np.zeros((0, 4), np.float64)

    def result(cands: tuple[BlobCandidate, ...], boxes: np.ndarray, scores: np.ndarray,
               rejection: str | None) -> ThermalResult:
        best = boxes[0].copy() if len(boxes) else None
        return ThermalResult(hist, thr, yen, fg_fraction, raw, mask, roi, cands, boxes, scores,
                             best, float(scores[0]) if len(scores) else 0.0, rejection, low)

    if fg_fraction > params.max_fg_fraction:
        return result((), empty4, np.zeros(0), REJECT_FG_FRACTION)

    cells = static.static_cells() if static is not None else None
    sc = static.params.stride_px if static is not None else 1
    # Components only where the mask has pixels: horizontal bands of occupied rows, each cropped
    # to its occupied columns (a component never crosses an empty row). Same components, same
    # order as one call on the whole mask, at a fraction of the cost on a sparse mask.
    pieces = _occupied_pieces(mask)
    comp_stats: list[np.ndarray] = []
    comp_ref: list[tuple[np.ndarray, int, int, int]] = []  # (labels, y0, x0, label) per component
    for y0, y1, x0, x1 in pieces:
        n_p, lab_img, st_p, _ = cv2.connectedComponentsWithStats(mask[y0:y1, x0:x1], connectivity=8)
        st_p = st_p[1:]
        ok_p = st_p[:, cv2.CC_STAT_AREA] >= 2
        if low is not None:  # grown blobs must hold a seed
            ok_p &= np.bincount(lab_img[seed[y0:y1, x0:x1] > 0], minlength=n_p)[1:] > 0
        keep_p = np.flatnonzero(ok_p)
        if not len(keep_p):
            continue
        sel = st_p[keep_p].copy()
        sel[:, 0] += x0
        sel[:, 1] += y0
        comp_stats.append(sel)
        comp_ref.extend((lab_img, y0, x0, int(k) + 1) for k in keep_p)
    st = np.concatenate(comp_stats) if comp_stats else np.zeros((0, 5), np.int32)
    boxes_local = np.stack([st[:, 0], st[:, 1], st[:, 0] + st[:, 2], st[:, 1] + st[:, 3]], 1).astype(np.float64)
    rows = _text_row_counts(boxes_local)
    sh, sw = sub.shape
    max_area = min(params.max_area_px, params.max_area_fraction * sub.size)
    cands: list[BlobCandidate] = []
    acc_boxes: list[np.ndarray] = []
    acc_scores: list[float] = []
    nan = float("nan")
    for i, (lab_img, py0, px0, lab) in enumerate(comp_ref):
        x, y, w, h, area = (int(v) for v in st[i])
        box = boxes_local[i] + np.array([ox, oy, ox, oy], np.float64)
        fill = area / float(w * h)
        aspect = max(w / h, h / w)
        reasons: list[str] = []
        if area < params.min_area_px or min(w, h) < params.min_side_px:
            reasons.append(REJECT_AREA_SMALL)
        if area > max_area:
            reasons.append(REJECT_AREA_LARGE)
        if reasons:  # cheap rejections: skip the pixel statistics
            cands.append(BlobCandidate(box, area, fill, aspect, nan, nan, int(rows[i]), 0.0, tuple(reasons), nan, nan))
            continue
        if fill < params.min_fill:
            reasons.append(REJECT_FILL)
        if aspect > params.max_aspect:
            reasons.append(REJECT_ASPECT)
        if params.reject_border and (x <= 0 or y <= 0 or x + w >= sw or y + h >= sh):
            reasons.append(REJECT_BORDER)
        if rows[i] >= params.text_row_min:
            reasons.append(REJECT_TEXT_ROW)
        for zx1, zy1, zx2, zy2 in params.exclude_xyxy_px:
            if box[0] < zx2 and box[2] > zx1 and box[1] < zy2 and box[3] > zy1:
                reasons.append(REJECT_EXCLUDED)
                break
        # Pixel statistics on the blob's box and a ring around it.
        blob = lab_img[y - py0:y - py0 + h, x - px0:x - px0 + w] == lab
        patch = sub[y:y + h, x:x + w]
        inside = patch[blob]
        peak = float(np.percentile(inside, 90))
        m = max(params.ring_px, (w + h) // 8)
        rx1, ry1, rx2, ry2 = max(x - m, 0), max(y - m, 0), min(x + w + m, sw), min(y + h + m, sh)
        ring_img = sub[ry1:ry2, rx1:rx2]
        ring_sel = np.ones(ring_img.shape, bool)
        ring_sel[y - ry1:y - ry1 + h, x - rx1:x - rx1 + w] = False
        ring = ring_img[ring_sel]
        ring_med = float(np.median(ring)) if ring.size else peak
        contrast = peak - ring_med
        if contrast < params.min_contrast:
            reasons.append(REJECT_CONTRAST)
        top = float(inside.max())
        core = float(np.clip((top - float(np.median(inside))) / max(top - ring_med, 1.0), 0.0, 1.0))
        static_fraction = 0.0
        if cells is not None:
            gx, gy = x + ox, y + oy
            jx0, iy0 = -(-gx // sc), -(-gy // sc)
            sb = blob[iy0 * sc - gy::sc, jx0 * sc - gx::sc]
            n_s = int(sb.sum())
            if n_s:
                cs = cells[iy0:iy0 + sb.shape[0], jx0:jx0 + sb.shape[1]]
                static_fraction = float((cs & sb).sum()) / n_s
            if static_fraction > params.max_static_fraction:
                reasons.append(REJECT_STATIC)
        raw_blob = np.pad((raw[y:y + h, x:x + w] > 0) & blob, 1).view(np.uint8)
        stroke = float(cv2.distanceTransform(raw_blob, cv2.DIST_L2, 3).max())
        if area >= params.stroke_min_area_px and stroke <= params.stroke_max_px:
            reasons.append(REJECT_TEXT_STROKE)
        score = 0.0
        if not reasons:
            base = float(np.clip(contrast / 100.0, 0.0, 1.0) * (0.5 + 0.5 * min(area / 60.0, 1.0)))
            score = base * (1.0 - params.core_weight + params.core_weight * core)
            acc_boxes.append(box)
            acc_scores.append(score)
        cands.append(BlobCandidate(box, area, fill, aspect, contrast, stroke, int(rows[i]), score, tuple(reasons),
                                   core, static_fraction))
    if not acc_boxes:
        return result(tuple(cands), empty4, np.zeros(0), None)
    order = np.argsort(-np.asarray(acc_scores), kind="stable")
    return result(tuple(cands), np.asarray(acc_boxes)[order], np.asarray(acc_scores)[order], None)


def _close_occupied(raw: np.ndarray, size_px: int, *, max_pieces: int = 16) -> np.ndarray:
    """Elliptical closing of ``raw`` computed only around its occupied rows and columns.

    Equal to ``cv2.morphologyEx(raw, MORPH_CLOSE, ellipse(size_px))`` on the whole mask: the
    closing is non-zero only within ``r = size_px // 2`` of a raw pixel and depends on raw pixels
    within ``2 r``, so bands of occupied rows closer than ``4 r + 2`` are merged and each is closed
    in a crop with a ``2 r`` margin.
    """
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size_px, size_px))
    r = size_px // 2
    H, W = raw.shape
    pieces = _occupied_pieces(raw, max_pieces=max_pieces, merge_gap=4 * r + 2)
    if len(pieces) == 1 and pieces[0] == (0, H, 0, W):
        return cv2.morphologyEx(raw, cv2.MORPH_CLOSE, k)
    out = np.zeros_like(raw)
    m = 2 * r
    for y0, y1, x0, x1 in pieces:
        y0, y1, x0, x1 = max(y0 - m, 0), min(y1 + m, H), max(x0 - m, 0), min(x1 + m, W)
        out[y0:y1, x0:x1] = cv2.morphologyEx(raw[y0:y1, x0:x1], cv2.MORPH_CLOSE, k)
    return out


def _occupied_pieces(mask: np.ndarray, *, max_pieces: int = 16, merge_gap: int = 1) -> list[tuple[int, int, int, int]]:
    """``(y0, y1, x0, x1)`` crops covering every non-zero pixel of ``mask``, in raster order.

    Each crop is a maximal run of rows holding non-zero pixels, cut to its occupied columns: no
    8-connected component crosses a crop's edge. More than ``max_pieces`` runs (a noisy mask):
    one crop, the whole mask. Runs separated by fewer than ``merge_gap`` empty rows are merged.
    """
    occ = cv2.reduce(mask, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(-1)  # REDUCE_MAX is 100x slower
    ys = np.flatnonzero(occ)
    if not len(ys):
        return []
    cut = np.flatnonzero(np.diff(ys) > merge_gap)
    starts = np.concatenate([ys[:1], ys[cut + 1]])
    ends = np.concatenate([ys[cut], ys[-1:]]) + 1
    if len(starts) > max_pieces:
        return [(0, mask.shape[0], 0, mask.shape[1])]
    out = []
    for y0, y1 in zip(starts.tolist(), ends.tolist()):
        xs = np.flatnonzero(cv2.reduce(mask[y0:y1], 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(-1))
        out.append((y0, y1, int(xs[0]), int(xs[-1]) + 1))
    return out
