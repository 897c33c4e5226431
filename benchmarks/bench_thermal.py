"""Thermal detector throughput (fps) on 640x512 frames: full frame and with a track ROI.

Also with the runner's background model (:class:`ThermalBackground`, armed: the fit, the blob
test and one ``observe`` per frame) in the track ROI, as ``run`` uses the detector, beside the
static-heat model it replaced there (:class:`StaticHeatModel`, same loop).

Baseline measured in the same run: Yen thresholding alone (histogram + threshold) on the full
frame. Each figure is the best of several passes (the 2 cores are shared; the best pass is the
least disturbed one). Writes ``benchmarks/results/thermal.json``. Goal: >= 500 fps.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from uav_replay.pipeline.thermal import (StaticHeatModel, ThermalBackground, ThermalParams, detect_thermal,
                                         roi_around_box, yen_threshold)

import cv2


def _frames(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    y = np.linspace(70, 110, 512)[:, None] + np.zeros((1, 640))
    for k in range(n):
        img = y + rng.normal(0, 5, (512, 640))
        x0 = 200 + 3 * k % 200
        img[250:274, x0:x0 + 40] = 170
        img[250:256, x0:x0 + 6] = img[250:256, x0 + 34:x0 + 40] = 240
        img[60:200, 500:600] = 180  # radiator
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def _fps(fn, frames, repeat: int) -> float:
    """Best of ``repeat`` passes over ``frames`` (the machine is shared: the best pass is the least disturbed)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for f in frames:
            fn(f)
        best = min(best, time.perf_counter() - t0)
    return len(frames) / best


def main() -> None:
    rng = np.random.default_rng(0)
    frames = _frames(50, rng)
    p = ThermalParams()
    roi = roi_around_box(np.array([300, 240, 360, 284]), (512, 640), scale=3.0, min_size_px=96)
    for f in frames[:5]:
        detect_thermal(f, params=p)
    base = _fps(lambda f: yen_threshold(cv2.calcHist([f], [0], None, [256], [0, 256]).ravel()) and cv2.threshold(f, 128, 1, cv2.THRESH_BINARY), frames, 10)
    full = _fps(lambda f: detect_thermal(f, params=p), frames, 10)
    with_roi = _fps(lambda f: detect_thermal(f, params=p, roi_xyxy=roi), frames, 10)
    bg = ThermalBackground((512, 640))
    for f in frames[:20]:
        bg.observe(f, dt_s=1 / 30)

    def with_background(f: np.ndarray) -> None:
        r = detect_thermal(f, params=p, roi_xyxy=roi, background=bg)
        bg.observe(f, dt_s=1 / 30, exclude_xyxy_px=r.boxes_xyxy_px[:1], fit=r.background_fit)

    roi_bg = _fps(with_background, frames, 10)
    static = StaticHeatModel((512, 640))
    for f in frames[:20]:
        static.observe(f, 100, dt_s=1 / 30)

    def with_static(f: np.ndarray) -> None:
        r = detect_thermal(f, params=p, roi_xyxy=roi, static=static)
        static.observe(f, r.threshold, dt_s=1 / 30)

    roi_static = _fps(with_static, frames, 10)
    res = {"frame_px": [640, 512], "frames_per_pass": len(frames), "passes": 10, "timing": "best pass",
           "fps_full_frame": round(full, 1), "fps_track_roi": round(with_roi, 1),
           "fps_track_roi_with_background": round(roi_bg, 1), "ratio_background_vs_roi": round(roi_bg / with_roi, 3),
           "fps_track_roi_with_static_heat": round(roi_static, 1),
           "ratio_background_vs_static_heat": round(roi_bg / roi_static, 3),
           "fps_baseline_yen_threshold_only": round(base, 1),
           "ratio_full_vs_baseline": round(full / base, 3), "ratio_roi_vs_full": round(with_roi / full, 3),
           "goal_fps": 500, "meets_goal_full": full >= 500, "meets_goal_roi": with_roi >= 500,
           "loadavg": list(os.getloadavg()), "cpu_count": os.cpu_count(), "python": platform.python_version(),
           "cv2": cv2.__version__}
    out = Path(__file__).resolve().parent / "results" / "thermal.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
