"""The simulated rig as a pure generator of records in log-time order, plus its truth.

``simulate_messages(scenario, seed=, duration_s=, trajectory=)`` returns a :class:`SimRun`:
iterate it for :class:`SimMessage` tuples (role, record, log_time_ns), in non-decreasing
``log_time_ns``; after exhaustion (or at any time: it does not depend on the images)
``run.truth()`` is the ``uav_replay.truth`` JSON. Randomness: every stream's fault plan uses
``default_rng([seed, stream_id])`` and every message ``default_rng([seed, stream_id, index])``,
so the output is a pure function of (scenario, seed, duration, trajectory) whatever order or
process renders it.

:class:`SimScene` renders single frames for any drone pose (training data, tests).
"""

from __future__ import annotations

import heapq
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable, Iterator, NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from uav_replay.errors import UsageError
from uav_replay.geometry import make_T, quat_from_T
from uav_replay.schemas.contract import (
    DEFAULT_STREAMS, FRAME_DRONE, FRAME_FLIR, FRAME_HOKUYO, FRAME_IPHONE, FRAME_RIG, FRAME_WORLD, Role,
)
from uav_replay.schemas.records import (
    CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord, Record, TransformRecord,
    TransformsRecord, TruthBox, TruthBoxesRecord,
)
from uav_replay.sim import lighting
from uav_replay.sim.boxes import truth_box
from uav_replay.sim.drone import Part, drone_dimensions, phantom_mesh
from uav_replay.sim.faults import NS, StreamPlan, capture_times_ns, plan_stream, written_latency_ns
from uav_replay.sim.hall import Hall, default_hall
from uav_replay.sim.lidar import LidarModel
from uav_replay.sim.rgb import RgbFrameInputs, RgbRenderer, render_background
from uav_replay.sim.rig import Rig, build_rig
from uav_replay.sim.scenario import LidarParams, RgbParams, Scenario, ThermalParams, to_dict, validate
from uav_replay.sim.thermal import (
    ThermalFrameInputs, ThermalRenderer, agc_track, render_thermal_background, warm_parts,
)
from uav_replay.sim.trajectory import Trajectory, default_trajectory

TRUTH_VERSION = 1
THERMAL_INTEGRATION_S = 0.008
_POSE_BLOCK = 256
_LOOKAHEAD = 24  # messages buffered ahead so that image jobs overlap
RGB_PARTS = tuple(Part)

STREAM_IDS: dict[Role, int] = {
    Role.TF_STATIC: 0, Role.RGB_INFO: 1, Role.THERMAL_INFO: 2, Role.VICON_RIG: 3, Role.VICON_DRONE: 4,
    Role.LIDAR: 5, Role.RGB_EXPOSURE: 6, Role.RGB_IMAGE: 7, Role.TRUTH_RGB_BOXES: 8, Role.THERMAL_IMAGE: 9,
    Role.TRUTH_THERMAL_BOXES: 10,
}
_SPECS = {s.role: s for s in DEFAULT_STREAMS}


