"""Every intermediate of every stage for one frame, as PNGs and one JSON (``uav-replay frame``).

The frame is reached by replaying from the start of the window through the same
:class:`~uav_replay.app.runner.Runner` that ``run`` uses, so the tracker, lidar background and
fusion state - and therefore every number written here - equal what ``run`` logged for that frame.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Iterable

import cv2
import numpy as np

from uav_replay.app.runner import Runner
from uav_replay.errors import UsageError
from uav_replay.outputs import atomic_save, atomic_write_bytes, write_error
from uav_replay.pipeline.frame import FrameResult
from uav_replay.schemas.records import CompressedImageRecord, RawImageRecord


def find_frame(runner: Runner, *, camera: str, index: int | None = None, at_s: float | None = None,
               results: Iterable[Any] | None = None, key: Callable[[Any], FrameResult] | None = None) -> Any:
    """Replay until ``camera``'s frame ``index`` (or its first frame at/after ``at_s`` seconds from
    the recording's start) and return its :class:`FrameResult`.

    :param results: what to search instead of ``runner.frames_iter()`` (an A/B review's
        ``(A, B, disagreement)`` tuples); ``key`` gives each item's FrameResult. The item found is
        returned as it is.
    :raises UsageError: when the recording has no such frame.
    """
    if (index is None) == (at_s is None):
        raise ValueError("expected exactly one of index or at_s")
    key = key or (lambda item: item)
    last = None
    for item in (runner.frames_iter() if results is None else results):
        fr = key(item)
        if fr.camera != camera:
            continue
        last = fr
        if index is not None and fr.index == index:
            return item
        if at_s is not None and (fr.t_ns - runner.t0_ns) / 1e9 >= at_s:
            return item
    what = f"index {index}" if index is not None else f"time {at_s} s"
    found = "none" if last is None else f"the last is index {last.index} at {(last.t_ns - runner.t0_ns) / 1e9:.3f} s"
    raise UsageError(f"no {camera} frame at {what} in the recording ({found})")


def _image_bgr(fr: FrameResult) -> np.ndarray:
    f = fr.bundle.frame
    if isinstance(f, CompressedImageRecord):
        return f.decode()
    img = f.to_array()
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img


def _box(img: np.ndarray, b, colour, label: str | None = None, thick: int = 2) -> None:
    if b is None:
        return
    x1, y1, x2, y2 = (int(round(v)) for v in np.asarray(b, float)[:4])
    cv2.rectangle(img, (x1, y1), (x2, y2), colour, thick)
    if label:
        cv2.putText(img, label, (x1, max(12, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)


def _write_png(path: Path, img: np.ndarray) -> None:
    """A PNG under a temporary name, renamed when complete. Encoded in memory and written by us:
    ``cv2.imwrite`` says only False on a full disk (and libpng prints its own line)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise UsageError(f"cannot encode {path.name}: expected an 8-bit image, found {img.dtype} {img.shape}")
    atomic_write_bytes(path, buf.tobytes())


def _arr(v: Any) -> Any:
    if v is None:
        return None
    a = np.asarray(v)
    return a.tolist() if a.ndim else float(a)


