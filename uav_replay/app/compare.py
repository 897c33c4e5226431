"""An A/B review: one recording through two pipeline settings at once, read and decoded once.

A is the run's own settings; B is A with a comparison's overrides (``run --compare B.toml``) or
other detector weights (``--compare-weights W.pt``). Both runners see the same bundles (one pass of
the source, one sync, one check, one clock fit) and share every decoded frame
(:class:`SharedDecodes`); B's pipeline step runs on a second thread while A's runs, so on two
cores the second pipeline costs less than a second run (torch and OpenCV release the GIL).

A comparison file holds the keys of one ``batch --sweep`` set (``iso_threshold``, ``method``,
``lidar_length``, ``weights``, tables ``[thermal]``, ``[tracker_rgb]``, ...), an optional ``name``,
and the disagreement thresholds in ``[compare]`` (:class:`~uav_replay.pipeline.disagree.DisagreeParams`)::

    name = "contrast12"            # optional; default: made from the settings that differ
    [thermal]
    min_contrast = 12.0
    [compare]
    min_iou = 0.5                  # boxes overlapping less differ
    max_position_m = 0.25          # estimates farther apart differ

Keys that change what is replayed (``cameras``, ``every``, ``start_s``, ``end_s``) cannot be
compared (the two would not see the same frames), and a file that changes nothing is refused:
both are one-line :class:`~uav_replay.errors.UsageError` (exit 2).
"""

from __future__ import annotations

import os
import re
import threading
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from uav_replay.app.config import read_toml
from uav_replay.app.overrides import FLAT_KEYS, NAME_RE, TABLE_KEYS, apply_overrides, resolve_files
from uav_replay.app.runner import Runner, RunParams
from uav_replay.errors import UsageError
from uav_replay.pipeline.disagree import KINDS, Disagreement, DisagreeParams, disagreement
from uav_replay.pipeline.frame import FrameResult
from uav_replay.replay.prefetch import prefetch
from uav_replay.schemas.bundle import Bundle

# What the two settings must share: they change which bundles exist, not how one is processed.
REPLAY_KEYS = ("cameras", "every", "start_s", "end_s")


@dataclass(frozen=True, slots=True)
class CompareSpec:
    """What B is.

    :param name: B's name in entity paths and reports (letters, digits, ``_ . + -``).
    :param params: B's run parameters (A's with the overrides applied).
    :param changed: one ``"key: A -> B"`` line per setting that differs, dotted keys.
    :param source: the comparison file or weights it came from.
    """

    name: str
    params: RunParams
    changed: tuple[str, ...]
    thresholds: DisagreeParams = DisagreeParams()
    source: str = ""


def param_differences(a: Any, b: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """``[(dotted key, value in a, value in b)]`` for every field that differs, nested dataclasses
    walked field by field."""
    out: list[tuple[str, Any, Any]] = []
    for f in fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        key = f"{prefix}{f.name}"
        if is_dataclass(va) and is_dataclass(vb) and type(va) is type(vb):
            out += param_differences(va, vb, key + ".")
        elif va != vb:
            out.append((key, va, vb))
    return out


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, str) and os.sep in v:
        return Path(v).stem
    return str(v)


def default_name(diffs: list[tuple[str, Any, Any]]) -> str:
    """``B_thermal.min_contrast=12`` from the settings that differ (first three), entity-path safe."""
    parts = [f"{k}={_short(vb)}" for k, _, vb in diffs[:3]] + (["more"] if len(diffs) > 3 else [])
    return "B_" + re.sub(r"[^A-Za-z0-9_.+-]", "_", "_".join(parts).replace("=", "-"))[:80]


def _spec(base: RunParams, params_b: RunParams, *, name: str | None, thresholds: DisagreeParams,
          source: str, where: str) -> CompareSpec:
    diffs = param_differences(base, params_b)
    if not diffs:
        raise UsageError(f"{where}: expected settings that differ from the run's, found none (A and B would be equal)")
    replay = [k for k, _, _ in diffs if k in REPLAY_KEYS]
    if replay:
        raise UsageError(f"{where}: {replay[0]} changes which frames are replayed; expected only settings of how a "
                         f"frame is processed (A and B share one replay)")
    changed = tuple(f"{k}: {_short(va)} -> {_short(vb)}" for k, va, vb in diffs)
    return CompareSpec(name or default_name(diffs), params_b, changed, thresholds, source)


