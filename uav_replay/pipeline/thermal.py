"""Thermal drone detector: Yen's maximum-correlation threshold, closing, components, validity checks;
or a local-contrast threshold grown from the hot core to the warm body (``method="local"``).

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

On long recordings a thresholded history has two faults: a fixture kept below the threshold while
the hotter drone drives the camera's automatic gain control (AGC) is never learnt and looks new
when the drone leaves and the AGC rescales; and a hovering drone is learnt like a fixture.
:class:`ThermalBackground` models the grey levels instead: each frame's gain and offset against
the background are fitted robustly on a sparse grid (undoing the AGC) before comparing, it learns
slowly, never under the boxes the caller excludes (the confirmed track's), and only counts after
a warm-up of consecutive video-rate frames (a sequence of stills one second apart never arms it).
Blobs that are mostly background in that model are rejected (``REJECT_BACKGROUND``).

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
REJECT_BACKGROUND = "background"
REJECT_CLUTTER = "clutter"

# Detection methods (``ThermalParams.method``): local contrast (default) or the paper's global Yen threshold.
METHOD_LOCAL = "local"
METHOD_YEN = "yen"
METHODS = (METHOD_LOCAL, METHOD_YEN)
# The real Svanström clips' labels (320 x 256) box the whole airframe: median label minus grown
# blob 7.1 x 4.9 px on the training clips (slope 1.1 / 0.7 against the blob's size, so a margin,
# not a factor); with it 100 % of their labelled frames reach IoU 0.3 when the blob is found,
# without it 62 % (the blob alone is the warm 40-60 % of the label's area).
CLIP_BOX_MARGIN_PX = (7.0, 5.0)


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
    :param max_background_fraction: with an armed :class:`ThermalBackground`, a blob whose sampled
        pixels are more than this fraction background-like is rejected (``REJECT_BACKGROUND``).
    :param max_border_background_fraction: with an armed :class:`ThermalBackground`, a blob touching
        the frame's border (not only the window's) is kept when at most this fraction of it is
        background: a drone entering or leaving the view, not a warm region at the image edge.
        A blob mostly background but with a new part (a drone in front of a fixture) is cut to the
        box of its new part (:meth:`ThermalBackground.novel_box`).
    :param text_max_height_px: only blobs at most this tall (px) count as glyphs in the text-row
        test (overlay text is 8-20 px tall on 640 x 512 frames; a close drone's motor beside its
        body is not a line of text).
    :param merge_gap: accepted blobs closer than ``merge_gap`` times the larger one's smaller side
        (and at least ``closing_px``) in both x and y are one target: a close drone's motors and
        body separate under the threshold. Their union box is reported (0 disables).
    :param method: ``"yen"`` (default, the rig's): the paper's global Yen threshold with the checks
        above (14.7 % of the held-out real clips' labelled frames at IoU >= 0.3); ``"local"``:
        local-contrast seeds grown from the hot core to the warm body (:func:`_detect_local`;
        with :func:`clip_params` 90.9 % there; 98-99.7 % correct on the simulated default and
        warm-fixture halls, where Yen has 99.7 % and 88.5-91.9 %: README, bench_thermal_heldout).
        Not yet the rig's default: a close drone larger than the background's median (80 px on
        640 x 512) is lost in it, and its whole-frame search is slower (40 fps at 640 x 512).
        The parameters below are the local method's; the ones above are Yen's, except
        ``max_area_fraction``, ``max_aspect`` and ``max_background_fraction``, which both use.
    :param local_cells: the coarse background is a median on a grid of about this many cells
        across the frame's width (8 px cells on 320 x 256 frames, 16 px on 640 x 512).
    :param local_median_cells: side of that median (odd, cells): a target covering less than
        half of it stays out of the background (5: 40 px on 320 x 256 frames; 9 there lost the
        drones near the tree line: 55 % instead of 94 % of the training subset's frames).
    :param local_seed_k / local_seed_min: a seed pixel is above the coarse background by at least
        ``local_seed_k`` robust sigmas of the frame's residual and ``local_seed_min`` grey levels.
    :param local_grow_frac: a seed grows into the connected pixels above ``ring + f * (peak - ring)``
        (``ring`` = median of a ring around it): the motors' hot spots join through the warm body.
    :param local_min_contrast: peak minus ring median, grey levels.
    :param local_max_ring_noise: the ring's robust sigma at most this fraction of the contrast (a
        blob in the tree line or in clouds sits in a ring as busy as itself).
    :param local_max_activity: a seed is skipped when the coarse background's local activity
        (median absolute deviation of the cells around it) exceeds this fraction of its peak.
    :param local_min_area_px: grown blob area, px. :param local_max_seeds: strongest seeds examined.
    :param local_border_px: blobs within this many px of the frame's edge are rejected (the real
        clips' encoder leaves a bright last row).
    :param box_margin_px: ``(w, h)`` px added to the grown box (half on each side) for a truth
        convention that boxes the airframe beyond its warm pixels (propellers at air temperature,
        blur). ``(0, 0)``: the simulator's truth boxes its warm parts. :data:`CLIP_BOX_MARGIN_PX`
        is the real clips' (Svanström labels).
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
    max_background_fraction: float = 0.5
    max_border_background_fraction: float = 0.1
    text_max_height_px: int = 22
    merge_gap: float = 0.25
    method: str = METHOD_YEN
    local_cells: int = 40
    local_median_cells: int = 5
    local_seed_k: float = 5.0
    local_seed_min: float = 14.0
    local_grow_frac: float = 0.12
    local_min_contrast: float = 20.0
    local_max_ring_noise: float = 0.25
    local_max_activity: float = 0.15
    local_min_area_px: int = 4
    local_max_seeds: int = 8
    local_border_px: int = 4
    box_margin_px: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"expected method in {', '.join(METHODS)}, found {self.method!r}")
        if self.local_median_cells < 3 or self.local_median_cells % 2 == 0:
            raise ValueError(f"expected an odd local_median_cells >= 3, found {self.local_median_cells}")
        if not 0.0 < self.local_grow_frac < 1.0 or self.local_cells < 3 or self.local_max_seeds < 1:
            raise ValueError(f"expected 0 < local_grow_frac < 1, local_cells >= 3, local_max_seeds >= 1, found "
                             f"{self.local_grow_frac}, {self.local_cells}, {self.local_max_seeds}")
        if not 0.0 <= self.core_weight <= 1.0 or not 0.0 <= self.max_static_fraction <= 1.0 \
                or not 0.0 <= self.max_background_fraction <= 1.0:
            raise ValueError(f"expected core_weight, max_static_fraction and max_background_fraction in [0, 1], "
                             f"found {self.core_weight}, {self.max_static_fraction}, {self.max_background_fraction}")
        if self.merge_gap < 0:
            raise ValueError(f"expected merge_gap >= 0, found {self.merge_gap}")
        if self.closing_px < 0 or self.min_area_px < 1 or self.max_area_px < self.min_area_px:
            raise ValueError(f"expected closing_px >= 0 and 1 <= min_area_px <= max_area_px, found "
                             f"{self.closing_px}, {self.min_area_px}, {self.max_area_px}")


def clip_params() -> "ThermalParams":
    """The configuration for outdoor video with a moving camera (the real Svanström clips).

    Tuned on the training clips only (:mod:`uav_replay.app.clips` split): contrast >= 100 and
    area <= 600 px, because the drones' accepted blobs there have contrast 137-190 and area 13-206
    px (5th-95th percentile) where half of the negatives' (birds, airplanes, helicopters) have a
    contrast under 112 or an area over 182 px; on a 26-clip training subset this keeps 94.0 % of
    the labelled frames at IoU >= 0.3 and halves the negatives' boxed frames (76 % -> 50 %).
    """
    return ThermalParams(method=METHOD_LOCAL, box_margin_px=CLIP_BOX_MARGIN_PX, local_min_contrast=100.0, max_area_px=600)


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
    :param background_fraction: fraction of the blob's sampled pixels that look like the
        :class:`ThermalBackground` (0 without an armed model; nan when skipped).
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
    background_fraction: float = 0.0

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
    :param boxes_xyxy_px / scores: ``(K, 4)`` / ``(K,)`` accepted boxes (full-image px), best first;
        accepted blobs within ``ThermalParams.merge_gap`` of each other give one union box.
    :param background_fit: the frame's AGC fit against the :class:`ThermalBackground`, or None
        when no armed model was given.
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
    background_fit: "BackgroundFit | None" = None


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


@dataclass(frozen=True, slots=True)
class BackgroundParams:
    """Tuning of :class:`ThermalBackground`.

    :param stride_px: model resolution: every ``stride_px``-th row and column (px).
    :param fit_stride_px: the gain/offset fit samples every ``fit_stride_px``-th row and column
        (px; a multiple of ``stride_px``).
    :param tau_s: time constant of learning a brighter (warmer) background (s): slow, so a target
        that stops untracked stays foreground for several ``tau_s``.
    :param tau_down_s: time constant of learning a darker background (s): fast, so where a warm
        target was when the model started is forgotten soon after it moves away.
    :param trust_s: a cell is trusted (can make a blob background) once it has been learnt, i.e.
        observed outside the excluded boxes, for this long since the (re)start (s): what sat under
        the track from the start is never background.
    :param warmup_frames: consecutive observed frames at video rate before the model is armed.
    :param max_gap_s: a gap longer than this between observed frames (s) restarts the model: the
        background is re-learnt from the next frame and the warm-up starts again.
    :param min_delta: a pixel is foreground when its normalised grey is at least this much above
        the background's (grey levels) ...
    :param noise_k: ... and at least ``noise_k`` times the fit's robust residual sigma.
    :param exclude_grow: excluded boxes grow by this fraction of their size on each side, plus
        ``exclude_margin_px``.
    """

    stride_px: int = 4
    fit_stride_px: int = 16
    tau_s: float = 5.0
    tau_down_s: float = 0.5
    trust_s: float = 1.0
    warmup_frames: int = 15
    max_gap_s: float = 0.2
    min_delta: float = 12.0
    noise_k: float = 5.0
    exclude_grow: float = 0.25
    exclude_margin_px: int = 4

    def __post_init__(self) -> None:
        if self.stride_px < 1 or self.fit_stride_px < self.stride_px or self.fit_stride_px % self.stride_px:
            raise ValueError(f"expected stride_px >= 1 and fit_stride_px a multiple of it, found "
                             f"{self.stride_px}, {self.fit_stride_px}")
        if not (self.tau_s > 0 and self.tau_down_s > 0 and self.trust_s >= 0 and self.warmup_frames >= 1
                and self.max_gap_s > 0):
            raise ValueError(f"expected tau_s, tau_down_s > 0, trust_s >= 0, warmup_frames >= 1, max_gap_s > 0, "
                             f"found {self.tau_s}, {self.tau_down_s}, {self.trust_s}, {self.warmup_frames}, "
                             f"{self.max_gap_s}")


@dataclass(frozen=True, slots=True)
class BackgroundFit:
    """One frame against the background: ``frame ~ gain * background + offset`` (grey levels).

    :param sigma: robust (MAD) residual std of the fit (grey levels of the background).
    :param delta: foreground margin above the background in its grey levels
        (``max(min_delta, noise_k * sigma)``).
    :param samples: grid samples the fit used (unsaturated inliers).
    """

    gain: float
    offset: float
    sigma: float
    delta: float
    samples: int


class ThermalBackground:
    """Grey-level background of a fixed thermal camera, normalised for the AGC, learnt slowly.

    Per cell (every ``stride_px``-th pixel) it keeps the background grey level ``B`` in the units
    of the frames it learnt from. Each new frame is first mapped onto ``B``: ``gain`` and
    ``offset`` are fitted by least squares on a sparse grid, re-fitted once on the inliers (the
    target and saturated pixels drop out), so an AGC rescale moves nothing. ``B`` then follows the
    normalised frame (plain mean over the first frames, then time constants ``tau_s`` upwards and
    ``tau_down_s`` downwards), except inside the excluded boxes: a tracked target that hovers
    never becomes background. A blob pixel is background-like when its cell is trusted and its
    normalised grey is less than ``delta`` above ``B`` (or ``B`` is saturated).

    Call :meth:`observe` once per frame *after* detecting in it, with the confirmed track's box.
    """

    def __init__(self, shape_px: tuple[int, int], *, params: BackgroundParams = BackgroundParams()) -> None:
        """:param shape_px: ``(H, W)`` of the frames that will be observed."""
        self.params = params
        self.shape_px = (int(shape_px[0]), int(shape_px[1]))
        s = params.stride_px
        self._grid = ((self.shape_px[0] + s - 1) // s, (self.shape_px[1] + s - 1) // s)
        self._bg = np.zeros(self._grid, np.float32)
        self._excluded_s = np.zeros(self._grid, np.float32)  # time each cell spent excluded (s)
        self._seen_s = 0.0  # time learnt since the (re)start (s)
        self._n = 0  # frames learnt since the (re)start
        self._run = 0  # consecutive frames at video rate

    @property
    def armed(self) -> bool:
        """True once ``warmup_frames`` consecutive frames at video rate were observed."""
        return self._run >= self.params.warmup_frames

    @property
    def background(self) -> np.ndarray:
        """``(ceil(H / s), ceil(W / s))`` float32 background grey levels (a copy)."""
        return self._bg.copy()

    @property
    def trusted(self) -> np.ndarray:
        """``(ceil(H / s), ceil(W / s))`` bool cells that can make a blob background."""
        return self._trusted(slice(None), slice(None))

    def _trusted(self, rows: slice, cols: slice) -> np.ndarray:
        return (np.float32(self._seen_s) - self._excluded_s[rows, cols]) >= np.float32(self.params.trust_s)

    def _check(self, image_u8: np.ndarray) -> np.ndarray:
        img = np.asarray(image_u8)
        if img.ndim == 3:
            img = img[..., 0]
        if img.shape != self.shape_px:
            raise ValueError(f"expected a frame of shape {self.shape_px}, found {img.shape}")
        return img

    def _fit(self, img: np.ndarray) -> BackgroundFit:
        p = self.params
        g, k = p.fit_stride_px, p.fit_stride_px // p.stride_px
        f = img[::g, ::g].reshape(-1).astype(np.float32)
        b = self._bg[::k, ::k].reshape(-1)  # ceil(ceil(H / s) / k) == ceil(H / g): the same points
        ok = (f > 1) & (f < 254) & (b > 1) & (b < 254)
        f, b = f[ok], b[ok]
        fb, bb = f, b
        gain, offset, sigma = 1.0, 0.0, 0.0
        for it in range(2):  # least squares, then again on its inliers (target, clipped pixels out)
            n = fb.size
            if n < 16:
                break
            mb, mf = float(bb.sum()) / n, float(fb.sum()) / n
            db = bb - np.float32(mb)
            vb = float(db @ db) / n
            if vb < 4.0:  # a flat background: the gain is undetermined, only the offset moves
                gain, offset = 1.0, mf - mb
            else:
                gain = min(max(float(db @ fb) / n / vb, 0.2), 5.0)
                offset = mf - gain * mb
            r = np.abs(f - (np.float32(gain) * b + np.float32(offset)))  # over every usable sample
            sigma = 1.4826 * float(np.partition(r, r.size // 2)[r.size // 2]) + 1e-3
            keep = r <= max(3.0 * sigma, 2.0)
            fb, bb = f[keep], b[keep]
        sigma /= gain
        return BackgroundFit(gain, offset, sigma, max(p.min_delta, p.noise_k * sigma), int(fb.size))

    def fit(self, image_u8: np.ndarray) -> BackgroundFit | None:
        """The frame's gain/offset against the background, or None while the model is not armed."""
        img = self._check(image_u8)
        if not self.armed:
            return None
        return self._fit(img)

    def background_fraction(self, image_u8: np.ndarray, fit: BackgroundFit, blob: np.ndarray,
                            x0_px: int, y0_px: int) -> float:
        """Share of a blob's sampled pixels that look like the background (0 when none is sampled).

        :param blob: ``(h, w)`` bool blob mask whose top-left pixel is ``(x0_px, y0_px)`` in the frame.
        """
        sb, like, _, _ = self._sampled_likeness(image_u8, fit, blob, x0_px, y0_px)
        n = int(sb.sum())
        return float((like & sb).sum()) / n if n else 0.0

    def _sampled_likeness(self, image_u8: np.ndarray, fit: BackgroundFit, blob: np.ndarray, x0_px: int,
                          y0_px: int) -> tuple[np.ndarray, np.ndarray, int, int]:
        """The blob sampled on the model's grid and which samples look like trusted background.

        :returns: ``(sampled_blob, background_like, iy0, jx0)``: two ``(h, w)`` bool grids and the
            grid cell of their top-left sample.
        """
        s = self.params.stride_px
        jx0, iy0 = -(-x0_px // s), -(-y0_px // s)
        sb = blob[iy0 * s - y0_px::s, jx0 * s - x0_px::s]
        h, w = sb.shape
        img = np.asarray(image_u8)
        if img.ndim == 3:
            img = img[..., 0]
        f = img[iy0 * s:(iy0 + h) * s:s, jx0 * s:(jx0 + w) * s:s].astype(np.float32)
        bg = self._bg[iy0:iy0 + h, jx0:jx0 + w]
        fn = (f - np.float32(fit.offset)) / np.float32(fit.gain)
        like = ((fn - bg) < fit.delta) | (bg >= 253.0)
        like &= self._trusted(slice(iy0, iy0 + h), slice(jx0, jx0 + w))
        return sb, like, iy0, jx0

    def novel_box(self, image_u8: np.ndarray, fit: BackgroundFit, blob: np.ndarray, x0_px: int, y0_px: int,
                  *, min_samples: int = 4) -> np.ndarray | None:
        """``(4,)`` box (px) of a blob's sampled pixels that are *not* background, or None when fewer
        than ``min_samples`` are: the target's part of a blob it forms with a warm fixture behind it.

        Same arguments as :meth:`background_fraction`; the box is grown by half a cell and clipped
        to the blob's box.
        """
        s = self.params.stride_px
        sb, like, iy0, jx0 = self._sampled_likeness(image_u8, fit, blob, x0_px, y0_px)
        if not sb.any():
            return None
        ys, xs = np.nonzero(sb & ~like)
        if len(ys) < min_samples:
            return None
        half = s / 2.0
        bh, bw = blob.shape
        x1 = max((jx0 + xs.min()) * s - half, x0_px)
        y1 = max((iy0 + ys.min()) * s - half, y0_px)
        x2 = min((jx0 + xs.max()) * s + 1 + half, x0_px + bw)
        y2 = min((iy0 + ys.max()) * s + 1 + half, y0_px + bh)
        return np.array([x1, y1, x2, y2], np.float64)

    def observe(self, image_u8: np.ndarray, *, dt_s: float, exclude_xyxy_px: np.ndarray | None = None,
                fit: BackgroundFit | None = None) -> None:
        """Learn one frame.

        :param image_u8: ``(H, W)`` uint8 frame.
        :param dt_s: time since the previously observed frame (s; ignored for the first).
        :param exclude_xyxy_px: ``(K, 4)`` ``[x1, y1, x2, y2]`` px boxes not to learn (the
            confirmed track's), grown by ``exclude_grow`` and ``exclude_margin_px``; None = none.
        :param fit: this frame's fit against the current background when already computed
            (``ThermalResult.background_fit``); None = fit here.
        """
        img = self._check(image_u8)
        if dt_s < 0 or not np.isfinite(dt_s):
            raise ValueError(f"expected dt_s >= 0, found {dt_s}")
        p = self.params
        s = p.stride_px
        f = img[::s, ::s]
        if self._n > 0 and dt_s > p.max_gap_s:  # a gap: the scene and the AGC may have changed
            self._n = self._run = 0
        if self._n == 0:
            self._bg[:] = f
            self._excluded_s[:] = 0.0
            self._seen_s = 0.0
            self._n, self._run = 1, 1
            return
        if fit is None:
            fit = self._fit(img)
        self._n += 1
        self._run += 1
        up = max(1.0 / self._n, 1.0 - float(np.exp(-dt_s / p.tau_s)))
        down = max(1.0 / self._n, 1.0 - float(np.exp(-dt_s / p.tau_down_s)))
        # Cells under the excluded boxes (grown; their union) are not learnt.
        kept = []
        if exclude_xyxy_px is not None:
            for x1, y1, x2, y2 in np.asarray(exclude_xyxy_px, np.float64).reshape(-1, 4):
                gx, gy = p.exclude_grow * (x2 - x1) + p.exclude_margin_px, p.exclude_grow * (y2 - y1) + p.exclude_margin_px
                c1, r1 = max(int(np.floor((x1 - gx) / s)), 0), max(int(np.floor((y1 - gy) / s)), 0)
                c2 = min(int(np.ceil((x2 + gx) / s)), self._grid[1])
                r2 = min(int(np.ceil((y2 + gy) / s)), self._grid[0])
                if c2 > c1 and r2 > r1:
                    kept.append((r1, r2, c1, c2))
        fn = f.astype(np.float32)
        fn *= np.float32(1.0 / fit.gain)
        fn += np.float32(-fit.offset / fit.gain)  # the frame in the background's grey levels
        darker = cv2.compare(fn, self._bg, cv2.CMP_LT)
        brighter = cv2.bitwise_not(darker)
        if kept:
            k = np.asarray(kept)
            R1, R2, C1, C2 = int(k[:, 0].min()), int(k[:, 1].max()), int(k[:, 2].min()), int(k[:, 3].max())
            union = np.zeros((R2 - R1, C2 - C1), bool)
            for r1, r2, c1, c2 in kept:
                union[r1 - R1:r2 - R1, c1 - C1:c2 - C1] = True
            region = (slice(R1, R2), slice(C1, C2))
            darker[region][union] = 0
            brighter[region][union] = 0
            self._excluded_s[region][union] += np.float32(dt_s)
        cv2.accumulateWeighted(fn, self._bg, down, mask=darker)
        cv2.accumulateWeighted(fn, self._bg, up, mask=brighter)
        self._seen_s += float(dt_s)


def _text_row_counts(boxes: np.ndarray, max_height_px: float = np.inf) -> np.ndarray:
    """For each box, how many other boxes of similar height sit beside it on the same line.

    Only boxes at most ``max_height_px`` tall are glyphs (count and are counted).
    """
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
    m = same_line & similar & near & (np.minimum(hi, hj) >= 5) & (np.maximum(hi, hj) <= max_height_px)
    np.fill_diagonal(m, False)
    counts = m.sum(axis=1)
    # Punctuation (dots, hyphens, colons) on a text line: smaller than the line's glyphs, inside
    # their vertical extent and next to one of them.
    line = counts > 0
    inside = ((boxes[:, None, 1] >= boxes[None, :, 1] - 0.2 * hj)
              & (boxes[:, None, 3] <= boxes[None, :, 3] + 0.2 * hj) & (hi < hj))
    punct = inside & (gap < hj) & line[None, :] & (hi <= max_height_px)
    np.fill_diagonal(punct, False)
    return counts + punct.sum(axis=1)


def detect_thermal(image_u8: np.ndarray, *, params: ThermalParams = ThermalParams(),
                   roi_xyxy: np.ndarray | None = None, static: StaticHeatModel | None = None,
                   background: ThermalBackground | None = None) -> ThermalResult:
    """Detect the drone in one thermal frame.

    :param image_u8: ``(H, W)`` uint8 grey frame (a 3-channel grey frame is accepted and its first
        channel used).
    :param params: tuning; see :class:`ThermalParams`.
    :param roi_xyxy: ``(4,)`` ``[x1, y1, x2, y2]`` px search window (e.g. from the track), or None
        for the full frame. Blob statistics are computed inside the window only (the threshold
        always comes from the whole frame).
    :param static: the recording's :class:`StaticHeatModel` (fed with the previous frames), or
        None: then no blob is rejected as static heat.
    :param background: the recording's :class:`ThermalBackground` (fed with the previous frames),
        or None; while it is not armed no blob is rejected as background.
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
    if background is not None and background.shape_px != (H, W):
        raise ValueError(f"expected a background model of shape {(H, W)}, found {background.shape_px}")
    if roi_xyxy is None:
        roi = np.array([0, 0, W, H], np.int64)
    else:
        r = np.asarray(roi_xyxy, np.float64).reshape(4)
        x1, y1 = int(np.clip(r[0], 0, W - 1)), int(np.clip(r[1], 0, H - 1))
        roi = np.array([x1, y1, int(np.clip(r[2], x1 + 1, W)), int(np.clip(r[3], y1 + 1, H))], np.int64)
    if params.method == METHOD_LOCAL:
        return _detect_local(img, roi, params, static, background)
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
    bg_fit = background.fit(img) if background is not None else None

    def result(cands: tuple[BlobCandidate, ...], boxes: np.ndarray, scores: np.ndarray,
               rejection: str | None) -> ThermalResult:
        best = boxes[0].copy() if len(boxes) else None
        return ThermalResult(hist, thr, yen, fg_fraction, raw, mask, roi, cands, boxes, scores,
                             best, float(scores[0]) if len(scores) else 0.0, rejection, low, bg_fit)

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
    rows = _text_row_counts(boxes_local, params.text_max_height_px)
    sh, sw = sub.shape
    # A fraction of the whole frame: a window around the track is ~3x the target's size.
    max_area = min(params.max_area_px, params.max_area_fraction * H * W)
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
            cands.append(BlobCandidate(box, area, fill, aspect, nan, nan, int(rows[i]), 0.0, tuple(reasons), nan, nan,
                                       nan))
            continue
        if fill < params.min_fill:
            reasons.append(REJECT_FILL)
        if aspect > params.max_aspect:
            reasons.append(REJECT_ASPECT)
        at_border = params.reject_border and (x <= 0 or y <= 0 or x + w >= sw or y + h >= sh)
        # ... only the frame's own border (not a window's edge inside it) can be forgiven below.
        at_frame_border_only = at_border and not (
            (x <= 0 < ox) or (y <= 0 < oy) or (x + w >= sw and ox + sw < W) or (y + h >= sh and oy + sh < H))
        if at_border:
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
        background_fraction = 0.0
        if bg_fit is not None:
            background_fraction = background.background_fraction(img, bg_fit, blob, x + ox, y + oy)
            if background_fraction > params.max_background_fraction:
                part = background.novel_box(img, bg_fit, blob, x + ox, y + oy)
                if part is not None and min(part[2] - part[0], part[3] - part[1]) >= params.min_side_px:
                    box = part  # a target in front of a fixture: keep the part that is new
                else:
                    reasons.append(REJECT_BACKGROUND)
            elif at_frame_border_only and background_fraction <= params.max_border_background_fraction:
                reasons.remove(REJECT_BORDER)  # a new object entering the view, not a warm edge region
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
                                   core, static_fraction, background_fraction))
    if not acc_boxes:
        return result(tuple(cands), empty4, np.zeros(0), None)
    boxes_a, scores_a = np.asarray(acc_boxes), np.asarray(acc_scores)
    if params.merge_gap > 0 and len(boxes_a) > 1:
        boxes_a, scores_a = merge_near_boxes(boxes_a, scores_a, gap=params.merge_gap, min_gap_px=params.closing_px)
    order = np.argsort(-scores_a, kind="stable")
    return result(tuple(cands), boxes_a[order], scores_a[order], None)


def _detect_local(img: np.ndarray, roi: np.ndarray, params: ThermalParams, static: StaticHeatModel | None,
                  background: ThermalBackground | None) -> ThermalResult:
    """The local-contrast method (``ThermalParams.method == "local"``) in the window ``roi``.

    1. Coarse background: the window averaged into cells of ``W / local_cells`` px (``W`` the
       frame's width, so the cells do not depend on the window), a ``local_median_cells`` median on them
       (robust to a target covering a few cells), bilinearly upsampled. Seeds: pixels above it by
       ``max(local_seed_k * sigma, local_seed_min)``, ``sigma`` the window's robust residual std.
       Seeds whose cells are busy (trees, clouds: ``local_max_activity``) are skipped before any
       per-blob work; the ``local_max_seeds`` strongest are examined.
    2. Growth, per seed: in a window 1.5x its size plus 4 px, the ring (2 px border) median is the
       local background; the blob is the connected pixels above ``ring + local_grow_frac * (peak -
       ring)`` that touch the seed; the window doubles (at most twice) while the blob reaches its edge.
    3. Checks: contrast, ring noise (clutter), area, aspect, the frame's border, a row of glyphs
       (``text_row_min``), the :class:`StaticHeatModel` and :class:`ThermalBackground` when given;
       seeds that grew into one blob give one box, and accepted boxes within ``merge_gap`` of each
       other (a close drone's motors beside its body) one union box.
    4. The box grows by ``box_margin_px`` (the labelled airframe beyond the warm pixels).
    """
    H, W = img.shape
    ox, oy, ex, ey = (int(v) for v in roi)
    sub = img[oy:ey, ox:ex]
    sh, sw = sub.shape
    f = max(int(round(W / params.local_cells)), 2)
    gw, gh = max(sw // f, 3), max(sh // f, 3)
    small = cv2.resize(sub, (gw, gh), interpolation=cv2.INTER_AREA)
    k = params.local_median_cells
    med = cv2.medianBlur(small, k)
    activity = cv2.medianBlur(cv2.absdiff(small, med), k)
    bg = cv2.resize(med, (sw, sh), interpolation=cv2.INTER_LINEAR)
    resid = cv2.subtract(sub, bg)  # saturating: only warmer than the background
    d = sub[::4, ::4].astype(np.int16) - bg[::4, ::4]
    dm = np.median(d)
    sigma = 1.4826 * float(np.median(np.abs(d - dm))) + 0.5
    thr = int(min(max(params.local_seed_k * sigma, params.local_seed_min), 254))
    seed = (resid > thr).view(np.uint8)
    grown = np.zeros_like(seed)
    hist = cv2.calcHist([np.ascontiguousarray(sub[::2, ::2])], [0], None, [256], [0, 256]).reshape(256).astype(np.int64)
    bg_fit = background.fit(img) if background is not None else None
    n, lab, st, cen = cv2.connectedComponentsWithStats(seed, connectivity=8)
    e = params.local_border_px
    max_area = min(params.max_area_px, params.max_area_fraction * H * W)
    order: list[int] = []
    if n > 1:
        ys, xs = np.nonzero(seed)
        ls = lab[ys, xs]
        peak = np.zeros(n, np.float64)
        np.maximum.at(peak, ls, resid[ys, xs])
        cy = np.clip((cen[1:, 1] * gh / sh).astype(int), 0, gh - 1)
        cx = np.clip((cen[1:, 0] * gw / sw).astype(int), 0, gw - 1)
        gx, gy = st[1:, 0] + ox, st[1:, 1] + oy
        ok = ((activity[cy, cx] < params.local_max_activity * peak[1:]) & (st[1:, 2] * st[1:, 3] <= max_area)
              & (gx >= e) & (gy >= e) & (gx + st[1:, 2] <= W - e) & (gy + st[1:, 3] <= H - e))
        idx = np.flatnonzero(ok) + 1
        order = idx[np.argsort(-peak[idx], kind="stable")][:params.local_max_seeds].tolist()
        big = np.flatnonzero(st[1:, 4] > max_area) + 1  # recorded, not examined
    else:
        big = np.zeros(0, np.int64)
    nan = float("nan")
    cands: list[BlobCandidate] = [
        BlobCandidate(np.array([st[i, 0] + ox, st[i, 1] + oy, st[i, 0] + st[i, 2] + ox, st[i, 1] + st[i, 3] + oy], float),
                      int(st[i, 4]), nan, nan, nan, nan, 0, 0.0, (REJECT_AREA_LARGE,), nan, nan, nan) for i in big]
    cells = static.static_cells() if static is not None else None
    sc = static.params.stride_px if static is not None else 1
    pending: list[tuple[np.ndarray, int, float, float, float, float, list[str], float, float, float]] = []
    acc: list[tuple[np.ndarray, float]] = []
    nan = float("nan")
    mx, my = (float(v) for v in params.box_margin_px)
    for i in order:
        x, y, w, h = (int(v) for v in st[i, :4])
        m = max(w, h) // 2 + 4
        for _ in range(3):
            x1, y1, x2, y2 = max(x - m, 0), max(y - m, 0), min(x + w + m, sw), min(y + h + m, sh)
            win = sub[y1:y2, x1:x2]
            ring = np.concatenate([win[:2].ravel(), win[-2:].ravel(), win[2:-2, :2].ravel(), win[2:-2, -2:].ravel()])
            ring_med = float(np.median(ring))
            in_seed = lab[y1:y2, x1:x2] == i
            top = float(win[in_seed].max())
            if top <= ring_med:
                break
            level = ring_med + params.local_grow_frac * (top - ring_med)
            n2, l2, s2, _ = cv2.connectedComponentsWithStats((win > level).view(np.uint8), connectivity=8)
            js = np.unique(l2[in_seed])
            js = js[js > 0]
            bx1, by1 = int(s2[js, 0].min()), int(s2[js, 1].min())
            bx2, by2 = int((s2[js, 0] + s2[js, 2]).max()), int((s2[js, 1] + s2[js, 3]).max())
            reaches = ((bx1 == 0 < x1) or (by1 == 0 < y1) or (bx2 == x2 - x1 and x2 < sw) or (by2 == y2 - y1 and y2 < sh))
            if not reaches or (bx2 - bx1) * (by2 - by1) > max_area:
                break
            m *= 2
        if top <= ring_med:
            continue
        blob = np.isin(l2[by1:by2, bx1:bx2], js)
        grown[y1 + by1:y1 + by2, x1 + bx1:x1 + bx2] |= blob.view(np.uint8)
        bw, bh = bx2 - bx1, by2 - by1
        area = int(blob.sum())
        box = np.array([x1 + bx1 + ox, y1 + by1 + oy, x1 + bx2 + ox, y1 + by2 + oy], np.float64)
        contrast = top - ring_med
        noise = 1.4826 * float(np.median(np.abs(ring.astype(np.float64) - ring_med)))
        inside = win[by1:by2, bx1:bx2][blob]
        core = float(np.clip((top - float(np.median(inside))) / max(contrast, 1.0), 0.0, 1.0))
        reasons: list[str] = []
        if contrast < params.local_min_contrast:
            reasons.append(REJECT_CONTRAST)
        if noise > params.local_max_ring_noise * contrast:
            reasons.append(REJECT_CLUTTER)
        if area < params.local_min_area_px:
            reasons.append(REJECT_AREA_SMALL)
        if area > max_area:
            reasons.append(REJECT_AREA_LARGE)
        aspect = max(bw / bh, bh / bw)
        if aspect > params.max_aspect:
            reasons.append(REJECT_ASPECT)
        if box[0] < e or box[1] < e or box[2] > W - e or box[3] > H - e:
            reasons.append(REJECT_BORDER)
        static_fraction = 0.0
        if cells is not None:
            gx0, gy0 = int(box[0]), int(box[1])
            jx0, iy0 = -(-gx0 // sc), -(-gy0 // sc)
            sb = blob[iy0 * sc - gy0::sc, jx0 * sc - gx0::sc]
            if sb.any():
                cs = cells[iy0:iy0 + sb.shape[0], jx0:jx0 + sb.shape[1]]
                static_fraction = float((cs & sb[:cs.shape[0], :cs.shape[1]]).sum()) / int(sb.sum())
            if static_fraction > params.max_static_fraction:
                reasons.append(REJECT_STATIC)
        background_fraction = 0.0
        if bg_fit is not None and not reasons:
            gx0, gy0 = int(box[0]), int(box[1])
            background_fraction = background.background_fraction(img, bg_fit, blob, gx0, gy0)
            if background_fraction > params.max_background_fraction:
                part = background.novel_box(img, bg_fit, blob, gx0, gy0)
                if part is not None and min(part[2] - part[0], part[3] - part[1]) >= 2:
                    box = part  # a target in front of a fixture: keep the part that is new
                else:
                    reasons.append(REJECT_BACKGROUND)
        pending.append((box, area, float(area / float(bw * bh)), aspect, contrast, noise, reasons, core,
                        static_fraction, background_fraction))
    # Seeds that grew into one blob: keep the first (strongest) of overlapping boxes.
    kept: list[int] = []
    for k, pb in enumerate(pending):
        b = pb[0]
        if not any(b[0] < pending[q][0][2] and pending[q][0][0] < b[2] and b[1] < pending[q][0][3]
                   and pending[q][0][1] < b[3] for q in kept):
            kept.append(k)
    pending = [pending[k] for k in kept]
    rows = _text_row_counts(np.array([pb[0] for pb in pending], np.float64).reshape(-1, 4), params.text_max_height_px)
    acc_b: list[np.ndarray] = []
    acc_s: list[float] = []
    for (box, area, fill, aspect, contrast, noise, reasons, core, sfr, bfr), row in zip(pending, rows):
        if row >= params.text_row_min:
            reasons.append(REJECT_TEXT_ROW)
        score = 0.0
        if not reasons:
            clean = 1.0 - 0.5 * min(noise / max(contrast, 1.0) / params.local_max_ring_noise, 1.0)
            base = float(np.clip(contrast / 100.0, 0.05, 1.0) * clean * (0.6 + 0.4 * min(area / 30.0, 1.0)))
            score = base * (1.0 - params.core_weight + params.core_weight * core)
            acc_b.append(box)
            acc_s.append(score)
        cands.append(BlobCandidate(box, area, fill, aspect, contrast, nan, int(row), score, tuple(reasons), core, sfr,
                                   bfr))
    if acc_b:
        boxes, scores = np.array(acc_b), np.array(acc_s)
        if params.merge_gap > 0 and len(boxes) > 1:
            boxes, scores = merge_near_boxes(boxes, scores, gap=params.merge_gap, min_gap_px=params.closing_px)
        boxes = boxes + np.array([-mx / 2, -my / 2, mx / 2, my / 2])
        o = np.argsort(-scores, kind="stable")
        boxes, scores = boxes[o], scores[o]
    else:
        boxes, scores = np.zeros((0, 4), np.float64), np.zeros(0)
    best = boxes[0].copy() if len(boxes) else None
    return ThermalResult(hist, thr, -1, float(seed.mean()), seed, grown, roi, tuple(cands), boxes, scores, best,
                         float(scores[0]) if len(scores) else 0.0, None, None, bg_fit)


def merge_near_boxes(boxes_xyxy_px: np.ndarray, scores: np.ndarray, *, gap: float,
                     min_gap_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Union of boxes that are near each other (transitively): the parts of one close target.

    Two boxes are near when the empty space between them is at most ``max(min_gap_px, gap * s)``
    in x and in y, ``s`` the larger of their smaller sides (px).

    :param boxes_xyxy_px: ``(N, 4)`` ``[x1, y1, x2, y2]`` px. :param scores: ``(N,)``.
    :returns: ``(M, 4)`` union boxes and ``(M,)`` their best scores, ``M <= N``, in the order of
        each group's first box.
    """
    b = np.asarray(boxes_xyxy_px, np.float64).reshape(-1, 4)
    sc = np.asarray(scores, np.float64).reshape(-1)
    n = len(b)
    if n < 2:
        return b.copy(), sc.copy()
    side = np.minimum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    lim = np.maximum(min_gap_px, gap * np.maximum(side[:, None], side[None, :]))
    gx = np.maximum(b[None, :, 0] - b[:, None, 2], b[:, None, 0] - b[None, :, 2])
    gy = np.maximum(b[None, :, 1] - b[:, None, 3], b[:, None, 1] - b[None, :, 3])
    near = (gx <= lim) & (gy <= lim)
    group = np.arange(n)
    for _ in range(n):  # label propagation: each box takes the smallest label of its neighbours
        new = np.where(near, group[None, :], n).min(axis=1)
        new = np.minimum(new, group)
        if np.array_equal(new, group):
            break
        group = new
    labels = list(dict.fromkeys(group.tolist()))
    out_b = np.array([[b[group == g, 0].min(), b[group == g, 1].min(), b[group == g, 2].max(), b[group == g, 3].max()]
                      for g in labels])
    out_s = np.array([sc[group == g].max() for g in labels])
    return out_b, out_s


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