def _quat_of(T: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(T[:3, :3]).as_quat()


def _small_quat(rotvec: np.ndarray) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` of a small rotation vector (rad), exact to second order."""
    h = 0.5 * rotvec
    return np.array([h[0], h[1], h[2], 1.0 - 0.5 * float(h @ h)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``[x, y, z, w]`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


class SimMessage(NamedTuple):
    """One simulated message: write ``record`` on ``role``'s topic at ``log_time_ns``."""

    role: Role
    record: Record
    log_time_ns: int


@lru_cache(maxsize=2)
def _static_scene(hall: Hall, rgb: RgbParams, thermal: ThermalParams, lidar: LidarParams):
    """Memo of a pure function: the ray-cast backgrounds take seconds and depend only on these."""
    rig = build_rig(rgb_size_px=(rgb.width_px, rgb.height_px), rgb_hfov_deg=rgb.hfov_deg,
                    thermal_size_px=(thermal.width_px, thermal.height_px), thermal_hfov_deg=thermal.hfov_deg)
    return (rig, render_background(hall, rig, rig.iphone), render_thermal_background(hall, rig, rig.flir, thermal),
            LidarModel(hall, rig, lidar))


class SimScene:
    """The static scene, rig and renderers of a scenario; renders single frames for any pose.

    :param seed: seeds noise banks (frame noise itself comes from the ``rng`` passed per call).
    """

    def __init__(self, scenario: Scenario, *, seed: int = 0) -> None:
        self.scenario = scenario
        self.hall = default_hall()
        sc = scenario
        rig, rgb_bg, thermal_bg, self.lidar = _static_scene(self.hall, sc.rgb, sc.thermal, sc.lidar)
        self.rig: Rig = rig
        self.rgb = RgbRenderer(self.hall, rig, sc.rgb, seed=seed, background=rgb_bg)
        self.thermal = ThermalRenderer(self.hall, rig, sc.thermal, seed=seed, background=thermal_bg)
        self.mesh = phantom_mesh()
        self.warm = warm_parts(sc.thermal)

    def render_rgb(self, T_world_phantom: np.ndarray, *, rng: np.random.Generator, iso: float = 100.0,
                   brightness: float = 1.0, lights_on: bool = True) -> np.ndarray:
        """``(1080, 1920, 3) uint8`` BGR frame with the drone at one pose (or ``(S, 4, 4)`` poses blurred)."""
        poses = np.asarray(T_world_phantom, np.float64).reshape(-1, 4, 4)
        return self.rgb.render(RgbFrameInputs(poses, brightness, iso, lights_on), rng)

    def render_thermal(self, T_world_phantom: np.ndarray, *, rng: np.random.Generator,
                       agc_range_c: tuple[float, float] | None = None) -> np.ndarray:
        """``(512, 640) uint8`` mono8 thermal frame; ``agc_range_c`` None = the AGC's choice for this pose."""
        poses = np.asarray(T_world_phantom, np.float64).reshape(-1, 4, 4)
        if agc_range_c is None:
            agc_range_c = tuple(agc_track(self.thermal, poses[:1], np.zeros(1))[0])
        return self.thermal.render(ThermalFrameInputs(poses, agc_range_c), rng)

    def rgb_box(self, T_world_phantom: np.ndarray) -> TruthBox:
        cam = self.rig.iphone
        return truth_box(self.mesh, RGB_PARTS, cam.K, (cam.width_px, cam.height_px), self.rgb.T_cam_world,
                         T_world_phantom, self.rgb.background.depth_m)

    def thermal_box(self, T_world_phantom: np.ndarray) -> TruthBox:
        cam = self.rig.flir
        return truth_box(self.mesh, self.warm, cam.K, (cam.width_px, cam.height_px), self.thermal.T_cam_world,
                         T_world_phantom, self.thermal.background.depth_m)


class SimRun:
    """One simulated recording. Iterate for messages; :meth:`truth` for the metadata."""

    def __init__(self, scenario: Scenario, *, seed: int, duration_s: float | None, trajectory: Trajectory | None,
                 workers: int = 2) -> None:
        duration = scenario.duration_s if duration_s is None else float(duration_s)
        if not np.isfinite(duration) or duration <= 0:
            raise UsageError(f"duration: expected > 0 s, found {duration_s}")
        validate(scenario)
        self.scenario = scenario
        self.seed = int(seed)
        self.workers = int(workers)
        self.duration_s = duration
        self.t0_ns = int(scenario.t0_ns)
        self.trajectory = trajectory or default_trajectory(seed=self.seed, jitter_m=scenario.trajectory.keyframe_jitter_m,
                                                           speed_scale=scenario.trajectory.speed_scale)
        self.scene = SimScene(scenario, seed=self.seed)
        self._plans = self._make_plans()
        rgb_t = self._capture_s(scenario.rgb.rate_hz)
        self.exposure = lighting.auto_exposure(rgb_t, scenario.lighting, duration)
        self._rgb_times_s = rgb_t
        th_t = self._capture_s(scenario.thermal.rate_hz)
        self._agc = agc_track(self.scene.thermal, self.trajectory.poses(th_t), th_t) if len(th_t) else np.zeros((0, 2))
        self._dup_cache: dict[int, tuple[int, Record]] = {}
        self._pose_blocks: dict[tuple[float, int], np.ndarray] = {}

    # --- planning -------------------------------------------------------------------------
    def _capture_s(self, rate_hz: float) -> np.ndarray:
        return (capture_times_ns(rate_hz, self.duration_s, self.t0_ns) - self.t0_ns) / NS

    def _make_plans(self) -> dict[Role, StreamPlan]:
        sc, d, t0 = self.scenario, self.duration_s, self.t0_ns

        def plan(role: Role, sensor: str, rate: float, **kw: Any) -> StreamPlan:
            rng = np.random.default_rng([self.seed, STREAM_IDS[role]])
            return plan_stream(clock=sc.clock.of(sensor), rate_hz=rate, duration_s=d, t0_ns=t0, rng=rng, **kw)

        plans = {
            Role.RGB_INFO: plan(Role.RGB_INFO, "iphone", 1.0, faults=False),
            Role.THERMAL_INFO: plan(Role.THERMAL_INFO, "flir", 1.0, faults=False),
            Role.VICON_RIG: plan(Role.VICON_RIG, "vicon", sc.vicon.rate_hz),
            Role.VICON_DRONE: plan(Role.VICON_DRONE, "vicon", sc.vicon.rate_hz),
            Role.LIDAR: plan(Role.LIDAR, "hokuyo", sc.lidar.rate_hz),
            Role.RGB_EXPOSURE: plan(Role.RGB_EXPOSURE, "iphone", sc.rgb.rate_hz),
            Role.RGB_IMAGE: plan(Role.RGB_IMAGE, "iphone", sc.rgb.rate_hz),
            Role.THERMAL_IMAGE: plan(Role.THERMAL_IMAGE, "flir", sc.thermal.rate_hz),
        }
        idx, lat = written_latency_ns(plans[Role.RGB_IMAGE])
        plans[Role.TRUTH_RGB_BOXES] = plan(Role.TRUTH_RGB_BOXES, "iphone", sc.rgb.rate_hz, only_indices=idx, latency_ns=lat)
        idx, lat = written_latency_ns(plans[Role.THERMAL_IMAGE])
        plans[Role.TRUTH_THERMAL_BOXES] = plan(Role.TRUTH_THERMAL_BOXES, "flir", sc.thermal.rate_hz,
                                               only_indices=idx, latency_ns=lat)
        return plans

    # --- messages -------------------------------------------------------------------------
    def __iter__(self) -> Iterator[SimMessage]:
        yield SimMessage(Role.TF_STATIC, self._tf_static(), self.t0_ns)

        def keys(role: Role) -> Iterator[tuple[int, int, int]]:
            sid = STREAM_IDS[role]
            for k, log in enumerate(self._plans[role].log_ns.tolist()):
                yield (log, sid, k)

        roles = sorted(self._plans, key=lambda r: STREAM_IDS[r])
        by_sid = {STREAM_IDS[r]: r for r in roles}
        merged = heapq.merge(*(keys(r) for r in roles))
        if self.workers <= 1:
            for log, sid, k in merged:
                role = by_sid[sid]
                yield SimMessage(role, self._record(role, k), int(log))
            return
        # Images are rendered and encoded ahead in worker threads (OpenCV and large numpy
        # operations release the GIL); everything else, and every input, is computed here, so
        # the bytes are the same as with one thread.
        pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="sim-render")
        ahead: deque[tuple[int, int, int]] = deque()
        jobs: dict[tuple[int, int], list] = {}   # (stream id, frame index) -> [future, deliveries left]
        try:
            for item in merged:
                ahead.append(item)
                self._submit(pool, jobs, by_sid[item[1]], item[2])
                if len(ahead) > _LOOKAHEAD:
                    yield self._emit(ahead.popleft(), by_sid, jobs)
            while ahead:
                yield self._emit(ahead.popleft(), by_sid, jobs)
        finally:
            for f, _ in jobs.values():
                f.cancel()
            pool.shutdown(wait=True, cancel_futures=True)

    def _submit(self, pool: ThreadPoolExecutor, jobs: dict, role: Role, k: int) -> None:
        if role not in (Role.RGB_IMAGE, Role.THERMAL_IMAGE):
            return
        key = (STREAM_IDS[role], int(self._plans[role].index[k]))
        if key in jobs:
            jobs[key][1] += 1   # a duplicate delivery of a frame already being rendered
        else:
            jobs[key] = [pool.submit(self._image_job(role, k)), 1]

    def _emit(self, item: tuple[int, int, int], by_sid: dict, jobs: dict) -> SimMessage:
        log, sid, k = item
        role = by_sid[sid]
        if role in (Role.RGB_IMAGE, Role.THERMAL_IMAGE):
            key = (sid, int(self._plans[role].index[k]))
            job = jobs[key]
            rec = job[0].result()
            job[1] -= 1
            if job[1] == 0:
                del jobs[key]
            return SimMessage(role, rec, int(log))
        return SimMessage(role, self._record(role, k), int(log))

    def _image_job(self, role: Role, k: int) -> Callable[[], Record]:
        """Inputs of image ``k`` computed now; the returned call renders and encodes it."""
        plan = self._plans[role]
        i = int(plan.index[k])
        stamp = int(plan.stamp_ns[k])
        t_s = (int(plan.capture_ns[k]) - self.t0_ns) / NS
        rng = np.random.default_rng([self.seed, STREAM_IDS[role], i])
        scene, sc = self.scene, self.scenario
        if role == Role.RGB_IMAGE:
            e = self.exposure
            poses = self._shutter_poses(t_s, float(e.exposure_time_s[i]), scene.rig.iphone, scene.rgb.T_cam_world,
                                        self._pose(sc.rgb.rate_hz, i))
            inputs = RgbFrameInputs(poses, float(e.brightness[i]), float(e.iso[i]), bool(e.lights_on[i]))
            return lambda: CompressedImageRecord(stamp, FRAME_IPHONE, "jpeg",
                                                 scene.rgb.encode(scene.rgb.render(inputs, rng)))
        poses = self._shutter_poses(t_s, THERMAL_INTEGRATION_S, scene.rig.flir, scene.thermal.T_cam_world,
                                    self._pose(sc.thermal.rate_hz, i))
        th_inputs = ThermalFrameInputs(poses, tuple(self._agc[i]))
        return lambda: RawImageRecord.from_array(stamp, FRAME_FLIR, scene.thermal.render(th_inputs, rng))

    def _record(self, role: Role, k: int) -> Record:
        plan = self._plans[role]
        i = int(plan.index[k])
        sid = STREAM_IDS[role]
        cached = self._dup_cache.get(sid)
        if cached is not None and cached[0] == i:
            return cached[1]
        stamp = int(plan.stamp_ns[k])
        t_s = (int(plan.capture_ns[k]) - self.t0_ns) / NS
        rng = np.random.default_rng([self.seed, sid, i])
        rec = self._build(role, i, stamp, t_s, rng, k)
        self._dup_cache[sid] = (i, rec)
        return rec

    def _build(self, role: Role, i: int, stamp: int, t_s: float, rng: np.random.Generator, k: int) -> Record:
        scene, sc = self.scene, self.scenario
        if role in (Role.RGB_IMAGE, Role.THERMAL_IMAGE):
            return self._image_job(role, k)()
        if role == Role.RGB_EXPOSURE:
            return ExposureRecord(stamp, FRAME_IPHONE, float(self.exposure.iso[i]), float(self.exposure.exposure_time_s[i]))
        if role == Role.TRUTH_RGB_BOXES:
            return TruthBoxesRecord(stamp, FRAME_IPHONE, (scene.rgb_box(self._pose(sc.rgb.rate_hz, i)),))
        if role == Role.TRUTH_THERMAL_BOXES:
            return TruthBoxesRecord(stamp, FRAME_FLIR, (scene.thermal_box(self._pose(sc.thermal.rate_hz, i)),))
        if role == Role.LIDAR:
            return scene.lidar.scan(self._pose(sc.lidar.rate_hz, i), rng, stamp_ns=stamp, frame_id=FRAME_HOKUYO)
        if role == Role.VICON_DRONE:
            return self._vicon(self._pose(sc.vicon.rate_hz, i), stamp, FRAME_DRONE, rng)
        if role == Role.VICON_RIG:
            return self._vicon(scene.rig.T_world_rig, stamp, FRAME_RIG, rng)
        if role in (Role.RGB_INFO, Role.THERMAL_INFO):
            cam = scene.rig.iphone if role == Role.RGB_INFO else scene.rig.flir
            return CameraInfoRecord(stamp, cam.frame_id, cam.width_px, cam.height_px, cam.K.copy(), np.zeros(5))
        raise ValueError(f"no builder for {role}")

    def _shutter_poses(self, t_s: float, exposure_s: float, cam: Any, T_cam_world: np.ndarray,
                       centre: np.ndarray) -> np.ndarray:
        """Drone poses across the shutter ``[t - e/2, t + e/2]``: 1 when still or blur is off, else 3
        (start, middle, end: the renderer smears the middle one along the image motion)."""
        if not self.scenario.rgb.motion_blur or exposure_s <= 0:
            return centre[None]
        v = self.trajectory.velocity(t_s)
        p_cam = T_cam_world[:3, :3] @ centre[:3, 3] + T_cam_world[:3, 3]
        if p_cam[2] < 0.1:
            return centre[None]
        v_cam = T_cam_world[:3, :3] @ v
        lateral = np.linalg.norm(v_cam[:2]) * exposure_s
        blur_px = cam.K[0, 0] * lateral / p_cam[2] + cam.K[0, 0] * abs(v_cam[2]) * exposure_s * 0.3 / p_cam[2]
        if blur_px < 1.0:
            return centre[None]
        ends = self.trajectory.poses(np.array([t_s - exposure_s / 2, t_s + exposure_s / 2]))
        return np.stack([ends[0], centre, ends[1]])

    def _pose(self, rate_hz: float, i: int) -> np.ndarray:
        """True ``T_world_phantom`` at capture ``i`` of a ``rate_hz`` stream (vectorised in blocks)."""
        block = i // _POSE_BLOCK
        key = (rate_hz, block)
        poses = self._pose_blocks.get(key)
        if poses is None:
            if len(self._pose_blocks) >= 24:
                self._pose_blocks.pop(next(iter(self._pose_blocks)))
            n = int(np.ceil(self.duration_s * rate_hz - 1e-9))
            idx = np.arange(block * _POSE_BLOCK, min(n, (block + 1) * _POSE_BLOCK))
            t_s = (self.t0_ns + np.round(idx * (NS / rate_hz)).astype(np.int64) - self.t0_ns) / NS
            poses = self.trajectory.poses(t_s)
            self._pose_blocks[key] = poses
        return poses[i - block * _POSE_BLOCK]

    def _vicon(self, T: np.ndarray, stamp: int, child: str, rng: np.random.Generator) -> TransformRecord:
        v = self.scenario.vicon
        noise = rng.normal(0.0, 1.0, 6)
        t = T[:3, 3] + noise[:3] * v.noise_m
        q = _quat_mul(_small_quat(noise[3:] * v.noise_rad), _quat_of(T))
        return TransformRecord(stamp, FRAME_WORLD, child, t, q / np.linalg.norm(q))

    def _tf_static(self) -> TransformsRecord:
        rig = self.scene.rig
        out = []
        for child, T in ((FRAME_IPHONE, rig.iphone.T_rig_cam), (FRAME_FLIR, rig.flir.T_rig_cam),
                         (FRAME_HOKUYO, rig.T_rig_hokuyo)):
            out.append(TransformRecord(self.t0_ns, FRAME_RIG, child, T[:3, 3].copy(), quat_from_T(T)))
        return TransformsRecord(tuple(out))

    # --- truth ----------------------------------------------------------------------------
    def truth(self) -> dict[str, Any]:
        """The ``uav_replay.truth`` JSON (see the sim brief); independent of rendering."""
        sc = self.scenario
        streams: dict[str, Any] = {}
        for role, plan in self._plans.items():
            spec = _SPECS[role]
            entry = {"role": role.value, "sensor": spec.sensor, "topic": spec.topic,
                     "nominal_hz": self._rate(role)}
            entry.update(plan.truth)
            streams[spec.topic] = entry
        tf = _SPECS[Role.TF_STATIC]
        streams[tf.topic] = {"role": tf.role.value, "sensor": tf.sensor, "topic": tf.topic, "nominal_hz": 0.0,
                             "offset_ms": 0.0, "drift_ppm": 0.0,
                             "latency_ms": {"floor": 0.0, "mean": 0.0, "std": 0.0}, "expected": 1, "written": 1,
                             "gap_lost": 0, "dropped_stamps_ns": [], "duplicated_stamps_ns": [],
                             "reordered_stamps_ns": [], "gaps": [], "clock_jumps": []}
        sensors = {}
        for name in ("iphone", "flir", "hokuyo", "vicon"):
            c = sc.clock.of(name)
            sensors[name] = {"offset_ms": c.offset_ms, "drift_ppm": c.drift_ppm, "latency_floor_ms": c.latency_floor_ms,
                             "latency_jitter_ms": c.latency_jitter_ms}
        iso_high = self.exposure.iso >= sc.lighting.iso_threshold
        rig = self.scene.rig
        return {
            "version": TRUTH_VERSION, "scenario": sc.name, "seed": self.seed, "duration_s": self.duration_s,
            "t0_ns": self.t0_ns, "sensors": sensors, "streams": streams,
            "lighting": {"dark_segments_s": [list(s) for s in lighting.dark_segments_s(sc.lighting, self.duration_s)],
                         "iso_threshold": sc.lighting.iso_threshold, "ae_settle_s": sc.lighting.ae_settle_s,
                         "iso_high_segments_s": [list(s) for s in lighting.segments_where(self._rgb_times_s, iso_high)]},
            "drone": drone_dimensions(),
            "lidar_plane_z_m": rig.lidar_plane_z_m,
            "rig": {"T_world_rig_translation_m": [float(v) for v in rig.T_world_rig[:3, 3]],
                    "T_world_rig_rotation_xyzw": [float(v) for v in quat_from_T(rig.T_world_rig)]},
            "thermal": {"agc": sc.thermal.agc, "warm_parts": [p.name.lower() for p in self.scene.warm]},
            "trajectory": {"source": self.trajectory.source},
            "config": to_dict(sc),
        }

    def _rate(self, role: Role) -> float:
        sc = self.scenario
        return {Role.RGB_IMAGE: sc.rgb.rate_hz, Role.RGB_EXPOSURE: sc.rgb.rate_hz, Role.TRUTH_RGB_BOXES: sc.rgb.rate_hz,
                Role.THERMAL_IMAGE: sc.thermal.rate_hz, Role.TRUTH_THERMAL_BOXES: sc.thermal.rate_hz,
                Role.LIDAR: sc.lidar.rate_hz, Role.VICON_DRONE: sc.vicon.rate_hz, Role.VICON_RIG: sc.vicon.rate_hz,
                Role.RGB_INFO: 1.0, Role.THERMAL_INFO: 1.0}[role]

    @property
    def message_count(self) -> int:
        return 1 + sum(len(p.index) for p in self._plans.values())


def simulate_messages(scenario: Scenario, *, seed: int = 0, duration_s: float | None = None,
                      trajectory: Trajectory | None = None, workers: int = 2) -> SimRun:
    """The simulated recording: iterate for :class:`SimMessage` in log-time order; ``.truth()``.

    :param duration_s: seconds of recording; None = ``scenario.duration_s``.
    :param trajectory: a flight (e.g. from a TUM/EuRoC file); None = the seed's default flight.
    :param workers: threads rendering images ahead (<= 1: inline); the output bytes do not depend on it.
    :raises UsageError: non-positive duration or invalid scenario values.
    """
    return SimRun(scenario, seed=seed, duration_s=duration_s, trajectory=trajectory, workers=workers)
