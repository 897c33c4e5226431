"""Motion-based clock offsets from a recording: collect tracks and truth, then match them.

One streaming pass over a :class:`~uav_replay.replay.source.Source` collects, per sensor, the
drone's measured track on the sensor's own stamps (``header.stamp``, uncorrected):

- ``thermal``: the thermal detector's box centre (the detection the box tracker chose, not the
  filtered track, whose smoothing lags), px;
- ``rgb``: the RGB detector's box centre, px (only when a detector is given);
- ``lidar``: the foreground cluster centre nearest the truth (``lidar_gate_m``), lidar-frame
  ``[x, y]`` m, matched in polar form (bearing as arc length, range); the drone is in the scan
  plane only now and then, so short recordings give a wide precision (10-40 ms on 3-6 s);

and the VICON truth (drone poses on the reference clock) expressed the same way: projected into
each camera with the recorded CameraInfo, ``/tf_static`` and the VICON rig pose, or moved into
the lidar frame. :func:`uav_replay.pipeline.motion.estimate_motion_offset` then finds each lag.
With ``truth_boxes=True`` the cameras' truth-box centres stand in for detections (tests, and a
check of the method itself).

An estimate is given only when it is one (:mod:`uav_replay.pipeline.motion`): not on the search
bound, and, for a camera, from a track that follows the drone - at least
``MotionParams.min_follow_fraction`` of its box centres inside the drone's VICON box projected
into the camera at the fitted lag (:func:`uav_replay.pipeline.projection.project_drone_box`, the
hull the run evaluates against). The lidar's track is the cluster nearest the truth within
``lidar_gate_m`` already, so it follows the truth by construction.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from uav_replay.geometry import invert_T, make_T, transform_points
from uav_replay.pipeline.lidar import LidarBackground, LidarParams, segment_scan
from uav_replay.pipeline.motion import (MotionOffset, MotionParams, estimate_motion_offset, fraction_inside,
                                        project_box_centres_px, refuse_unfollowed)
from uav_replay.pipeline.projection import project_drone_box, truth_hulls
from uav_replay.pipeline.thermal import StaticHeatModel, StaticHeatParams, ThermalParams, detect_thermal, roi_around_box
from uav_replay.pipeline.track import BoxTracker, TrackerInput, TrackerParams
from uav_replay.replay.clock import ClockOverride
from uav_replay.schemas.contract import FRAME_FLIR, FRAME_HOKUYO, FRAME_IPHONE, TRUTH_METADATA_NAME, Role
from uav_replay.schemas.records import CompressedImageRecord, RawImageRecord

SENSORS = ("rgb", "thermal", "lidar")
# Contract sensor (clock) name of each measured stream.
CLOCK_SENSOR = {"rgb": "iphone", "thermal": "flir", "lidar": "hokuyo"}
_IMAGE = {"rgb": Role.RGB_IMAGE, "thermal": Role.THERMAL_IMAGE}
_INFO = {"rgb": Role.RGB_INFO, "thermal": Role.THERMAL_INFO}
_TRUTH = {"rgb": Role.TRUTH_RGB_BOXES, "thermal": Role.TRUTH_THERMAL_BOXES}
_FRAME = {"rgb": FRAME_IPHONE, "thermal": FRAME_FLIR}


@dataclass(frozen=True, slots=True)
class CollectParams:
    """How tracks are collected (the detectors' and tracker's settings are the run's defaults).

    :param lidar_gate_m: a lidar cluster farther than this from the truth (at lag 0) is not the drone.
    :param lidar_min_scans: fewer scans with the drone in the lidar plane than this: no lidar offset.
        Measured with injected offsets: 30 s flights (226-305 such scans) and 15 s flown twice as
        fast (79-190) came within 0.7-3.8 ms, one 15 s flight with 57 within 1 ms; 10 s flights
        (14-23 scans) were 1-37 ms off, several times the precision they claimed (6-35 ms), so
        below 50 the estimate is refused rather than given.
    :param drone_half_extents_m: half size of the drone's box (its x, y, z), m: the thermal
        camera's truth is the centre of that box's image. Default: the motors of a 350 mm (motor
        to motor, diagonal) quadcopter, ``0.35 / (2 sqrt 2)`` m along x and y - the hottest points,
        which bound the thermal box - and half its 0.2 m height.
    :param rgb_half_extents_m: / :param rgb_box_centre_m: the box the RGB detector's box bounds
        (half sizes, and its centre in the body frame), m. :param rgb_shape: its shape in plan,
        ``"cylinder"`` or ``"box"``.
    """

    thermal: ThermalParams = ThermalParams()
    thermal_static: StaticHeatParams | None = StaticHeatParams()
    tracker: TrackerParams = TrackerParams(birth_hits=2, max_misses=5)
    lidar: LidarParams = LidarParams()
    lidar_gate_m: float = 0.5
    lidar_min_scans: int = 50
    drone_half_extents_m: tuple[float, float, float] = (0.124, 0.124, 0.1)
    # What the RGB box bounds: the whole airframe, rotor tips (0.244 m) to landing gear, centred
    # 42 mm below the body origin (136 mm below to 52 mm above); an origin-centred box instead
    # biased the RGB lag by about +7 ms (3 recordings).
    rgb_half_extents_m: tuple[float, float, float] = (0.244, 0.244, 0.094)
    rgb_box_centre_m: tuple[float, float, float] = (0.0, 0.0, -0.042)
    # Round in plan (the rotor tips), not a box: see project_box_centres_px's ``shape``.
    rgb_shape: str = "cylinder"


@dataclass(slots=True)
class Tracks:
    """What one pass collected. Times ns; camera tracks px, the lidar's m (lidar frame x, y)."""

    meas_t_ns: dict[str, list[int]] = field(default_factory=dict)
    meas: dict[str, list[np.ndarray]] = field(default_factory=dict)
    lidar_scans: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (stamp, (K, 2) centres)
    truth_t_ns: list[int] = field(default_factory=list)
    truth_world_m: list[np.ndarray] = field(default_factory=list)
    truth_T: list[np.ndarray] = field(default_factory=list)  # (4, 4) T_world_drone
    T_world_rig: np.ndarray | None = None
    T_rig: dict[str, np.ndarray] = field(default_factory=dict)  # camera / "lidar" -> T_rig_sensor
    K: dict[str, np.ndarray] = field(default_factory=dict)
    dist: dict[str, np.ndarray] = field(default_factory=dict)  # camera -> recorded distortion (plumb_bob)
    size_px: dict[str, tuple[int, int]] = field(default_factory=dict)  # camera -> (width, height)
    truth: dict[str, Any] | None = None  # a simulated recording's truth metadata (the drone it flew)

    def add(self, sensor: str, t_ns: int, value: np.ndarray) -> None:
        self.meas_t_ns.setdefault(sensor, []).append(int(t_ns))
        self.meas.setdefault(sensor, []).append(np.asarray(value, np.float64))


def _T(rec) -> np.ndarray:
    return make_T(rec.rotation_xyzw, rec.translation_m)


def collect_tracks(source, *, sensors: Iterable[str] = ("thermal", "lidar"), truth_boxes: bool = False,
                   detector: Any = None, params: CollectParams = CollectParams()) -> Tracks:
    """One pass over ``source``: measured tracks (sensor stamps) and VICON truth.

    :param sensors: any of ``rgb``, ``thermal``, ``lidar``; ``rgb`` needs ``detector`` unless
        ``truth_boxes``.
    :param truth_boxes: use the truth boxes' centres as the cameras' detections.
    :param detector: an ``RgbDetector`` for ``rgb`` (None: ``rgb`` is skipped without truth boxes).
    """
    sensors = tuple(sensors)
    bad = [s for s in sensors if s not in SENSORS]
    if bad:
        raise ValueError(f"unknown sensor {bad[0]!r}; expected any of {', '.join(SENSORS)}")
    c = source.contract
    cams = [s for s in sensors if s != "lidar" and (truth_boxes or s == "thermal" or detector is not None)]
    topics = {c.topic(Role.VICON_DRONE): "drone", c.topic(Role.VICON_RIG): "rig", c.topic(Role.TF_STATIC): "tf"}
    for cam in cams:
        topics[c.topic(_INFO[cam])] = ("info", cam)
        topics[c.topic(_TRUTH[cam] if truth_boxes else _IMAGE[cam])] = ("truth" if truth_boxes else "image", cam)
    if "lidar" in sensors:
        topics[c.topic(Role.LIDAR)] = "scan"
    out = Tracks()
    meta = source.metadata(TRUTH_METADATA_NAME) if hasattr(source, "metadata") else None
    try:
        out.truth = json.loads(meta["json"]) if meta and "json" in meta else None
    except ValueError:
        out.truth = None
    trackers = {cam: BoxTracker(params.tracker) for cam in cams}
    last_t: dict[str, int] = {}
    static: StaticHeatModel | None = None
    background: LidarBackground | None = None
    for msg in source.iter_decoded(list(topics)):
        kind = topics.get(msg.raw.topic)
        rec = msg.record
        if kind == "drone":
            out.truth_t_ns.append(int(rec.stamp_ns))
            out.truth_world_m.append(np.asarray(rec.translation_m, np.float64))
            out.truth_T.append(_T(rec))
        elif kind == "rig":
            if out.T_world_rig is None:
                out.T_world_rig = _T(rec)
        elif kind == "tf":
            for tf in rec.transforms:
                if tf.child_frame == FRAME_HOKUYO:
                    out.T_rig["lidar"] = _T(tf)
                for cam in cams:
                    if tf.child_frame == _FRAME[cam]:
                        out.T_rig[cam] = _T(tf)
        elif kind == "scan":
            r = np.asarray(rec.ranges_m, np.float64)
            if background is None:
                background = LidarBackground(len(r), params.lidar)
            res = segment_scan(r, rec.angles_rad, background=background, params=params.lidar)
            background.observe(r, res.foreground_mask)
            centres = np.array([cl.centre_lidar_m[:2] for cl in res.clusters], float).reshape(-1, 2)
            out.lidar_scans.append((int(rec.stamp_ns), centres))
        elif isinstance(kind, tuple):
            what, cam = kind
            if what == "info":
                out.K.setdefault(cam, np.asarray(rec.k, np.float64).reshape(3, 3))
                out.dist.setdefault(cam, np.asarray(rec.d, np.float64).reshape(-1))
                out.size_px.setdefault(cam, (int(rec.width), int(rec.height)))
            elif what == "truth":
                vis = [b for b in rec.boxes if b.visible]
                if vis:
                    b = vis[0]
                    out.add(cam, rec.stamp_ns, [(b.x_min + b.x_max) / 2, (b.y_min + b.y_max) / 2])
            else:
                t = int(rec.stamp_ns)
                dt_s = max(t - last_t[cam], 0) / 1e9 if cam in last_t else 0.0
                last_t[cam] = t
                box = _detect(cam, rec, trackers[cam], dt_s, detector, params, static)
                if cam == "thermal" and params.thermal_static is not None:
                    static = box[1]
                if box[0] is not None:
                    b = box[0]
                    out.add(cam, t, [(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
    return out


def _detect(cam: str, rec, tracker: BoxTracker, dt_s: float, detector: Any, params: CollectParams,
            static: StaticHeatModel | None) -> tuple[np.ndarray | None, StaticHeatModel | None]:
    """The runner's detect -> track step for one frame; returns the chosen detection box (or None)."""
    predicted = tracker.predict_box_xyxy_px(dt_s) if tracker.has_track else None
    if cam == "thermal":
        img = rec.to_array() if isinstance(rec, RawImageRecord) else rec.decode()[..., 0]
        if params.thermal_static is not None and (static is None or static.shape_px != img.shape[:2]):
            static = StaticHeatModel(img.shape[:2], params=params.thermal_static)
        roi = roi_around_box(predicted, img.shape[:2]) if predicted is not None else None
        th = detect_thermal(img, params=params.thermal, roi_xyxy=roi, static=static)
        if roi is not None and th.box_xyxy_px is None:
            th = detect_thermal(img, params=params.thermal, static=static)
        if static is not None:
            static.observe(img, th.threshold, dt_s=dt_s)
        boxes, scores = th.boxes_xyxy_px, th.scores
    else:
        img = rec.decode() if isinstance(rec, CompressedImageRecord) else rec.to_array()
        res = detector.detect(img, roi_xyxy=predicted)
        if predicted is not None and len(res.boxes_xyxy_px) == 0:
            res = detector.detect(img)
        boxes, scores = res.boxes_xyxy_px, res.scores
    boxes = np.asarray(boxes, float).reshape(-1, 4)
    out = tracker.step(TrackerInput(dt_s, boxes, np.asarray(scores, float).reshape(-1)))
    return (boxes[out.chosen_index] if out.chosen_index >= 0 else None), static


def reference_tracks(tracks: Tracks, *, half_extents_m: tuple[float, float, float] = (0.124, 0.124, 0.1),
                     boxes: Mapping[str, tuple[tuple[float, ...], tuple[float, ...]]] | None = None,
                     shapes: Mapping[str, str] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The truth per measured sensor: ``(t_ns (M,), values (M, D))`` on the VICON clock.

    Cameras: centre of the image of the drone's box (px, :func:`project_box_centres_px`):
    ``boxes[camera] = (half extents, centre in the body frame)``, else ``half_extents_m`` around
    the origin, shaped ``shapes[camera]`` (default ``"box"``); lidar: the drone's origin in the
    lidar frame, ``[x, y]`` m.
    """
    if not tracks.truth_t_ns or tracks.T_world_rig is None:
        return {}
    t = np.asarray(tracks.truth_t_ns, np.int64)
    order = np.argsort(t, kind="stable")
    t = t[order]
    P = np.asarray(tracks.truth_world_m, np.float64)[order]
    Ts = np.asarray(tracks.truth_T, np.float64)[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # duplicates delivered twice
    t, P, Ts = t[keep], P[keep], Ts[keep]
    out = {}
    for sensor in tracks.meas_t_ns.keys() | ({"lidar"} if tracks.lidar_scans else set()):
        if sensor not in tracks.T_rig:
            continue
        T_world_s = tracks.T_world_rig @ tracks.T_rig[sensor]
        if sensor == "lidar":
            out[sensor] = (t, transform_points(invert_T(T_world_s), P)[:, :2])
        elif sensor in tracks.K:
            half, centre = (boxes or {}).get(sensor, (half_extents_m, (0.0, 0.0, 0.0)))
            uv = project_box_centres_px(Ts, half_extents_m=np.asarray(half), centre_m=np.asarray(centre),
                                        K=tracks.K[sensor], T_world_cam=T_world_s,
                                        shape=(shapes or {}).get(sensor, "box"))
            ok = np.isfinite(uv).all(axis=1)
            out[sensor] = (t[ok], uv[ok])
    return out


def _lidar_track(tracks: Tracks, ref: tuple[np.ndarray, np.ndarray], gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The cluster nearest the truth (at lag 0) in each scan, when within ``gate_m``."""
    rt, rv = ref
    ts, vals = [], []
    for stamp, centres in tracks.lidar_scans:
        if not len(centres) or stamp < rt[0] or stamp > rt[-1]:
            continue
        truth = np.array([np.interp(stamp, rt, rv[:, 0]), np.interp(stamp, rt, rv[:, 1])])
        d = np.linalg.norm(centres - truth, axis=1)
        k = int(np.argmin(d))
        if d[k] <= gate_m:
            ts.append(stamp)
            vals.append(centres[k])
    return np.asarray(ts, np.int64), np.asarray(vals, np.float64).reshape(-1, 2)


def _polar(xy_m: np.ndarray, r0_m: float) -> np.ndarray:
    """``(N, 2)`` lidar-frame ``[x, y]`` m -> ``[r0 * bearing, range]`` m."""
    xy = np.asarray(xy_m, np.float64).reshape(-1, 2)
    return np.column_stack([r0_m * np.arctan2(xy[:, 1], xy[:, 0]), np.hypot(xy[:, 0], xy[:, 1])])


def motion_offsets(source, *, sensors: Iterable[str] = ("thermal", "lidar"), truth_boxes: bool = False,
                   detector: Any = None, collect: CollectParams = CollectParams(),
                   params: MotionParams = MotionParams()) -> dict[str, MotionOffset]:
    """Each sensor's clock offset to VICON from motion (see the module docstring).

    :returns: sensor (``rgb`` / ``thermal`` / ``lidar``) -> :class:`MotionOffset`; a sensor the
        recording cannot serve (no stream, no calibration, no detector) is absent or not ``ok``.
    """
    tracks = collect_tracks(source, sensors=sensors, truth_boxes=truth_boxes, detector=detector, params=collect)
    return offsets_from_tracks(tracks, sensors=sensors, collect=collect, params=params)


def offsets_from_tracks(tracks: Tracks, *, sensors: Iterable[str] = ("thermal", "lidar"),
                        collect: CollectParams = CollectParams(),
                        params: MotionParams = MotionParams()) -> dict[str, MotionOffset]:
    """:func:`motion_offsets`'s matching half, on tracks :func:`collect_tracks` collected."""
    refs = reference_tracks(tracks, half_extents_m=collect.drone_half_extents_m,
                            boxes={"rgb": (collect.rgb_half_extents_m, collect.rgb_box_centre_m)},
                            shapes={"rgb": collect.rgb_shape})
    out: dict[str, MotionOffset] = {}
    for sensor in sensors:
        ref = refs.get(sensor)
        if ref is None:
            continue
        if sensor == "lidar":
            mt, mv = _lidar_track(tracks, ref, collect.lidar_gate_m)
            # Bearing only, as arc length at the median range (m). The range is no clock: the
            # cluster sits on the drone's near side, and how near depends on where the plane cuts
            # the drone, which changes as it climbs or sinks through the plane - its range residual
            # follows the radial velocity like a lag of 20-65 ms (3 recordings of 30 s), while the
            # bearing's stays within 3 ms.
            r0 = float(np.median(np.hypot(ref[1][:, 0], ref[1][:, 1])))
            mv, ref = _polar(mv, r0)[:, :1], (ref[0], _polar(ref[1], r0)[:, :1])
            sensor_params = dataclasses.replace(params, min_samples=max(params.min_samples, collect.lidar_min_scans))
        else:
            mt = np.asarray(tracks.meas_t_ns.get(sensor, []), np.int64)
            mv = np.asarray(tracks.meas.get(sensor, []), np.float64).reshape(-1, 2)
            sensor_params = params
        res = estimate_motion_offset(mt, mv, ref[0], ref[1], params=sensor_params)
        if sensor != "lidar" and res.ok:
            res = refuse_unfollowed(res, follow_fraction(tracks, sensor, mt, mv, offset_ns=res.offset_ns),
                                    params=sensor_params)
        if sensor == "lidar" and not res.ok and len(mt) < sensor_params.min_samples:
            res = dataclasses.replace(res, reason=(
                f"expected at least {sensor_params.min_samples} scans with the drone in the lidar plane, found "
                f"{len(mt)}: too few to time the lidar (give [clock.hokuyo] offset_ms in the config)"))
        out[sensor] = res
    return out


def follow_fraction(tracks: Tracks, camera: str, meas_t_ns: np.ndarray, meas_px: np.ndarray, *,
                    offset_ns: int) -> float:
    """Fraction of a camera's measured box centres inside the drone's VICON box projected into
    that camera at ``stamp - offset_ns`` (nearest VICON sample; outside the truth's span, or the
    drone out of view, counts as outside). 0 when the camera cannot be projected into."""
    if camera not in tracks.K or camera not in tracks.T_rig or tracks.T_world_rig is None or not tracks.truth_t_ns:
        return 0.0
    t = np.asarray(tracks.truth_t_ns, np.int64)
    order = np.argsort(t, kind="stable")
    t, Ts = t[order], np.asarray(tracks.truth_T, np.float64)[order]
    T_cam_world = invert_T(tracks.T_world_rig @ tracks.T_rig[camera])
    hull = truth_hulls(tracks.truth)[camera]
    w, h = tracks.size_px.get(camera, (0, 0))
    want = np.asarray(meas_t_ns, np.int64) - int(offset_ns)
    if len(t) > 1:  # the nearest VICON sample (100 Hz: within 5 ms)
        j = np.clip(np.searchsorted(t, want), 1, len(t) - 1)
        j = j - ((want - t[j - 1]) < (t[j] - want))
    else:
        j = np.zeros(len(want), np.int64)
    boxes = np.full((len(want), 4), np.nan)
    for i, (k, tw) in enumerate(zip(j, want)):
        if t[0] <= tw <= t[-1]:
            box, _ = project_drone_box(tracks.K[camera], tracks.dist.get(camera, np.zeros(0)), T_cam_world @ Ts[k],
                                       hull, (w, h))
            if box is not None:
                boxes[i] = box
    return fraction_inside(np.asarray(meas_px, np.float64).reshape(-1, 2), boxes)


def clock_overrides_from_motion(offsets: Mapping[str, MotionOffset], base: Mapping[str, ClockOverride] | None = None,
                                *, max_precision_ms: float = 5.0) -> dict[str, ClockOverride]:
    """Clock overrides that pin each sensor's offset to its motion estimate (for ``estimate_clock``).

    A configured offset (``base``) wins; an estimate is used only when ``ok`` (never on the search
    bound, nor from a track off the drone) and at least as precise as ``max_precision_ms``. Drift and latency floor are kept.

    :param offsets: :func:`motion_offsets`'s result (keys ``rgb`` / ``thermal`` / ``lidar``).
    :returns: contract sensor name (``iphone`` / ``flir`` / ``hokuyo``) -> override.
    """
    out = dict(base or {})
    for name, m in offsets.items():
        sensor = CLOCK_SENSOR[name]
        cur = out.get(sensor, ClockOverride())
        if cur.offset_ms is not None or not m.ok or m.at_bound or m.precision_ns > max_precision_ms * 1e6:
            continue
        out[sensor] = dataclasses.replace(cur, offset_ms=m.offset_ns / 1e6)
    return out