def load_compare(path: str | os.PathLike, *, base: RunParams) -> CompareSpec:
    """Read a comparison file (module docstring) against A's parameters ``base``.

    :raises UsageError: unreadable TOML, an unknown key, a bad name or threshold, a key that
        changes the replay, or no difference from ``base``.
    """
    p = Path(path)
    where = f"comparison {p}"
    data = dict(read_toml(p, what="comparison"))
    name = data.pop("name", None)
    if name is not None and (not isinstance(name, str) or not NAME_RE.match(name) or name == "A"):
        raise UsageError(f"{where}: expected a name of letters, digits and _ . + - other than 'A', found {name!r}")
    table = data.pop("compare", {})
    if not isinstance(table, dict):
        raise UsageError(f"{where}: [compare]: expected a table of thresholds, found {table!r}")
    known = {f.name for f in fields(DisagreeParams)}
    for k in table:
        if k not in known:
            raise UsageError(f"{where}: [compare] has no key {k!r}; expected one of: {', '.join(sorted(known))}")
        if isinstance(table[k], bool) or not isinstance(table[k], (int, float)):
            raise UsageError(f"{where}: compare.{k}: expected a number, found {table[k]!r}")
    try:
        thresholds = DisagreeParams(**{k: float(v) for k, v in table.items()})
    except ValueError as e:
        raise UsageError(f"{where}: [compare]: {e}") from None
    for k in data:
        if k not in FLAT_KEYS and k not in TABLE_KEYS:
            keys = ", ".join(sorted(FLAT_KEYS) + [f"[{t}]" for t in TABLE_KEYS] + ["[compare]"])
            raise UsageError(f"{where}: unknown key {k!r}; expected one of: name, {keys}")
    data = resolve_files(data, p.parent, where)
    params_b = apply_overrides(base, data, where=where)
    return _spec(base, params_b, name=name, thresholds=thresholds, source=str(p), where=where)


def compare_weights(path: str | os.PathLike, *, base: RunParams) -> CompareSpec:
    """B = A with other RGB detector weights (``run --compare-weights W.pt``)."""
    w = Path(path)
    where = f"--compare-weights {w}"
    if not w.is_file():
        raise UsageError(f"{where}: expected an existing weights file, found none")
    params_b = replace(base, weights=str(w.resolve()))
    return _spec(base, params_b, name=None, thresholds=DisagreeParams(), source=str(w), where=where)


def identical(base: RunParams, *, name: str = "B_same") -> CompareSpec:
    """B = A exactly: the control of an A/B review (zero disagreements, equal figures)."""
    return CompareSpec(name, base, ())


class SharedDecodes:
    """Frames decoded once for two runners: each ``(camera, index, reduce)`` is decoded by the
    first runner that asks and handed to the other (a runner may ask from a prefetch thread).

    :param keep: decoded frames kept; the two runners are at most a few bundles apart.
    """

    def __init__(self, keep: int = 16) -> None:
        self._lock = threading.Lock()
        self._frames: OrderedDict[tuple[str, int, int], Future] = OrderedDict()
        self._keep = keep
        self.decoded = 0  # frames decoded (not served from the other runner's decode)

    def get(self, b: Bundle, reduce: int, decode: Callable[[], np.ndarray]) -> np.ndarray:
        key = (b.camera, b.index, reduce)
        with self._lock:
            fut = self._frames.get(key)
            owner = fut is None
            if owner:
                fut = self._frames[key] = Future()
                while len(self._frames) > self._keep:
                    self._frames.popitem(last=False)
        if owner:
            try:
                fut.set_result(decode())
                self.decoded += 1
            except BaseException as e:  # the other runner waiting on it gets the same error
                fut.set_exception(e)
                raise
        # The other runner must not see a frame one of them changed: stages read images only
        # (tests/app/test_compare.py: A in an A/B run equals A alone).
        return fut.result()


@dataclass(slots=True)
class Disagreements:
    """The disagreements of a run so far: every one in order, and counts by kind."""

    events: list[Disagreement] = field(default_factory=list)
    by_kind: dict[str, int] = field(default_factory=lambda: {k: 0 for k in KINDS})
    frames: dict[str, int] = field(default_factory=lambda: {"rgb": 0, "thermal": 0})

    def add(self, d: Disagreement | None, camera: str) -> None:
        self.frames[camera] = self.frames.get(camera, 0) + 1
        if d is None:
            return
        self.events.append(d)
        for k in d.kinds:
            self.by_kind[k] += 1

    def to_json(self, t0_ns: int) -> dict[str, Any]:
        return {"count": len(self.events), "by_kind": dict(self.by_kind), "frames_compared": dict(self.frames),
                "list": [{"t_s": round((d.t_ns - t0_ns) / 1e9, 4), "camera": d.camera, "frame": d.index,
                          "kinds": list(d.kinds), "what": "; ".join(d.details)} for d in self.events]}


