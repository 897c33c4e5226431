"""Scenario configuration: frozen parameter dataclasses, the ``default`` / ``night`` presets, and
merging of a TOML dict into a preset (:func:`from_dict`).

Precedence (lowest to highest): the dataclass defaults, the named preset
(:func:`scenario_preset`), the ``--config`` TOML file, then the command-line options
(``--duration``, ``--seed``) applied by the CLI. The TOML layout mirrors the dataclasses:
top-level keys of :class:`Scenario`, and one table per nested dataclass (``[lighting]``,
``[rgb]``, ``[thermal]``, ``[lidar]``, ``[vicon]``, ``[trajectory]``, ``[clock.iphone]`` ...).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from uav_replay.errors import UsageError

SENSORS = ("iphone", "flir", "hokuyo", "vicon")


@dataclass(frozen=True, slots=True)
class ClockParams:
    """Clock and transport faults of one sensor (all its streams share the clock).

    ``header.stamp = capture + offset + drift * (capture - t0) [+ jump after jump_at_s]``;
    ``log_time = capture + latency_floor + Exp(latency_jitter)`` (+ extra delay for reorders).

    :param offset_ms: constant stamp offset against the host clock, ms.
    :param drift_ppm: stamp clock rate error, parts per million.
    :param latency_floor_ms: minimum transport latency, ms.
    :param latency_jitter_ms: mean of the exponential jitter added to the floor, ms.
    :param drop_rate: probability that a message is lost (0..1).
    :param duplicate_rate: probability that a message is delivered twice (0..1).
    :param reorder_rate: probability that a message is delayed past its successor (0..1).
    :param gap_start_s: start of a silent gap, s since t0 (only when ``gap_duration_s > 0``).
    :param gap_duration_s: length of the gap, s; 0 = no gap.
    :param jump_at_s: time of a clock jump, s since t0 (only when ``jump_ms != 0``).
    :param jump_ms: size of the stamp jump, ms; 0 = no jump.
    :param latency_step_at_s: time from which the transport latency is larger, s since t0 (only when
        ``latency_step_ms != 0``): the stamps keep their cadence, the log times move (an exposure that
        grew, a network path that changed). Not a clock fault: ``check`` must still pass.
    :param latency_step_ms: how much the latency grows (negative: shrinks) from then on, ms.
    """

    offset_ms: float = 0.0
    drift_ppm: float = 0.0
    latency_floor_ms: float = 1.0
    latency_jitter_ms: float = 0.5
    drop_rate: float = 0.005
    duplicate_rate: float = 0.002
    reorder_rate: float = 0.002
    gap_start_s: float = 0.0
    gap_duration_s: float = 0.0
    jump_at_s: float = 0.0
    jump_ms: float = 0.0
    latency_step_at_s: float = 0.0
    latency_step_ms: float = 0.0


@dataclass(frozen=True, slots=True)
class Clocks:
    """Per-sensor clock faults (TOML ``[clock.<sensor>]``)."""

    iphone: ClockParams = ClockParams(35.0, 20.0, 12.0, 2.0)
    flir: ClockParams = ClockParams(12.5, -15.0, 8.0, 1.5)
    hokuyo: ClockParams = ClockParams(-8.0, 5.0, 2.0, 0.4)
    vicon: ClockParams = ClockParams(0.0, 0.0, 1.0, 0.2)

    def of(self, sensor: str) -> ClockParams:
        return getattr(self, sensor)


@dataclass(frozen=True, slots=True)
class LightingParams:
    """Illumination timeline and the iPhone's auto-exposure.

    :param lit_lux: hall illuminance with the lights on, lux.
    :param dark_lux: residual illuminance with the lights off, lux.
    :param dark_segments: lights-off intervals as fractions of the duration, ``((start, end), ...)``.
    :param always_dark: lights off for the whole recording (``night``).
    :param ae_settle_s: auto-exposure settling time (about 4 time constants), s.
    :param iso_min: lowest ISO the AE uses.
    :param iso_max: highest ISO the AE may use (a real iPhone XS stops near 2304; the sim does not).
    :param iso_threshold: the ISO that marks "dark" for the pipeline's modality switch.
    :param min_exposure_s: shortest shutter time, s.
    :param max_exposure_s: longest shutter time (bounded by the frame period), s.
    """

    lit_lux: float = 400.0
    dark_lux: float = 0.3
    dark_segments: tuple[tuple[float, float], ...] = ((0.55, 0.75),)
    always_dark: bool = False
    ae_settle_s: float = 0.5
    iso_min: float = 25.0
    iso_max: float = 25600.0
    iso_threshold: float = 6400.0
    min_exposure_s: float = 1.0 / 4000.0
    max_exposure_s: float = 1.0 / 60.0


@dataclass(frozen=True, slots=True)
class RgbParams:
    """iPhone XS Max main camera.

    :param hfov_deg: horizontal field of view, degrees.
    :param read_noise: noise std at base ISO, digital numbers (0..255).
    :param jpeg_quality: JPEG quality 1..100.
    :param motion_blur: render motion blur over the shutter time.
    """

    width_px: int = 1920
    height_px: int = 1080
    rate_hz: float = 60.0
    hfov_deg: float = 67.0
    read_noise: float = 1.2
    jpeg_quality: int = 85
    motion_blur: bool = True


@dataclass(frozen=True, slots=True)
class ThermalParams:
    """FLIR Vue Pro 640 and the scene's temperatures (deg C).

    :param agc: automatic gain control (histogram range follows the scene); off = fixed range.
    :param fixed_range_c: the range used when ``agc`` is off, ``(low, high)`` deg C.
    :param agc_tau_s: AGC time constant, s.
    :param noise_c: temporal noise (NETD-like) std, deg C.
    """

    width_px: int = 640
    height_px: int = 512
    rate_hz: float = 30.0
    hfov_deg: float = 45.0
    ambient_c: float = 21.0
    motor_c: float = 52.0
    body_c: float = 33.0
    arm_c: float = 27.0
    gear_c: float = 21.8
    rotor_c: float = 23.0
    lamp_c: float = 40.0
    agc: bool = True
    fixed_range_c: tuple[float, float] = (15.0, 60.0)
    agc_tau_s: float = 0.3
    noise_c: float = 0.08


@dataclass(frozen=True, slots=True)
class LidarParams:
    """Hokuyo UST-10LX planar scanner."""

    rate_hz: float = 40.0
    angle_min_deg: float = -90.0
    angle_max_deg: float = 90.0
    angle_increment_deg: float = 0.25
    range_min_m: float = 0.02
    range_max_m: float = 30.0
    range_noise_m: float = 0.015
    dropout_rate: float = 0.002


@dataclass(frozen=True, slots=True)
class ViconParams:
    """VICON motion capture: drone and rig poses."""

    rate_hz: float = 100.0
    noise_m: float = 0.0003
    noise_rad: float = 0.0005


@dataclass(frozen=True, slots=True)
class TrajectoryParams:
    """Default flight.

    :param keyframe_jitter_m: std of the seed's perturbation of each keyframe, m.
    :param speed_scale: time scale of the flight (1 = nominal; > 1 flies faster).
    """

    keyframe_jitter_m: float = 0.15
    speed_scale: float = 1.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """Everything that defines a simulated recording except seed, duration and trajectory file.

    :param t0_ns: host time of the first capture, ns.
    :param duration_s: default duration, s (the CLI's ``--duration`` overrides it).
    """

    name: str = "default"
    duration_s: float = 60.0
    t0_ns: int = 1_700_000_000_000_000_000
    lighting: LightingParams = LightingParams()
    rgb: RgbParams = RgbParams()
    thermal: ThermalParams = ThermalParams()
    lidar: LidarParams = LidarParams()
    vicon: ViconParams = ViconParams()
    trajectory: TrajectoryParams = TrajectoryParams()
    clock: Clocks = field(default_factory=Clocks)


PRESETS = ("default", "night")


def scenario_preset(name: str) -> Scenario:
    """The named preset: ``default`` (lit, one dark segment) or ``night`` (dark throughout).

    :raises UsageError: for an unknown name.
    """
    if name == "default":
        return Scenario()
    if name == "night":
        return Scenario(name="night", lighting=LightingParams(always_dark=True, dark_segments=()))
    raise UsageError(f"unknown scenario {name!r}; expected one of {', '.join(PRESETS)}")


def from_dict(data: Mapping[str, Any], *, base: Scenario | None = None) -> Scenario:
    """Merge a (TOML) dict into ``base`` (default: the preset named by ``data["name"]`` or ``default``).

    :raises UsageError: one line naming the key, for unknown keys and values of the wrong type.
    """
    if base is None:
        name = data.get("name", "default")
        if not isinstance(name, str):
            raise UsageError(f"name: expected a string, found {type(name).__name__}")
        base = scenario_preset(name)
    sc = _merge(base, data, "")
    validate(sc)
    return sc


def to_dict(obj: Any) -> dict[str, Any]:
    """A scenario (or nested params) as a plain dict of TOML-able values (tuples become lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = to_dict(v) if dataclasses.is_dataclass(v) else _plain(v)
    return out


def _plain(v: Any) -> Any:
    return [_plain(x) for x in v] if isinstance(v, tuple) else v


def _merge(obj: Any, data: Mapping[str, Any], where: str) -> Any:
    if not isinstance(data, Mapping):
        raise UsageError(f"[{where.rstrip('.')}]: expected a table, found {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(obj)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        path = f"{where}{key}"
        if key not in names:
            raise UsageError(f"unknown key {path!r} in config; expected one of {', '.join(sorted(names))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _merge(current, value, path + ".")
        else:
            changes[key] = _coerce(current, value, path)
    return replace(obj, **changes)


def _coerce(current: Any, value: Any, path: str) -> Any:
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise UsageError(f"{path}: expected true or false, found {value!r}")
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"{path}: expected an integer, found {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"{path}: expected a number, found {value!r}")
        return float(value)
    if isinstance(current, str):
        if not isinstance(value, str):
            raise UsageError(f"{path}: expected a string, found {value!r}")
        return value
    if isinstance(current, tuple):
        return _coerce_tuple(current, value, path)
    raise UsageError(f"{path}: cannot be set from a config file")


def _coerce_tuple(current: tuple, value: Any, path: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise UsageError(f"{path}: expected an array, found {value!r}")
    nested = path.endswith("dark_segments")
    if nested:
        out = []
        for item in value:
            if (not isinstance(item, (list, tuple)) or len(item) != 2
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in item)):
                raise UsageError(f"{path}: expected [[start, end], ...] fractions, found {item!r}")
            out.append((float(item[0]), float(item[1])))
        return tuple(out)
    if len(value) != len(current) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise UsageError(f"{path}: expected {len(current)} numbers, found {value!r}")
    return tuple(float(x) for x in value)


def validate(sc: Scenario) -> None:
    """Check value ranges. :raises UsageError: naming the first bad value."""
    if sc.duration_s <= 0:
        raise UsageError(f"duration_s: expected > 0 s, found {sc.duration_s}")
    for start, end in sc.lighting.dark_segments:
        if not 0.0 <= start < end <= 1.0:
            raise UsageError(f"lighting.dark_segments: expected 0 <= start < end <= 1, found [{start}, {end}]")
    for name, hz in (("rgb.rate_hz", sc.rgb.rate_hz), ("thermal.rate_hz", sc.thermal.rate_hz),
                     ("lidar.rate_hz", sc.lidar.rate_hz), ("vicon.rate_hz", sc.vicon.rate_hz)):
        if not 0.0 < hz <= 1000.0:
            raise UsageError(f"{name}: expected 0 < rate <= 1000 Hz, found {hz}")
    if not 1 <= sc.rgb.jpeg_quality <= 100:
        raise UsageError(f"rgb.jpeg_quality: expected 1..100, found {sc.rgb.jpeg_quality}")
    for name, fov in (("rgb.hfov_deg", sc.rgb.hfov_deg), ("thermal.hfov_deg", sc.thermal.hfov_deg)):
        if not 5.0 <= fov <= 150.0:
            raise UsageError(f"{name}: expected 5..150 deg, found {fov}")
    for name, px in (("rgb.width_px", sc.rgb.width_px), ("rgb.height_px", sc.rgb.height_px),
                     ("thermal.width_px", sc.thermal.width_px), ("thermal.height_px", sc.thermal.height_px)):
        if not 16 <= px <= 8192:
            raise UsageError(f"{name}: expected 16..8192 px, found {px}")
    lo, hi = sc.thermal.fixed_range_c
    if not lo < hi:
        raise UsageError(f"thermal.fixed_range_c: expected low < high, found [{lo}, {hi}]")
    if sc.lighting.lit_lux <= 0 or sc.lighting.dark_lux <= 0:
        raise UsageError("lighting: expected lit_lux and dark_lux > 0")
    if sc.trajectory.speed_scale <= 0:
        raise UsageError(f"trajectory.speed_scale: expected > 0, found {sc.trajectory.speed_scale}")
    for sensor in SENSORS:
        c = sc.clock.of(sensor)
        for name in ("drop_rate", "duplicate_rate", "reorder_rate"):
            v = getattr(c, name)
            if not 0.0 <= v < 0.5:
                raise UsageError(f"clock.{sensor}.{name}: expected 0 <= rate < 0.5, found {v}")
        for name in ("latency_floor_ms", "latency_jitter_ms", "gap_duration_s", "gap_start_s", "jump_at_s"):
            v = getattr(c, name)
            if v < 0:
                raise UsageError(f"clock.{sensor}.{name}: expected >= 0, found {v}")
