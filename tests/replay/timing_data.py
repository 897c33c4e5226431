"""Recordings with exact, known clock faults for the clock / check / sync / player tests.

Payloads are tiny (a 2x2 thermal image, 5-beam scans, fake JPEG bytes) so 60 s stays cheap; every
stamp and log time is chosen here, and the returned truth says what was injected.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        ScanRecord, TransformRecord, TransformsRecord, TruthBox, TruthBoxesRecord)

T0_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class SensorTruth:
    offset_ms: float = 0.0
    drift_ppm: float = 0.0
    floor_ms: float = 1.0
    jitter_ms: float = 1.0   # mean of the exponential jitter above the floor


@dataclass
class Faults:
    """Per role: indices of messages to drop / duplicate / deliver late, gaps (s), clock jumps."""

    drop: dict = field(default_factory=dict)         # Role -> set of indices
    duplicate: dict = field(default_factory=dict)    # Role -> set of indices (sent twice)
    late: dict = field(default_factory=dict)         # Role -> set of indices (arrive after the next one)
    gaps: dict = field(default_factory=dict)         # Role -> list[(start_s, end_s)]
    jumps: dict = field(default_factory=dict)        # sensor -> (at_s, jump_ms)


DEFAULT_SENSORS = {
    "iphone": SensorTruth(35.0, 20.0, 12.0, 2.0),
    "flir": SensorTruth(12.5, -15.0, 8.0, 1.5),
    "hokuyo": SensorTruth(-8.0, 5.0, 2.0, 0.5),
    "vicon": SensorTruth(0.0, 0.0, 1.0, 0.3),
}

RATES = {Role.RGB_IMAGE: 60.0, Role.RGB_EXPOSURE: 60.0, Role.THERMAL_IMAGE: 30.0, Role.LIDAR: 40.0,
         Role.VICON_DRONE: 100.0, Role.VICON_RIG: 100.0, Role.TRUTH_RGB_BOXES: 60.0}
SENSOR_OF = {Role.RGB_IMAGE: "iphone", Role.RGB_EXPOSURE: "iphone", Role.TRUTH_RGB_BOXES: "iphone",
             Role.THERMAL_IMAGE: "flir", Role.LIDAR: "hokuyo", Role.VICON_DRONE: "vicon", Role.VICON_RIG: "vicon"}


def drone_position(t_s: float) -> np.ndarray:
    """Known drone path for interpolation tests: x = 2 + t, y = sin(t), z = 1.2 (m)."""
    return np.array([2.0 + t_s, np.sin(t_s), 1.2])


def drone_yaw(t_s: float) -> float:
    return 0.5 * t_s


def _record(role: Role, stamp_ns: int, index: int, capture_s: float):
    if role is Role.RGB_IMAGE:
        return CompressedImageRecord(stamp_ns, "iphone_optical", "jpeg", b"\xff\xd8fake" + index.to_bytes(4, "little"))
    if role is Role.RGB_EXPOSURE:
        return ExposureRecord(stamp_ns, "iphone_optical", float(100 + index), 0.01)
    if role is Role.TRUTH_RGB_BOXES:
        return TruthBoxesRecord(stamp_ns, "iphone_optical", (TruthBox(index, 0, index + 10, 10, True, 0.0),))
    if role is Role.THERMAL_IMAGE:
        return RawImageRecord.from_array(stamp_ns, "flir_optical", np.full((2, 2), index % 256, np.uint8))
    if role is Role.LIDAR:
        return ScanRecord(stamp_ns, "hokuyo", -1.0, 1.0, 0.5, 0.0, 0.025, 0.02, 30.0,
                          np.full(5, float(index), np.float32))
    if role is Role.VICON_DRONE:
        yaw = drone_yaw(capture_s)
        return TransformRecord(stamp_ns, "world", "phantom", drone_position(capture_s),
                               np.array([0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)]))
    if role is Role.VICON_RIG:
        return TransformRecord(stamp_ns, "world", "rig", np.array([0.0, 0.0, 1.2]), np.array([0.0, 0.0, 0.0, 1.0]))
    raise ValueError(role)


def write_timed_recording(path: Path, *, duration_s: float, seed: int = 0, sensors=None, faults: Faults | None = None,
                          roles=tuple(RATES), chunk_size: int = 256 * 1024) -> dict:
    """Write the recording; returns truth ``{role: {...}}`` plus ``t0_ns`` and ``sensors``."""
    sensors = {**DEFAULT_SENSORS, **(sensors or {})}
    faults = faults or Faults()
    rng = np.random.default_rng(seed)
    out = []  # (log_ns, order, role, record)
    truth: dict = {"t0_ns": T0_NS, "sensors": sensors, "streams": {}}
    order = 0
    for role in roles:
        rate = RATES[role]
        sensor = SENSOR_OF[role]
        st = sensors[sensor]
        n = int(round(duration_s * rate))
        jump = faults.jumps.get(sensor)
        info = {"expected": n, "written": 0, "dropped": [], "duplicated": [], "late": [], "gap_lost": 0}
        period_ns = 1e9 / rate
        # truth boxes share the image's latencies so they arrive with their frame
        lat_rng = np.random.default_rng([seed, 7 if role is Role.TRUTH_RGB_BOXES else hash(role.value) % 1000])
        if role in (Role.RGB_IMAGE, Role.TRUTH_RGB_BOXES):
            lat_rng = np.random.default_rng([seed, 7])
        lat = st.floor_ms * 1e6 + np.minimum(lat_rng.exponential(st.jitter_ms * 1e6, n), 0.4 * period_ns)  # no natural reorder
        for i in range(n):
            capture = T0_NS + int(round(i * period_ns))
            t_s = (capture - T0_NS) * 1e-9
            stamp = capture + int(round(st.offset_ms * 1e6 + st.drift_ppm * 1e-6 * (capture - T0_NS)))
            if jump is not None and t_s >= jump[0]:
                stamp += int(round(jump[1] * 1e6))
            if any(a <= t_s < b for a, b in faults.gaps.get(role, ())):
                info["gap_lost"] += 1
                continue
            if i in faults.drop.get(role, ()):
                info["dropped"].append(stamp)
                continue
            log = capture + int(lat[i])
            if i in faults.late.get(role, ()):
                log += int(1.5 * period_ns)  # arrives after the next message
                info["late"].append(stamp)
            rec = _record(role, stamp, i, t_s)
            out.append((log, order, role, rec)); order += 1
            info["written"] += 1
            if i in faults.duplicate.get(role, ()):
                out.append((log + 100_000, order, role, rec)); order += 1  # 0.1 ms later, same stamp
                info["duplicated"].append(stamp)
                info["written"] += 1
        truth["streams"][role] = info
    # latched / slow streams
    out.append((T0_NS, -2, Role.TF_STATIC, TransformsRecord((
        TransformRecord(T0_NS, "rig", "hokuyo", np.zeros(3), np.array([0.0, 0, 0, 1])),))))
    out.append((T0_NS + 1_000, -1, Role.RGB_INFO, CameraInfoRecord(
        T0_NS, "iphone_optical", 1920, 1080, np.array([[1000.0, 0, 960], [0, 1000, 540], [0, 0, 1]]), np.zeros(5))))
    out.sort(key=lambda m: (m[0], m[1]))
    with RecordingWriter(path, chunk_size=chunk_size) as w:
        for log, _, role, rec in out:
            w.write(role, rec, log_time_ns=log)
    return truth


FAULTS_60S = Faults(
    drop={Role.LIDAR: {10, 11, 50, 700, 1501}, Role.RGB_IMAGE: {3, 400, 2000}},
    duplicate={Role.RGB_EXPOSURE: {5, 77, 3000}, Role.VICON_RIG: {123}},
    late={Role.THERMAL_IMAGE: {20, 40, 1000}, Role.LIDAR: {300}},
    gaps={Role.VICON_DRONE: [(10.0, 10.5)], Role.THERMAL_IMAGE: [(30.0, 31.0)]},
)


def faulted_60s(tmp_path_factory) -> tuple[Path, dict]:
    """The 60 s recording with :data:`FAULTS_60S` (about 1 MB, written in ~1.5 s)."""
    path = tmp_path_factory.mktemp("timing") / "faulted60.mcap"
    return path, write_timed_recording(path, duration_s=60.0, seed=3, faults=FAULTS_60S)
