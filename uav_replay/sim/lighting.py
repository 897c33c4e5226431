"""Illumination timeline and the iPhone's auto-exposure (AE).

The hall lights are on except during the dark segments (fractions of the duration, so short
recordings have one too) or always off (``night``). The AE keeps ``iso * exposure_time * lux``
at a target, smoothed in log space with a time constant of ``ae_settle_s / 4`` (settled to ~2 %
after ``ae_settle_s``); in dim light it aims for a darker image (as phone cameras do), so
lights-off frames are dark, high-ISO and noisy. Shutter time is used first (up to the frame
period), then ISO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uav_replay.sim.scenario import LightingParams

# Exposure product (ISO * s) giving a well-exposed image at 1 lux, so that 400 lux -> ISO 100
# at 1/120 s.
EXPOSURE_CONSTANT = 400.0 * (1.0 / 120.0) * 100.0
BASE_ISO = 100.0
DIM_TARGET_LUX = 50.0  # below this illuminance the AE targets a darker image


@dataclass(frozen=True, slots=True)
class ExposureTrack:
    """Per-frame AE output, arrays of shape ``(N,)``.

    :param iso: ISO of each frame.
    :param exposure_time_s: shutter time, s.
    :param brightness: image brightness relative to a well-exposed lit frame (1 = nominal).
    :param lights_on: whether the hall lights were on at the frame's capture time.
    """

    iso: np.ndarray
    exposure_time_s: np.ndarray
    brightness: np.ndarray
    lights_on: np.ndarray


def dark_segments_s(params: LightingParams, duration_s: float) -> list[tuple[float, float]]:
    """Lights-off intervals in s since t0."""
    if params.always_dark:
        return [(0.0, float(duration_s))]
    return [(float(a * duration_s), float(b * duration_s)) for a, b in params.dark_segments]


def lights_on(t_s: np.ndarray, params: LightingParams, duration_s: float) -> np.ndarray:
    """``(N,)`` bool: lights on at ``t_s`` (s since t0); segments are ``[start, end)``."""
    t = np.asarray(t_s, np.float64)
    on = np.ones(t.shape, bool)
    for a, b in dark_segments_s(params, duration_s):
        on &= ~((t >= a) & (t < b))
    return on


def illuminance_lux(t_s: np.ndarray, params: LightingParams, duration_s: float) -> np.ndarray:
    return np.where(lights_on(t_s, params, duration_s), params.lit_lux, params.dark_lux)


def _target_product(lux: np.ndarray) -> np.ndarray:
    """Exposure product (ISO * s) the AE aims for at ``lux``."""
    dim = np.minimum(1.0, (lux / DIM_TARGET_LUX) ** 0.35)
    return EXPOSURE_CONSTANT * dim / lux


def auto_exposure(frame_times_s: np.ndarray, params: LightingParams, duration_s: float) -> ExposureTrack:
    """Run the AE over the frames at ``frame_times_s`` (s since t0, increasing)."""
    t = np.asarray(frame_times_s, np.float64)
    lux = illuminance_lux(t, params, duration_s)
    target = np.log(_target_product(lux))
    tau = max(params.ae_settle_s / 4.0, 1e-6)
    log_e = np.empty_like(t)
    state = target[0] if len(t) else 0.0
    prev_t = t[0] if len(t) else 0.0
    for i in range(len(t)):
        alpha = 1.0 - np.exp(-(t[i] - prev_t) / tau)
        state = state + alpha * (target[i] - state)
        log_e[i] = state
        prev_t = t[i]
    product = np.exp(log_e)
    exposure = np.clip(product / BASE_ISO, params.min_exposure_s, params.max_exposure_s)
    iso = np.clip(product / exposure, params.iso_min, params.iso_max)
    brightness = lux * iso * exposure / EXPOSURE_CONSTANT
    return ExposureTrack(iso, exposure, brightness, lux >= params.lit_lux)


def segments_where(times_s: np.ndarray, flags: np.ndarray) -> list[tuple[float, float]]:
    """Runs of True in ``flags`` as ``[(first_time, last_time), ...]`` (s)."""
    out: list[tuple[float, float]] = []
    start = None
    for t, f in zip(times_s, flags):
        if f and start is None:
            start = t
        if not f and start is not None:
            out.append((float(start), float(last)))
            start = None
        last = t
    if start is not None:
        out.append((float(start), float(last)))
    return out
