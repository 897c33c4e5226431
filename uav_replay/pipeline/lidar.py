"""Planar lidar: per-beam background of the static scene, foreground clusters, the paper's D and L.

The background is learned from the scans themselves: a per-beam high quantile of the valid ranges
over the first ``learn_scans`` scans (a moving drone is in front of a beam only briefly, so the
quantile sees the wall behind it), then followed slowly on beams that are not foreground. A beam
is foreground when it is significantly closer than its background. Consecutive foreground beams
form a cluster unless the range jumps by more than a range-adaptive breakpoint distance (Borges
& Aldon's adaptive breakpoint: ``r sin(dphi) / sin(lambda - dphi) + 3 sigma``). Clusters under
``min_points`` beams are dropped (the paper's rule: 10). For each cluster, ``D`` = mean range and
the object's length

* ``"geometric"`` (default): ``L = 2 D tan(span / 2)``, ``span = (last - first) * increment``
  (= ``(N_p - 1) * increment`` without missing beams): the chord the beams actually cover;
* ``"paper"``: ``L = 2 D tan(N_p / 4 deg)`` as printed, which uses the whole angular width
  ``N_p * 0.25 deg`` as the half-angle and is about twice too large.

Ranges: NaN = invalid return, +inf = nothing within range (neither is ever foreground); a raw
scan's error codes become those by the limits its message states (:func:`scan_ranges_m`). The
lidar frame is x forward, y left, z up; beam ``i`` points at ``angles_rad[i]`` from +x towards +y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LENGTH_GEOMETRIC = "geometric"
LENGTH_PAPER = "paper"


@dataclass(frozen=True, slots=True)
class LidarParams:
    """:param learn_scans: scans used to learn the background before it is declared ready.
    :param background_quantile: per-beam quantile of the learning scans taken as background.
    :param update_rate: EMA rate of the background on non-foreground beams after learning (0 = frozen).
    :param abs_margin_m / rel_margin: foreground when ``r < bg - max(abs_margin_m, rel_margin * bg)``.
    :param range_min_m: returns closer than this are invalid (the sensor's own minimum).
    :param noise_std_m: range noise (m), enters the breakpoint distance as ``3 sigma``.
    :param breakpoint_lambda_rad: Borges-Aldon incidence angle limit (rad).
    :param max_gap_beams: missing (invalid or background) beams tolerated inside one cluster.
    :param min_points: clusters with fewer beams are dropped (paper: 10).
    :param length_formula: ``"geometric"`` (default) or ``"paper"``; see the module docstring.
    """

    learn_scans: int = 40
    background_quantile: float = 0.9
    update_rate: float = 0.01
    abs_margin_m: float = 0.25
    rel_margin: float = 0.03
    range_min_m: float = 0.06
    noise_std_m: float = 0.04
    breakpoint_lambda_rad: float = float(np.deg2rad(10.0))
    max_gap_beams: int = 1
    min_points: int = 10
    length_formula: str = LENGTH_GEOMETRIC

    def __post_init__(self) -> None:
        if self.length_formula not in (LENGTH_GEOMETRIC, LENGTH_PAPER):
            raise ValueError(f"expected length_formula 'geometric' or 'paper', found {self.length_formula!r}")
        if self.learn_scans < 1 or self.min_points < 1 or not 0.0 <= self.background_quantile <= 1.0:
            raise ValueError(f"expected learn_scans >= 1, min_points >= 1, 0 <= quantile <= 1, found "
                             f"{self.learn_scans}, {self.min_points}, {self.background_quantile}")


class LidarBackground:
    """Per-beam background ranges, learned from the scans (call :meth:`observe` once per scan)."""

    def __init__(self, n_beams: int, params: LidarParams = LidarParams()) -> None:
        if n_beams < 1:
            raise ValueError(f"expected n_beams >= 1, found {n_beams}")
        self.params = params
        self.n_beams = n_beams
        self._buf = np.full((params.learn_scans, n_beams), np.nan, np.float64)
        self._count = 0
        self._bg = np.full(n_beams, np.nan)

    @property
    def ready(self) -> bool:
        """True once ``learn_scans`` scans have been observed."""
        return self._count >= self.params.learn_scans

    @property
    def ranges_m(self) -> np.ndarray:
        """``(B,)`` background range per beam (m); NaN where no valid return was ever seen."""
        return self._bg

    def learn(self, ranges_m: np.ndarray) -> None:
        """Add one scan to the learning buffer (ignored once :attr:`ready`)."""
        r = self._check(ranges_m)
        if self.ready:
            return
        self._buf[self._count] = np.where(r >= self.params.range_min_m, r, np.nan)
        self._count += 1
        n = self._count
        with np.errstate(all="ignore"):
            if n == 1 or self.ready or n % 8 == 0:
                rows = self._buf[:n]
                all_nan = np.all(np.isnan(rows), axis=0)
                bg = np.full(self.n_beams, np.nan)
                cols = ~all_nan
                if np.any(cols):
                    bg[cols] = np.nanquantile(rows[:, cols], self.params.background_quantile, axis=0)
                self._bg = bg

    def update(self, ranges_m: np.ndarray, foreground_mask: np.ndarray) -> None:
        """After learning: move the background towards valid, non-foreground ranges (EMA)."""
        r = self._check(ranges_m)
        a = self.params.update_rate
        if a <= 0:
            return
        ok = np.isfinite(r) & (r >= self.params.range_min_m) & ~np.asarray(foreground_mask, bool)
        bg = self._bg
        new = ok & np.isnan(bg)
        bg[new] = r[new]
        upd = ok & ~new
        bg[upd] += a * (r[upd] - bg[upd])

    def observe(self, ranges_m: np.ndarray, foreground_mask: np.ndarray | None = None) -> None:
        """:meth:`learn` until ready, then :meth:`update` (``foreground_mask`` from :func:`segment_scan`)."""
        if not self.ready:
            self.learn(ranges_m)
        elif foreground_mask is not None:
            self.update(ranges_m, foreground_mask)

    def _check(self, ranges_m: np.ndarray) -> np.ndarray:
        r = np.asarray(ranges_m, np.float64).reshape(-1)
        if r.shape[0] != self.n_beams:
            raise ValueError(f"expected {self.n_beams} ranges, found {r.shape[0]}")
        return r


@dataclass(frozen=True, slots=True)
class LidarCluster:
    """One foreground object in the scan.

    :param first_beam / last_beam: beam indices (inclusive).
    :param n_points: ``N_p``, foreground beams in the cluster.
    :param mean_range_m: ``D``, mean range of its beams (m).
    :param length_m: ``L`` by ``LidarParams.length_formula`` (m).
    :param length_geometric_m / length_paper_m: both formulas, for comparison (m).
    :param chord_m: distance between the first and last points (m).
    :param centre_lidar_m: ``(3,)`` mean of its points in the lidar frame (z = 0), m.
    :param bearing_rad: mean beam angle (rad, from +x towards +y).
    """

    first_beam: int
    last_beam: int
    n_points: int
    mean_range_m: float
    length_m: float
    length_geometric_m: float
    length_paper_m: float
    chord_m: float
    centre_lidar_m: np.ndarray
    bearing_rad: float


@dataclass(frozen=True, slots=True)
class LidarResult:
    """:param clusters: kept clusters, nearest first.
    :param foreground_mask: ``(B,)`` bool beams closer than the background.
    :param valid_mask: ``(B,)`` bool finite returns >= ``range_min_m``.
    :param n_dropped_small: clusters dropped for having fewer than ``min_points`` beams.
    :param background_ready: whether the background had finished learning.
    """

    clusters: tuple[LidarCluster, ...]
    foreground_mask: np.ndarray = field(repr=False)
    valid_mask: np.ndarray = field(repr=False)
    n_dropped_small: int
    background_ready: bool


def scan_ranges_m(ranges_m: np.ndarray, *, range_min_m: float, range_max_m: float) -> np.ndarray:
    """A scan's ranges as the stages read them, by the geometry its own message states.

    Below the message's ``range_min`` a value is an error code, not a distance (Hokuyo's driver
    writes 0.001 m for a beam without a valid echo, others 0): NaN. Above ``range_max``: +inf
    (nothing within range). A ``range_max`` not above ``range_min`` (unset, as Foxglove's
    LaserScan has none) bounds nothing.

    :param ranges_m: ``(B,)`` raw ranges, m. :returns: ``(B,) float64``.
    """
    r = np.array(ranges_m, np.float64).reshape(-1)
    lo = float(range_min_m) if np.isfinite(range_min_m) else 0.0
    with np.errstate(invalid="ignore"):
        r[r < lo] = np.nan
        if np.isfinite(range_max_m) and range_max_m > lo:
            r[r > range_max_m] = np.inf
    return r


def segment_scan(ranges_m: np.ndarray, angles_rad: np.ndarray, *, background: LidarBackground,
                 params: LidarParams = LidarParams()) -> LidarResult:
    """Foreground clusters of one scan against ``background`` (which this does not modify).

    :param ranges_m: ``(B,)`` ranges (m); NaN invalid, +inf beyond range.
    :param angles_rad: ``(B,)`` beam angles, evenly spaced and increasing (rad).
    """
    r = np.asarray(ranges_m, np.float64).reshape(-1)
    a = np.asarray(angles_rad, np.float64).reshape(-1)
    if r.shape != a.shape or r.shape[0] != background.n_beams:
        raise ValueError(f"expected ranges and angles of {background.n_beams} beams, found {r.shape} and {a.shape}")
    inc = float(a[1] - a[0]) if len(a) > 1 else 0.0
    bg = background.ranges_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= params.range_min_m)
        margin = np.maximum(params.abs_margin_m, params.rel_margin * np.where(np.isfinite(bg), bg, 0.0))
        # NaN background (never a valid return) compares False: never foreground; an infinite
        # one (nothing within range while learning) makes every valid return foreground.
        fg = valid & (r < bg - margin)
    idx = np.flatnonzero(fg)
    if idx.size == 0:
        return LidarResult((), fg, valid, 0, background.ready)
    ri = r[idx]
    didx = np.diff(idx)
    dphi = np.abs(didx * inc)
    lam = params.breakpoint_lambda_rad
    with np.errstate(all="ignore"):
        d_max = np.minimum(ri[1:], ri[:-1]) * np.sin(dphi) / np.sin(np.maximum(lam - dphi, 1e-6)) + 3 * params.noise_std_m
    breaks = (didx > 1 + params.max_gap_beams) | (np.abs(np.diff(ri)) > d_max)
    starts = np.concatenate([[0], np.flatnonzero(breaks) + 1])
    counts = np.diff(np.concatenate([starts, [idx.size]]))
    keep = counts >= params.min_points
    n_small = int(np.count_nonzero(~keep))
    if not np.any(keep):
        return LidarResult((), fg, valid, n_small, background.ready)
    ai = a[idx]
    xs, ys = ri * np.cos(ai), ri * np.sin(ai)
    D = np.add.reduceat(ri, starts) / counts
    cx = np.add.reduceat(xs, starts) / counts
    cy = np.add.reduceat(ys, starts) / counts
    bearing = np.add.reduceat(ai, starts) / counts
    ends = starts + counts - 1
    first, last = idx[starts], idx[ends]
    span = (last - first) * abs(inc)
    L_geo = 2 * D * np.tan(span / 2)
    L_paper = 2 * D * np.tan(np.deg2rad(counts / 4.0))
    chord = np.hypot(xs[ends] - xs[starts], ys[ends] - ys[starts])
    L = L_paper if params.length_formula == LENGTH_PAPER else L_geo
    out = []
    for k in np.flatnonzero(keep)[np.argsort(D[keep], kind="stable")]:
        out.append(LidarCluster(int(first[k]), int(last[k]), int(counts[k]), float(D[k]), float(L[k]),
                                float(L_geo[k]), float(L_paper[k]), float(chord[k]),
                                np.array([cx[k], cy[k], 0.0]), float(bearing[k])))
    return LidarResult(tuple(out), fg, valid, n_small, background.ready)


class ClusterHistory:
    """Which of a scan's clusters continue a cluster of the previous scan, and whether that chain
    of clusters was ever seen where the drone was not (off a camera's ray to its detection).

    Call :meth:`step` once per scan with its cluster centres, then :meth:`mark` with whatever a
    camera ruled out; :attr:`seen_off_ray` holds for the current scan's clusters. A cluster
    continues the previous scan's nearest one within ``gate_m`` (a walking person moves 3 cm, a
    drone at 3 m/s 7.5 cm between 40 Hz scans); a scan without clusters ends every chain.

    :param gate_m: the furthest a cluster's centre moves between consecutive scans (m).
    """

    def __init__(self, gate_m: float = 0.3) -> None:
        self.gate_m = float(gate_m)
        self._centres = np.zeros((0, 3))
        self._off = np.zeros(0, bool)

    def step(self, centres_m: np.ndarray) -> None:
        """The next scan's cluster centres ``(C, 3)`` m (any fixed frame); inherits the flags."""
        c = np.asarray(centres_m, np.float64).reshape(-1, 3)
        off = np.zeros(len(c), bool)
        if len(c) and len(self._centres):
            d = np.linalg.norm(c[:, None, :] - self._centres[None, :, :], axis=2)
            j = np.argmin(d, axis=1)
            near = d[np.arange(len(c)), j] <= self.gate_m
            off[near] = self._off[j[near]]
        self._centres, self._off = c, off

    def mark(self, off_ray: np.ndarray) -> None:
        """Flag the current scan's clusters ``(C,)`` bool that a camera saw off its ray."""
        m = np.asarray(off_ray, bool).reshape(-1)
        if len(m) == len(self._off):
            self._off |= m

    @property
    def seen_off_ray(self) -> np.ndarray:
        """``(C,)`` bool for the current scan's clusters."""
        return self._off.copy()
