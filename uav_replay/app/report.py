"""The run report: ``report.json``, ``report.md`` (the paper's Tables III and IV beside ours) and
PNG plots, written next to the ``.rrd``.

Input is plain data gathered by the runner (:class:`ReportData`), so the report can be rebuilt
from a finished run and tested without running perception.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uav_replay.outputs import atomic_save, atomic_write_bytes, write_error

# The paper's own figures (Table III: detection; Table IV: position MAE in mm and % of extent).
PAPER = {
    "detection": {"rgb": {"correct_rate": 0.92, "fps": 17.0, "hardware": "RTX 2070 Super"},
                  "thermal": {"correct_rate": 0.86, "fps": 136.0, "hardware": "RTX 2070 Super"}},
    "position_mae_mm": {"rgb": {"x": 112.1, "y": 34.5, "z": 295.7}, "thermal": {"x": 147.7, "y": 99.8, "z": 409.6}},
    "position_pct": {"rgb": {"x": 5.1, "y": 1.8, "z": 7.4}, "thermal": {"x": 6.8, "y": 5.3, "z": 10.2}},
}


@dataclass
class Series:
    """Per-estimate time series of one source (rgb / thermal / fused), world frame, metres."""

    t_s: list[float] = field(default_factory=list)
    estimate_m: list[np.ndarray] = field(default_factory=list)
    truth_m: list[np.ndarray] = field(default_factory=list)

    def add(self, t_s: float, estimate_m: np.ndarray, truth_m: np.ndarray | None) -> None:
        self.t_s.append(t_s)
        self.estimate_m.append(np.asarray(estimate_m, float))
        self.truth_m.append(np.full(3, np.nan) if truth_m is None else np.asarray(truth_m, float))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.t_s)
        return (np.asarray(self.t_s), np.asarray(self.estimate_m).reshape(n, 3), np.asarray(self.truth_m).reshape(n, 3))


@dataclass
class ReportData:
    """Everything the report shows. ``summary`` is the report.json body (issue #5 keys)."""

    summary: dict[str, Any]
    series: dict[str, Series] = field(default_factory=dict)
    truth_t_s: list[float] = field(default_factory=list)
    truth_m: list[np.ndarray] = field(default_factory=list)
    check_series: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # topic -> {t_s, interval_ms, latency_ms}


def _atomic_write(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)  # raises OutputWriteError naming the path and the cause


def _savefig(fig, path: Path, **kw) -> None:
    """A plot under a temporary name, renamed when complete (never a half PNG under its name)."""
    atomic_save(path, lambda tmp: fig.savefig(tmp, **kw))


def _folder(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(out, e) from None
    return out


def _fmt(v: Any, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return format(v, spec)


def markdown(summary: dict[str, Any]) -> str:
    """``report.md``: Tables III and IV with the paper's figures beside ours, then extra metrics."""
    lines = [f"# uav-replay report: {Path(str(summary.get('recording', ''))).name}", ""]
    frames = summary.get("frames", {})
    lines += [f"Frames processed: RGB {frames.get('rgb', 0)}, thermal {frames.get('thermal', 0)}. "
              f"Localization method: {summary.get('method', '-')}.", ""]
    chk = summary.get("check", {})
    lines += [f"Timestamp check: **{'passed' if chk.get('passed') else 'FAILED'}** "
              f"({len(chk.get('problems', []))} problems).", ""]
    truth, not_made = summary.get("truth", {}), summary.get("evaluation_not_made", [])
    if truth or not_made:
        lines += ["## Truth used", ""]
        lines += [f"- {cam}: {t.get('description', '-')} ({t.get('frames', 0)} frames)" for cam, t in truth.items()]
        lines += [f"- {line}" for line in not_made]
        lines += [""]
    det = summary.get("detection", {})
    lines += ["## Table III: detection", "",
              "| modality | correct rate (ours) | correct rate (paper) | avg score | fps (ours, this CPU) | fps (paper, GPU) |",
              "|---|---|---|---|---|---|"]
    for m in ("rgb", "thermal"):
        d, p = det.get(m, {}), PAPER["detection"][m]
        cr = d.get("correct_rate")
        lines.append(f"| {m} | {_fmt(None if cr is None else 100 * cr)} % | {100 * p['correct_rate']:.0f} % | "
                     f"{_fmt(d.get('avg_score'), '.3f')} | {_fmt(d.get('fps'))} | {p['fps']:.0f} |")
    mae, pct = summary.get("position_mae_mm", {}), summary.get("position_pct", {})
    lines += ["", "## Table IV: position error (MAE, mm, and % of the trajectory's extent)", "",
              "| source | X (ours) | X (paper) | Y (ours) | Y (paper) | Z (ours) | Z (paper) |", "|---|---|---|---|---|---|---|"]
    for m in ("rgb", "thermal", "fused"):
        row = [m]
        for ax in "xyz":
            ours = mae.get(m, {}).get(ax)
            ours_p = pct.get(m, {}).get(ax)
            row.append(f"{_fmt(ours)} ({_fmt(ours_p)} %)")
            paper = PAPER["position_mae_mm"].get(m)
            row.append(f"{paper[ax]:.1f} ({PAPER['position_pct'][m][ax]:.1f} %)" if paper else "-")
        lines.append("| " + " | ".join(row) + " |")
    axes_note = summary.get("axes_note")
    if axes_note:
        lines += ["", axes_note]
    if summary.get("compare"):
        lines += compare_markdown(summary["compare"])
    extra = {k: v for k, v in summary.items() if k not in
             {"recording", "frames", "detection", "position_mae_mm", "position_pct", "method", "check", "axes_note",
              "truth", "evaluation_not_made", "compare"}}
    if extra:
        lines += ["", "## More metrics", "", "```json", json.dumps(extra, indent=2, default=float), "```"]
    if chk.get("problems"):
        lines += ["", "## Check problems", ""] + [f"- {p}" for p in chk["problems"][:50]]
    return "\n".join(lines) + "\n"


def compare_markdown(cmp: dict[str, Any], *, max_rows: int = 200) -> list[str]:
    """An A/B review's section of ``report.md``: what B changes, every figure of A and B with the
    difference, and the disagreements (time, frame, what differed; the first ``max_rows``)."""
    b = cmp["b"]
    lines = ["", f"## A/B: A = the run's settings, B = {b['name']}", ""]
    lines += [f"- {c}" for c in b["changed"]] or ["- (the same settings)"]
    lines += ["", "| figure | A | B | B - A |", "|---|---|---|---|"]
    for key, row in cmp["a_vs_b"].items():
        if row["a"] is None and row["b"] is None:
            continue
        pct = key.endswith("correct_rate")
        scale, spec = (100.0, ".1f") if pct else (1.0, ".1f")
        cells = [_fmt(None if row[k] is None else scale * row[k], spec) for k in ("a", "b", "b_minus_a")]
        unit = " %" if pct else ""
        lines.append(f"| {key} | {cells[0]}{unit} | {cells[1]}{unit} | {cells[2]}{unit} |")
    dis = cmp["disagreements"]
    kinds = ", ".join(f"{k}: {n}" for k, n in dis["by_kind"].items() if n) or "none"
    total = sum(dis["frames_compared"].values())
    lines += ["", f"### Disagreements: {dis['count']} of {total} frames ({kinds})", "",
              f"Thresholds: {', '.join(f'{k} = {v:g}' for k, v in cmp['thresholds'].items())}.", ""]
    if dis["list"]:
        lines += ["| t (s) | camera | frame | what differed |", "|---|---|---|---|"]
        lines += [f"| {d['t_s']:.3f} | {d['camera']} | {d['frame']} | {d['what']} |" for d in dis["list"][:max_rows]]
        if len(dis["list"]) > max_rows:
            lines.append(f"\n({len(dis['list']) - max_rows} more in report.json, key compare.disagreements.list)")
    return lines


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _plots(data: ReportData, out_dir: Path) -> list[Path]:
    written: list[Path] = []
    tt = np.asarray(data.truth_t_s)
    tm = np.asarray(data.truth_m).reshape(-1, 3)
    if len(tt) or any(len(s.arrays()[0]) for s in data.series.values()):  # none in --passthrough
        written += _position_plots(data, out_dir, tt, tm)
    if data.check_series:
        written.append(_check_timing_plot(data.check_series, out_dir))
    return written


def _figure(**kw):
    """A figure outside pyplot's global state (``matplotlib.figure.Figure`` draws with Agg when
    saved): nothing to close, no backend to choose, and safe beside a caller's own pyplot figures."""
    from matplotlib.figure import Figure

    return Figure(**kw)


def _envelope(t: np.ndarray, y: np.ndarray, max_points: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` points that draw like all of them: each bucket's min and max, in time
    order (a single late message still shows as a spike); drawing 6000 points per line was the
    slowest part of the report."""
    n = min(len(t), len(y))
    t, y = np.asarray(t[:n], float), np.asarray(y[:n], float)
    if n <= max_points:
        return t, y
    buckets = max_points // 2
    k = -(-n // buckets)  # samples per bucket
    Y = np.full(buckets * k, np.nan)
    Y[:n] = y
    Y = Y.reshape(buckets, k)
    finite = np.isfinite(Y)
    lo = np.argmin(np.where(finite, Y, np.inf), axis=1)
    hi = np.argmax(np.where(finite, Y, -np.inf), axis=1)
    rows = np.arange(buckets) * k
    idx = np.stack([rows + np.minimum(lo, hi), rows + np.maximum(lo, hi)], axis=1).reshape(-1)
    idx = idx[idx < n]
    idx = idx[np.concatenate([[True], np.diff(idx) > 0])]  # a flat bucket gives one point, not two
    return t[idx], y[idx]


_COLOURS = {"rgb": "tab:green", "thermal": "tab:orange", "fused": "tab:blue"}


def _position_plots(data: ReportData, out_dir: Path, tt: np.ndarray, tm: np.ndarray) -> list[Path]:
    """Position per axis vs truth (the paper's Fig. 7), the 3D trajectory, error over time."""
    written: list[Path] = []
    fig = _figure(figsize=(10, 7.5))
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax_name in enumerate("xyz"):
        ax = axes[i]
        if len(tt):
            ax.plot(tt, tm[:, i], "k-", lw=1.2, label="VICON truth")
        for name, s in data.series.items():
            t, e, _ = s.arrays()
            if len(t):
                ax.plot(t, e[:, i], ".", ms=2, color=_COLOURS.get(name), label=name)
        ax.set_ylabel(f"{ax_name} (m)")
        ax.grid(alpha=0.3)
    _legend(axes[0], loc="upper right", ncols=4, fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Position per axis vs VICON truth (world frame)")
    fig.tight_layout()
    written.append(out_dir / "position_xyz.png")
    _savefig(fig, written[-1], dpi=110)

    fig = _figure(figsize=(8, 6.5))
    ax = fig.add_subplot(projection="3d")
    if len(tm):
        ax.plot(tm[:, 0], tm[:, 1], tm[:, 2], "k-", lw=1, label="VICON truth")
    for name, s in data.series.items():
        _, e, _ = s.arrays()
        if len(e):
            ax.scatter(e[:, 0], e[:, 1], e[:, 2], s=2, color=_COLOURS.get(name), label=name)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    _legend(ax, fontsize=8)
    ax.set_title("Trajectory: truth and estimates")
    fig.tight_layout()
    written.append(out_dir / "trajectory_3d.png")
    _savefig(fig, written[-1], dpi=110)

    fig = _figure(figsize=(10, 7))
    axes = fig.subplots(3, 1, sharex=True)
    for i, ax_name in enumerate("xyz"):
        for name, s in data.series.items():
            t, e, tr = s.arrays()
            if len(t):
                axes[i].plot(t, 1000 * (e[:, i] - tr[:, i]), ".", ms=2, color=_COLOURS.get(name), label=name)
        axes[i].set_ylabel(f"error {ax_name} (mm)")
        axes[i].grid(alpha=0.3)
    _legend(axes[0], loc="upper right", ncols=3, fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Position error over time (estimate - truth)")
    fig.tight_layout()
    written.append(out_dir / "error_time.png")
    _savefig(fig, written[-1], dpi=110)

    return written


def write_compare_plot(a: ReportData, b: ReportData, out_dir: str | Path, *, b_name: str,
                       disagreement_t_s: np.ndarray | None = None) -> Path:
    """``ab_error.png``: each source's position error (|estimate - truth|, m) over time, A solid and
    B dotted, with the frames where A and B disagree marked on a strip below."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig = _figure(figsize=(10, 8))
    axes = fig.subplots(4, 1, sharex=True, gridspec_kw={"height_ratios": [3, 3, 3, 1]})
    for ax, name in zip(axes, ("rgb", "thermal", "fused")):
        for who, data, style in (("A", a, "-"), (f"B {b_name}", b, ":")):
            s = data.series.get(name)
            if s is None or not len(s.t_s):
                continue
            t, e, tr = s.arrays()
            err = np.linalg.norm(e - tr, axis=1)
            ok = np.isfinite(err)
            te, ye = _envelope(t[ok], err[ok])
            ax.plot(te, ye, style, lw=1, color=_COLOURS.get(name), label=f"{who}")
        ax.set_ylabel(f"{name} |error| (m)")
        ax.grid(alpha=0.3)
        _legend(ax, loc="upper right", fontsize=8)
    ax = axes[-1]
    if disagreement_t_s is not None and len(disagreement_t_s):
        ax.eventplot(np.asarray(disagreement_t_s, float), colors="tab:red", lineoffsets=0.5, linelengths=0.9,
                     linewidths=0.6)
    ax.set_yticks([])
    ax.set_ylabel("A/B differ")
    ax.set_xlabel("time (s)")
    fig.suptitle(f"A/B: position error over time (A = the run's settings, B = {b_name})")
    fig.tight_layout()
    path = out / "ab_error.png"
    fig.savefig(path, dpi=110)
    return path


def _check_timing_plot(check_series: dict[str, dict[str, np.ndarray]], out_dir: Path) -> Path:
    """``check_timing.png``: per topic, inter-arrival interval and log_time - stamp over time.

    :param check_series: topic -> ``{"t_s", "interval_ms", "latency_ms"}`` (see ``ReportData``).

    Margins are fixed rather than found by ``tight_layout``, and each axis has three y ticks: with
    two dozen axes those two took over half of the plot's 2.2 s.
    """
    from matplotlib.ticker import MaxNLocator

    n = len(check_series)
    height_in = 1.8 * n + 1
    fig = _figure(figsize=(12, height_in))
    axes = fig.subplots(n, 2, squeeze=False, sharex=True)
    fig.subplots_adjust(left=0.15, right=0.98, top=1 - 0.45 / height_in, bottom=0.45 / height_in,
                        hspace=0.3, wspace=0.15)
    for row, (topic, s) in enumerate(sorted(check_series.items())):
        t = np.asarray(s.get("t_s", []))
        if len(t) > 1:
            axes[row, 0].plot(*_envelope(t[1:], np.asarray(s.get("interval_ms", np.diff(t) * 1000))[-len(t) + 1:]),
                              lw=0.7)
        lat = np.asarray(s.get("latency_ms", []))
        if len(lat):
            axes[row, 1].plot(*_envelope(t[: len(lat)], lat), lw=0.7, color="tab:red")
        axes[row, 0].set_ylabel(topic, fontsize=7, rotation=0, ha="right")
        for c in (0, 1):
            axes[row, c].grid(alpha=0.3)
            axes[row, c].tick_params(labelsize=7)
            axes[row, c].yaxis.set_major_locator(MaxNLocator(3))
    axes[0, 0].set_title("inter-arrival interval (ms)")
    axes[0, 1].set_title("log_time - header.stamp (ms)")
    for c in (0, 1):
        axes[-1, c].set_xlabel("time (s)", fontsize=8)
    path = out_dir / "check_timing.png"
    _savefig(fig, path, dpi=100)
    return path


def write_report(data: ReportData, out_dir: str | Path, *, plots: bool = True) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and the PNG plots into ``out_dir`` (created).

    Each file is written under a temporary name and renamed, so an interrupted run keeps any
    earlier report intact.
    """
    out = _folder(Path(out_dir))
    files = {"json": out / "report.json", "md": out / "report.md"}
    _atomic_write(files["json"], json.dumps(data.summary, indent=2, default=_json_default).encode())
    _atomic_write(files["md"], markdown(data.summary).encode())
    if plots:
        files.update(write_plots(data, out))
    return files


def write_plots(data: ReportData, out_dir: str | Path) -> dict[str, Path]:
    """Only the PNG plots (they need the series, not the summary): ``run`` draws them while the
    Rerun sink is still writing the recording's tail, then writes the summary files."""
    out = _folder(Path(out_dir))
    return {p.stem: p for p in _plots(data, out)}


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))