def frame_json(fr: FrameResult, runner: Runner) -> dict[str, Any]:
    """The numbers of every stage for one frame (what ``frame.json`` holds)."""
    b = fr.bundle
    d: dict[str, Any] = {
        "camera": fr.camera, "index": fr.index, "t_ns": fr.t_ns, "t_s": (fr.t_ns - runner.t0_ns) / 1e9,
        "stamp_ns": b.stamp_ns, "log_time_ns": b.log_time_ns, "iso": b.iso,
        "modality": None if fr.modality is None else {"active": fr.modality.modality,
                                                      "both_usable": fr.modality.both_usable},
        "latency_ms": fr.latency_ms,
        "detection": {"candidates_xyxy_px": _arr(fr.candidates_xyxy_px), "candidate_scores": _arr(fr.candidate_scores),
                      "score_threshold": (getattr(getattr(runner.detector(), "params", None), "score_threshold", 0.8)
                                          if fr.camera == "rgb" and fr.rgb is not None else None),
                      "accepted_xyxy_px": None, "chosen_xyxy_px": _arr(fr.detection_xyxy_px),
                      "chosen_score": fr.detection_score},
        "truth": {"box_xyxy_px": _arr(fr.truth_xyxy_px), "visible": fr.truth_visible, "position_world_m": _arr(fr.truth_m)},
        # the crop verifier's verdict on the track (None: no verifier for this camera) and its
        # probability for this frame's chosen detection
        "verifier": {"verified": fr.verified, "probability": fr.verifier_probability},
    }
    if fr.rgb is not None:
        d["detection"]["accepted_xyxy_px"] = _arr(fr.rgb.boxes_xyxy_px)
        d["detection"]["window_xyxy_px"] = _arr(fr.rgb.window_xyxy_px)
    if fr.thermal is not None:
        th = fr.thermal
        d["thermal"] = {"yen_threshold": th.yen_threshold, "threshold": th.threshold, "fg_fraction": th.fg_fraction,
                        "roi_xyxy_px": _arr(th.roi_xyxy_px), "frame_rejection": th.frame_rejection,
                        "candidates": [{"box_xyxy_px": _arr(c.box_xyxy_px), "area_px": c.area_px, "fill": c.fill,
                                        "aspect": c.aspect, "contrast": c.contrast, "score": c.score,
                                        "reasons": list(c.reasons)} for c in th.candidates]}
        d["detection"]["accepted_xyxy_px"] = _arr(th.boxes_xyxy_px)
    if fr.track is not None:
        t = fr.track
        d["kalman"] = {"track_id": t.track_id, "predicted_xyxy_px": _arr(t.predicted_box_xyxy_px),
                       "box_xyxy_px": _arr(t.box_xyxy_px), "chosen_index": t.chosen_index,
                       "mahalanobis_d2": _arr(t.mahalanobis_d2), "x_prior": _arr(t.x_prior), "P_prior": _arr(t.P_prior),
                       "x_post": _arr(t.x_post), "P_post": _arr(t.P_post), "confirmed": t.confirmed,
                       "coasting": t.coasting, "state_layout": "[cx, cy, w, h, vcx, vcy, vw, vh] px, px/s"}
    if fr.lidar is not None:
        d["lidar"] = {"stamp_ns": fr.lidar.stamp_ns, "scan_dt_ns": b.scan_dt_ns,
                      "clusters": [{"n_points": c.n_points, "D_m": c.mean_range_m, "L_m": c.length_m,
                                    "L_geometric_m": c.length_geometric_m, "L_paper_m": c.length_paper_m,
                                    "centre_lidar_m": _arr(c.centre_lidar_m), "beams": [c.first_beam, c.last_beam]}
                                   for c in fr.lidar.result.clusters],
                      "centres_world_m": _arr(fr.lidar.centres_world_m)}
    loc: dict[str, Any] = {}
    if fr.estimate is not None:
        e = fr.estimate
        loc["geometric"] = {"centre_px": _arr(e.centre_px), "box_size_px": _arr(e.box_size_px), "depth_m": e.depth_m,
                            "range_source": e.range_source, "position_cam_m": _arr(e.position_cam_m),
                            "position_world_m": _arr(e.position_world_m)}
    if fr.paper is not None:
        p = fr.paper
        loc["paper"] = {"C_P_px": _arr(p.C_P_px), "l_px": p.l_px, "L_m": p.L_m, "D_m": p.D_m, "C_R_m": _arr(p.C_R_m),
                        "in_plane": p.in_plane, "position_world_m": _arr(p.position_world_m)}
    loc["not_localized"] = fr.not_localized  # why the box gave no position ("edge", "shape ratio ..."), or None
    loc["fused_world_m"] = _arr(fr.fused_m)
    loc["truth_world_m"] = _arr(fr.truth_m)
    if fr.position_m is not None and fr.truth_m is not None:
        loc["error_world_m"] = _arr(np.asarray(fr.position_m) - np.asarray(fr.truth_m))
    d["localization"] = loc
    return d