def compare_frames(a: Runner, b: Runner, *, thresholds: DisagreeParams = DisagreeParams(),
                   found: Disagreements | None = None) -> Iterator[tuple[FrameResult, FrameResult, Disagreement | None]]:
    """Both runners over ``a``'s bundles: ``(A's result, B's result, their disagreement or None)``.

    ``a`` and ``b`` must share one :class:`SharedDecodes` (``Runner(decodes=...)``); B's step runs on
    a second thread while A's runs. ``found`` collects every disagreement.
    """
    if a.decodes is None or a.decodes is not b.decodes:
        raise ValueError("expected both runners to share one SharedDecodes")
    if "rgb" in a.cameras and not a.params.passthrough:
        # Load both detectors here, one after the other: loading traces the backbone (TorchScript),
        # and two traces at once on two threads fail torch's trace check.
        a.detector()
        b.detector()
    bundles = a.bundles()
    b.follow(a)
    workers = 0 if a.params.passthrough else a.params.workers

    def ahead(bd: Bundle) -> tuple[Any, Any]:
        return a.decode_ahead(bd), b.decode_ahead(bd)

    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="uav-replay-B")
    try:
        for bd, (fa, fb) in prefetch(bundles, ahead, workers=workers):
            fut = pool.submit(b.process, bd, fb)
            try:
                ra = a.process(bd, fa)
            finally:
                rb = fut.result()  # B's step finishes before anything else happens (an interrupt included)
            d = disagreement(ra, rb, params=thresholds)
            if found is not None:
                found.add(d, ra.camera)
            yield ra, rb, d
    finally:
        pool.shutdown(wait=True)


def _flat_metrics(s: dict[str, Any]) -> dict[str, float | None]:
    """The figures an A/B table compares, as dotted keys (stable: report.json ``a_vs_b``)."""
    out: dict[str, float | None] = {}
    for m in ("rgb", "thermal"):
        d = s.get("detection", {}).get(m, {})
        for k in ("correct_rate", "avg_score", "fps", "false_positives_per_1000_frames"):
            out[f"detection.{m}.{k}"] = d.get(k)
    for src in ("rgb", "thermal", "fused"):
        for ax in "xyz":
            out[f"position_mae_mm.{src}.{ax}"] = s.get("position_mae_mm", {}).get(src, {}).get(ax)
    for m, reasons in s.get("not_localized", {}).items():
        for r, n in reasons.items():
            out[f"not_localized.{m}.{r}"] = n
    for stage, d in s.get("stages", {}).items():
        out[f"stages.{stage}.mean_ms"] = d.get("mean_ms")
    return out


B_SUMMARY_KEYS = ("frames", "not_localized", "detection", "position_mae_mm", "position_pct", "method",
                  "position_mae_mm_world", "paper_method", "stages")


def compare_summary(spec: CompareSpec, a: dict[str, Any], b: dict[str, Any], found: Disagreements, *,
                    t0_ns: int) -> dict[str, Any]:
    """``report.json``'s ``compare`` body: B's settings and summary, every figure side by side
    (``a_vs_b``: ``{key: {"a", "b", "b_minus_a"}}``), the thresholds and the disagreements."""
    fa, fb = _flat_metrics(a), _flat_metrics(b)
    rows = {}
    for k in list(fa) + [k for k in fb if k not in fa]:
        va, vb = fa.get(k), fb.get(k)
        rows[k] = {"a": va, "b": vb, "b_minus_a": None if va is None or vb is None else vb - va}
    return {"a": {"name": "A", "settings": "the run's own"},
            "b": {"name": spec.name, "source": spec.source, "changed": list(spec.changed),
                  "summary": {k: b.get(k) for k in B_SUMMARY_KEYS}},
            "thresholds": {f.name: getattr(spec.thresholds, f.name) for f in fields(spec.thresholds)},
            "a_vs_b": rows, "disagreements": found.to_json(t0_ns)}
