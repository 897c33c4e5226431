"""The FLIR Vue Pro 640 renderer: a temperature image (deg C) -> AGC -> mono8, with noise.

The hall's temperature map (stratified air, cool floor, warm light panels, VICON cameras, the
tripod lamp) is ray-cast once; per frame the drone is composited in an ROI with per-part
temperatures (motors hot, body warm, landing gear near ambient), motion-blurred like the RGB
camera. The AGC maps ``[low, high]`` to 0..255 (then a fixed tone curve, gamma 0.6); with ``agc`` on, ``high`` follows the hottest
object in view (the drone's motors push it up, so the background darkens when they enter),
smoothed with ``agc_tau_s``. Noise: a rolled Gaussian bank plus a fixed column pattern.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uav_replay.sim.drone import Mesh, Part, phantom_mesh, project_mesh
from uav_replay.sim.hall import Hall, cast
from uav_replay.sim.rig import Camera, Rig, pixel_rays_world
from uav_replay.sim.scenario import ThermalParams
from uav_replay.sim.textures import temperature_c

BANK_PAD_PX = 16
ROTOR_ALPHA = 0.2
WARM_MARGIN_C = 3.0
# AGC tone curve: lifts the (cool) background like the camera's plateau equalisation does.
_TONE_LUT = np.round(255.0 * (np.arange(256) / 255.0) ** 0.6).astype(np.uint8)


@dataclass(frozen=True, slots=True)
class ThermalBackground:
    """``temperature_c (H, W) float32`` and ``depth_m (H, W) float32`` (along the optical axis)."""

    temperature_c: np.ndarray
    depth_m: np.ndarray


def render_thermal_background(hall: Hall, rig: Rig, cam: Camera, params: ThermalParams) -> ThermalBackground:
    origin, dirs = pixel_rays_world(rig, cam)
    hit = cast(hall, origin, dirs)
    t = temperature_c(hall, hit.material, hit.point_m, hit.normal, ambient_c=params.ambient_c, lamp_c=params.lamp_c)
    axis = rig.T_world_cam(cam)[:3, 2]
    h, w = cam.height_px, cam.width_px
    temp = t.reshape(h, w)
    # The lens sees a slight optical blur and vignetting-like radial warming (narcissus).
    temp = cv2.GaussianBlur(temp, (0, 0), 0.8)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    temp = temp + 0.6 * r2
    return ThermalBackground(temp.astype(np.float32), (hit.t_m * (dirs @ axis)).astype(np.float32).reshape(h, w))


def part_temperatures(mesh: Mesh, params: ThermalParams) -> np.ndarray:
    """``(F, 1) float32`` surface temperature per face (deg C)."""
    table = {Part.BODY: params.body_c, Part.ARM: params.arm_c, Part.MOTOR: params.motor_c,
             Part.ROTOR: params.rotor_c, Part.GEAR: params.gear_c, Part.GIMBAL: params.body_c - 3.0}
    t = np.array([table[Part(p)] for p in mesh.parts], np.float32)
    # Body: the battery bay underneath and the top vent run warmer.
    body = mesh.parts == Part.BODY
    t = np.where(body, t + 2.0 * np.abs(mesh.normals[:, 2]), t)
    return t[:, None].astype(np.float32)


def warm_parts(params: ThermalParams) -> tuple[Part, ...]:
    """Parts that stand out above ambient by more than :data:`WARM_MARGIN_C` (the thermal truth box)."""
    table = {Part.BODY: params.body_c, Part.ARM: params.arm_c, Part.MOTOR: params.motor_c,
             Part.ROTOR: params.rotor_c, Part.GEAR: params.gear_c, Part.GIMBAL: params.body_c - 3.0}
    return tuple(p for p, t in table.items() if t > params.ambient_c + WARM_MARGIN_C)


@dataclass(frozen=True, slots=True)
class ThermalFrameInputs:
    """:param poses: ``(S, 4, 4)`` drone poses over the integration time; :param agc_range_c: ``(low, high)``."""

    poses: np.ndarray
    agc_range_c: tuple[float, float]


class ThermalRenderer:
    """Renders FLIR frames for a fixed rig (caches: background, noise bank, column pattern)."""

    def __init__(self, hall: Hall, rig: Rig, params: ThermalParams, *, seed: int,
                 background: ThermalBackground | None = None) -> None:
        self.cam = rig.flir
        self.params = params
        self.mesh = phantom_mesh()
        self.background = background or render_thermal_background(hall, rig, self.cam, params)
        self.T_cam_world = rig.T_cam_world(self.cam)
        self.face_t = part_temperatures(self.mesh, params)
        self._rotor = self.mesh.parts == Part.ROTOR
        h, w = self.cam.height_px, self.cam.width_px
        rng = np.random.default_rng([int(seed), 9200])
        self._bank = rng.standard_normal((h + BANK_PAD_PX, w + BANK_PAD_PX)).astype(np.float32) * params.noise_c
        self._columns = (rng.standard_normal(w).astype(np.float32) * params.noise_c * 0.6)[None, :]
        lo, hi = np.percentile(self.background.temperature_c[::4, ::4], [0.5, 99.8])
        self.background_range_c = (float(lo), float(hi))

    def temperature_frame(self, poses: np.ndarray) -> np.ndarray:
        """``(H, W) float32`` deg C without noise: hall plus the (motion-blurred) drone."""
        from uav_replay.sim.rgb import composite

        temp = self.background.temperature_c.copy()
        composite(temp, self.mesh, self.cam.K, self.T_cam_world, poses, self.background.depth_m,
                  lambda p: self.face_t, rotor_alpha=ROTOR_ALPHA, optical_sigma_px=0.7)
        return temp

    def render(self, inputs: ThermalFrameInputs, rng: np.random.Generator) -> np.ndarray:
        """One ``(H, W) uint8`` mono8 frame."""
        temp = self.temperature_frame(inputs.poses)
        h, w = temp.shape
        dy, dx = (int(v) for v in rng.integers(0, BANK_PAD_PX, 2))
        temp += self._bank[dy:dy + h, dx:dx + w]
        temp += self._columns
        lo, hi = inputs.agc_range_c
        scale = 255.0 / max(hi - lo, 0.5)
        return cv2.LUT(cv2.convertScaleAbs(temp - np.float32(lo), alpha=scale), _TONE_LUT)

    def hottest_in_view_c(self, T_world_phantom: np.ndarray) -> float:
        """Hottest temperature in view: the background's, or the motors' when they cover a few px."""
        p = project_mesh(self.mesh, self.cam.K, self.T_cam_world, T_world_phantom)
        motors = self.mesh.part_vertices((Part.MOTOR,))
        uv, z = p.uv_px[motors], p.z_m[motors]
        inside = (z > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < self.cam.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < self.cam.height_px)
        size_px = 0.036 * self.cam.K[0, 0] / np.maximum(z, 0.1)
        hot = inside.mean() > 0.25 and float(np.median(size_px)) > 1.5
        return max(self.background_range_c[1], self.params.motor_c if hot else -1e9)


def agc_track(renderer: ThermalRenderer, poses: np.ndarray, frame_times_s: np.ndarray) -> np.ndarray:
    """``(N, 2)`` AGC ``(low, high)`` deg C per frame, following the hottest object in view."""
    p = renderer.params
    if not p.agc:
        return np.tile(np.asarray(p.fixed_range_c, np.float64), (len(frame_times_s), 1))
    lo = renderer.background_range_c[0] - 0.5
    out = np.empty((len(frame_times_s), 2))
    tau = max(p.agc_tau_s, 1e-6)
    state = None
    prev = frame_times_s[0] if len(frame_times_s) else 0.0
    for i, T in enumerate(poses):
        target = renderer.hottest_in_view_c(T) + 1.0
        if state is None:
            state = target
        state += (1 - np.exp(-(frame_times_s[i] - prev) / tau)) * (target - state)
        prev = frame_times_s[i]
        out[i] = (lo, state)
    return out
