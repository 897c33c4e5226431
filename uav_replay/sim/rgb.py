"""The iPhone renderer: hall background once per lighting level, the drone composited per frame
in a region of interest, motion blur over the shutter time, ISO-dependent noise, JPEG.

Background: the hall is ray-cast once per camera into linear radiance maps for "lights on" and
"lights off"; a frame's background is ``gamma(brightness * radiance)`` as uint8, cached per
(lights, brightness quantised to 1/16 stop). Noise comes from a bank of precomputed Gaussian
fields (one per noise level) rolled by a per-frame random offset: two saturating uint8 adds
instead of 6 M fresh samples per frame.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np

from uav_replay.sim.drone import Mesh, Part, blur_px, drone_layer, motion_kernel, phantom_mesh, project_mesh
from uav_replay.sim.hall import Hall, Material, cast
from uav_replay.sim.rig import Camera, Rig, pixel_rays_world
from uav_replay.sim.scenario import RgbParams
from uav_replay.sim.textures import albedo_bgr

GAMMA = 1.0 / 2.2
BANK_PAD_PX = 32
ROTOR_ALPHA = 0.28

PART_ALBEDO_BGR = {
    Part.BODY: (0.86, 0.87, 0.88), Part.ARM: (0.84, 0.85, 0.86), Part.MOTOR: (0.16, 0.16, 0.17),
    Part.ROTOR: (0.55, 0.56, 0.57), Part.GEAR: (0.80, 0.81, 0.82), Part.GIMBAL: (0.10, 0.10, 0.11),
}
DOOR_LIGHT_M = np.array([10.3, 1.6, 1.2])


@dataclass(frozen=True, slots=True)
class Background:
    """Per-camera static scene: linear radiance maps ``(H, W, 3) float32`` and depth ``(H, W) float32`` m
    (distance along the optical axis)."""

    radiance_on: np.ndarray
    radiance_off: np.ndarray
    depth_m: np.ndarray


def _irradiance_on(hall: Hall, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    e = np.full(len(p), 0.32, np.float32)
    for (x, y) in hall.ceiling_lights_m:
        d = np.array([x, y, hall.height_m - 0.02]) - p
        r2 = (d * d).sum(1)
        l = d / np.sqrt(r2)[:, None]
        e += (1.9 * np.clip((n * l).sum(1), 0, None) * np.clip(l[:, 2], 0, None) / np.maximum(r2, 0.3)).astype(np.float32)
    return e


def _irradiance_off(p: np.ndarray, n: np.ndarray) -> np.ndarray:
    d = DOOR_LIGHT_M - p
    r2 = (d * d).sum(1)
    l = d / np.sqrt(r2)[:, None]
    return (0.12 + 4.0 * np.clip((n * l).sum(1), 0, None) / np.maximum(r2, 0.5)).astype(np.float32)


def render_background(hall: Hall, rig: Rig, cam: Camera, *, seed: int = 0) -> Background:
    """Ray-cast the hall for every pixel of ``cam`` (a second or two at 1080p)."""
    origin, dirs = pixel_rays_world(rig, cam)
    h, w = cam.height_px, cam.width_px
    on = np.empty((h * w, 3), np.float32)
    off = np.empty((h * w, 3), np.float32)
    depth = np.empty(h * w, np.float32)
    axis = rig.T_world_cam(cam)[:3, 2]
    rows = max(1, 262144 // w)
    for r0 in range(0, h, rows):
        sl = slice(r0 * w, min(h, r0 + rows) * w)
        hit = cast(hall, origin, dirs[sl])
        alb = albedo_bgr(hall, hit.material, hit.point_m, hit.normal, seed=seed)
        e_on = _irradiance_on(hall, hit.point_m, hit.normal)
        e_off = _irradiance_off(hit.point_m, hit.normal)
        lit = hit.material == Material.CEILING_LIGHT
        door = hit.material == Material.DOORWAY
        on[sl] = alb * e_on[:, None]
        off[sl] = alb * e_off[:, None]
        on[sl][lit] = 2.5
        off[sl][lit] = 0.02
        off[sl][door] = alb[door] * 3.0
        depth[sl] = (hit.t_m * (dirs[sl] @ axis)).astype(np.float32)
    return Background(on.reshape(h, w, 3), off.reshape(h, w, 3), depth.reshape(h, w))


def to_display_u8(linear: np.ndarray) -> np.ndarray:
    """Linear radiance (1 = white) to gamma-encoded uint8."""
    return (255.0 * np.power(np.clip(linear, 0.0, 1.0), GAMMA)).astype(np.uint8)


def drone_face_colours(mesh: Mesh, normals_world: np.ndarray, *, lights_on: bool) -> np.ndarray:
    """``(F, 3) float32`` linear BGR radiance per face at brightness 1."""
    alb = np.array([PART_ALBEDO_BGR[Part(p)] for p in mesh.parts], np.float32)
    nz = normals_world[:, 2]
    if lights_on:
        e = 0.42 + 0.75 * np.clip(nz, 0, None) + 0.25 * np.clip(-normals_world[:, 0], 0, None)
    else:
        to_door = DOOR_LIGHT_M / np.linalg.norm(DOOR_LIGHT_M)
        e = 0.25 + 0.35 * np.clip(normals_world @ to_door, 0, None)
    rotor = mesh.parts == Part.ROTOR
    e = np.where(rotor, 0.6 if lights_on else 0.3, e)
    return (alb * e[:, None]).astype(np.float32)


@dataclass(frozen=True, slots=True)
class RgbFrameInputs:
    """What one RGB frame depends on besides the static scene.

    :param poses: ``(S, 4, 4)`` drone poses ``T_world_phantom`` across the shutter (S >= 1): the
        drone is drawn at the middle one and smeared along the image motion from first to last.
    :param brightness: AE image brightness (1 = nominal).
    :param iso: the frame's ISO (noise level).
    :param lights_on: which radiance map to use.
    """

    poses: np.ndarray
    brightness: float
    iso: float
    lights_on: bool


class RgbRenderer:
    """Renders iPhone frames for a fixed rig. Holds caches (backgrounds, noise banks) only.

    :param params: camera parameters.
    :param seed: seeds the noise banks (output is a pure function of seed and inputs).
    :param background: a precomputed :func:`render_background` for this rig (else ray-cast here).
    """

    def __init__(self, hall: Hall, rig: Rig, params: RgbParams, *, seed: int,
                 background: Background | None = None) -> None:
        self.rig = rig
        self.cam = rig.iphone
        self.params = params
        self.seed = int(seed)
        self.mesh = phantom_mesh()
        self.background = background or render_background(hall, rig, self.cam)
        self.T_cam_world = rig.T_cam_world(self.cam)
        self._bg_cache: dict[tuple[bool, int], np.ndarray] = {}
        self._banks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._rotor = self.mesh.parts == Part.ROTOR
        # Gamma-encoded radiance at brightness 1, unclipped: gamma(b * R) = b ** GAMMA * gamma(R).
        self._gamma_on = (255.0 * np.power(self.background.radiance_on, GAMMA)).astype(np.float32)
        self._gamma_off = (255.0 * np.power(self.background.radiance_off, GAMMA)).astype(np.float32)
        self._unit_noise: np.ndarray | None = None
        self._lock = threading.Lock()  # caches are shared by render threads

    def background_u8(self, brightness: float, lights_on: bool) -> np.ndarray:
        """The hall at ``brightness`` (cached; read-only result)."""
        with self._lock:
            return self._background_u8(brightness, lights_on)

    def _background_u8(self, brightness: float, lights_on: bool) -> np.ndarray:
        q = int(round(np.log2(max(brightness, 1e-6)) * 16))
        key = (bool(lights_on), q)
        img = self._bg_cache.get(key)
        if img is None:
            if len(self._bg_cache) >= 12:
                self._bg_cache.pop(next(iter(self._bg_cache)))
            g = self._gamma_on if lights_on else self._gamma_off
            img = cv2.convertScaleAbs(g, alpha=float(2.0 ** (q / 16)) ** GAMMA)
            self._bg_cache[key] = img
        return img

    def _bank(self, sigma: float) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
        with self._lock:
            return self._bank_locked(sigma)

    def _bank_locked(self, sigma: float) -> tuple[int, tuple[np.ndarray, np.ndarray]]:
        level = int(np.clip(round(np.log2(max(sigma, 0.25)) * 2), -4, 12))
        bank = self._banks.get(level)
        if bank is None:
            if len(self._banks) >= 6:
                self._banks.pop(next(iter(self._banks)))
            if self._unit_noise is None:
                rng = np.random.default_rng([self.seed, 9100])
                h, w = self.cam.height_px + BANK_PAD_PX, self.cam.width_px + BANK_PAD_PX
                self._unit_noise = rng.standard_normal((h, w, 3), np.float32)
            sigma_q = float(2.0 ** (level / 2))
            pos = cv2.convertScaleAbs(cv2.max(self._unit_noise, 0.0), alpha=sigma_q)
            neg = cv2.convertScaleAbs(cv2.min(self._unit_noise, 0.0), alpha=sigma_q)
            bank = (pos, neg)
            self._banks[level] = bank
        return level, bank

    def noise_sigma(self, iso: float) -> float:
        return self.params.read_noise * float(np.sqrt(max(iso, 25.0) / 100.0))

    def render(self, inputs: RgbFrameInputs, rng: np.random.Generator) -> np.ndarray:
        """One ``(H, W, 3) uint8`` BGR frame."""
        img = self.background_u8(inputs.brightness, inputs.lights_on).copy()
        self._composite_drone(img, inputs)
        _, (pos, neg) = self._bank(self.noise_sigma(inputs.iso))
        dy, dx = (int(v) for v in rng.integers(0, BANK_PAD_PX, 2))
        h, w = img.shape[:2]
        cv2.add(img, pos[dy:dy + h, dx:dx + w], dst=img)
        cv2.subtract(img, neg[dy:dy + h, dx:dx + w], dst=img)
        return img

    def encode(self, img: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(self.params.jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return buf.tobytes()

    def _composite_drone(self, img: np.ndarray, inputs: RgbFrameInputs) -> None:
        composite(img, self.mesh, self.cam.K, self.T_cam_world, inputs.poses, self.background.depth_m,
                  lambda p: (255.0 * np.power(np.clip(drone_face_colours(self.mesh, p.normals_world,
                                                                          lights_on=inputs.lights_on)
                                                       * inputs.brightness, 0, 1), GAMMA)).astype(np.float32),
                  rotor_alpha=ROTOR_ALPHA, optical_sigma_px=0.6)


def composite(img: np.ndarray, mesh: Mesh, K: np.ndarray, T_cam_world: np.ndarray, poses: np.ndarray,
              background_depth_m: np.ndarray, face_values, *, rotor_alpha: float, optical_sigma_px: float) -> None:
    """Draw the drone into ``img`` (in place, ``(H, W)`` or ``(H, W, C)``) at the middle of ``poses``,
    smeared along the image motion from the first to the last pose (motion blur), with a slight
    optical blur; hidden where the hall (``background_depth_m``) is nearer.

    :param face_values: ``Projected -> (F, C) float32`` per-face values in ``img``'s units.
    """
    h_img, w_img = img.shape[:2]
    p = project_mesh(mesh, K, T_cam_world, poses[len(poses) // 2])
    kernel = motion_kernel(*blur_px(K, T_cam_world, poses)) if len(poses) > 1 else None
    pad = (kernel.shape[0] // 2 if kernel is not None else 0) + 2
    roi = drone_roi([p], w_img, h_img, pad=pad)
    if roi is None:
        return
    x0, y0, w, h = roi
    front = (background_depth_m[y0:y0 + h, x0:x0 + w] > _drone_depth(p)).astype(np.float32)
    colour, alpha = drone_layer(mesh, p, face_values(p), roi, front, rotor_alpha=rotor_alpha)
    if kernel is not None:
        colour = cv2.filter2D(colour, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    if optical_sigma_px > 0:
        colour = cv2.GaussianBlur(colour, (3, 3), optical_sigma_px)
        alpha = cv2.GaussianBlur(alpha, (3, 3), optical_sigma_px)
    bg = img[y0:y0 + h, x0:x0 + w].astype(np.float32)
    if colour.ndim == 2 or colour.shape[-1] == 1:
        out = bg * (1.0 - alpha) + colour.reshape(alpha.shape)
    else:
        out = bg * (1.0 - alpha)[..., None] + colour
    if img.dtype == np.uint8:
        img[y0:y0 + h, x0:x0 + w] = cv2.convertScaleAbs(out)
    else:
        img[y0:y0 + h, x0:x0 + w] = out


def _drone_depth(p) -> float:
    """Optical depth of the drone's centre (its first vertex ring is around the body centre)."""
    return float(np.mean(p.z_m))


def drone_roi(projs, width_px: int, height_px: int, *, pad: int = 2) -> tuple[int, int, int, int] | None:
    """Pixel ROI ``(x0, y0, w, h)`` covering the projected drone at all poses (+ ``pad`` px),
    clipped to the image; None if off-image."""
    uv = np.concatenate([p.uv_px[p.z_m > 0.03] for p in projs])
    if len(uv) == 0:
        return None
    x0 = max(int(np.floor(uv[:, 0].min())) - pad, 0)
    y0 = max(int(np.floor(uv[:, 1].min())) - pad, 0)
    x1 = min(int(np.ceil(uv[:, 0].max())) + pad + 1, width_px)
    y1 = min(int(np.ceil(uv[:, 1].max())) + pad + 1, height_px)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1 - x0, y1 - y0