def write_frame_artifacts(fr: FrameResult, runner: Runner, out_dir: str | Path) -> dict[str, Path]:
    """Write the PNGs and ``frame.json`` of one frame into ``out_dir``; returns name -> path.

    :raises OutputWriteError: a file could not be written (none is left half written).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise write_error(out, e) from None
    files: dict[str, Path] = {}
    img = _image_bgr(fr)
    files["input"] = out / "input.png"
    _write_png(files["input"], img)

    vis = img.copy()
    thr = 0.8
    for b, s in zip(np.asarray(fr.candidates_xyxy_px).reshape(-1, 4), np.asarray(fr.candidate_scores).reshape(-1)):
        _box(vis, b, (160, 160, 160), f"{s:.2f}", 1)
    if fr.track is not None:
        _box(vis, fr.track.predicted_box_xyxy_px, (0, 200, 255), "prediction")
    _box(vis, fr.truth_xyxy_px, (230, 40, 230), "truth")
    _box(vis, fr.detection_xyxy_px, (60, 220, 40), f"chosen {fr.detection_score:.2f}")
    files["detections"] = out / "detections.png"
    _write_png(files["detections"], vis)

    if fr.thermal is not None:
        th = fr.thermal
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.bar(np.arange(256), th.histogram, width=1.0, color="0.4")
        ax.axvline(th.yen_threshold, color="tab:red", ls="--", label=f"Yen {th.yen_threshold}")
        ax.axvline(th.threshold, color="tab:green", label=f"used {th.threshold}")
        ax.set_yscale("log")
        ax.set_xlabel("grey level")
        ax.set_ylabel("pixels")
        ax.legend()
        ax.set_title("Thermal histogram and threshold")
        fig.tight_layout()
        files["histogram"] = out / "histogram.png"
        atomic_save(files["histogram"], lambda tmp: fig.savefig(tmp, dpi=100))
        plt.close(fig)
        files["mask_raw"] = out / "mask_raw.png"
        _write_png(files["mask_raw"], (th.raw_mask > 0).astype(np.uint8) * 255)
        files["mask"] = out / "mask_post.png"
        _write_png(files["mask"], (th.mask > 0).astype(np.uint8) * 255)
        blob = cv2.cvtColor(((th.mask > 0) * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
        x0, y0 = int(th.roi_xyxy_px[0]), int(th.roi_xyxy_px[1])
        for c in th.candidates:
            b = np.asarray(c.box_xyxy_px) - [x0, y0, x0, y0]
            _box(blob, b, (0, 200, 0) if c.accepted else (0, 0, 255), ",".join(c.reasons) or f"{c.score:.2f}", 1)
        files["blobs"] = out / "blobs.png"
        _write_png(files["blobs"], blob)

    if fr.lidar is not None and runner.background is not None:
        scan = fr.bundle.scan
        ang = scan.angles_rad
        r = np.asarray(scan.ranges_m, float)
        bg = runner.background.ranges_m
        fig, ax = plt.subplots(figsize=(7, 6))
        ax.plot(bg * np.cos(ang), bg * np.sin(ang), ".", ms=1.5, color="0.75", label="background")
        fg = fr.lidar.result.foreground_mask
        ok = np.isfinite(r)
        ax.plot(r[ok & ~fg] * np.cos(ang[ok & ~fg]), r[ok & ~fg] * np.sin(ang[ok & ~fg]), ".", ms=2, color="0.3",
                label="scan")
        ax.plot(r[fg] * np.cos(ang[fg]), r[fg] * np.sin(ang[fg]), ".", ms=4, color="tab:orange", label="foreground")
        for c in fr.lidar.result.clusters:
            ax.plot(*c.centre_lidar_m[:2], "o", color="tab:red")
            ax.annotate(f"D {c.mean_range_m:.2f} m\nL {c.length_m:.2f} m\nN {c.n_points}", c.centre_lidar_m[:2],
                        fontsize=8, xytext=(5, 5), textcoords="offset points")
        ax.set_aspect("equal")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
        ax.legend(fontsize=8)
        ax.set_title("Lidar scan (lidar frame)")
        fig.tight_layout()
        files["lidar"] = out / "lidar.png"
        atomic_save(files["lidar"], lambda tmp: fig.savefig(tmp, dpi=100))
        plt.close(fig)

    files["json"] = out / "frame.json"
    atomic_write_bytes(files["json"], json.dumps(frame_json(fr, runner), indent=1).encode())
    return files
