"""Procedural textures: hashed lattice value noise and per-material albedo / temperature maps.

Pure functions of world coordinates, so the same wall looks the same from both cameras.
"""

from __future__ import annotations

import numpy as np

from uav_replay.sim.hall import Hall, Material

_TABLE_SIZE = 256


def _table(seed: int) -> np.ndarray:
    return np.random.default_rng([int(seed), 4242]).random((_TABLE_SIZE, _TABLE_SIZE)).astype(np.float32)


def value_noise(u: np.ndarray, v: np.ndarray, *, scale_m: float, seed: int) -> np.ndarray:
    """Smooth noise in [0, 1] over surface coordinates ``u, v`` (m) with feature size ``scale_m``."""
    tab = _table(seed)
    x = np.asarray(u, np.float64) / scale_m
    y = np.asarray(v, np.float64) / scale_m
    xi, yi = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - xi).astype(np.float32), (y - yi).astype(np.float32)
    fx = fx * fx * (3 - 2 * fx)
    fy = fy * fy * (3 - 2 * fy)
    m = _TABLE_SIZE - 1
    a = tab[xi & m, yi & m]
    b = tab[(xi + 1) & m, yi & m]
    c = tab[xi & m, (yi + 1) & m]
    d = tab[(xi + 1) & m, (yi + 1) & m]
    return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy


def fractal_noise(u: np.ndarray, v: np.ndarray, *, scale_m: float, seed: int, octaves: int = 3) -> np.ndarray:
    """Sum of ``octaves`` value-noise layers, roughly in [0, 1]."""
    out = np.zeros(np.shape(u), np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        out += amp * value_noise(u, v, scale_m=scale_m / 2 ** k, seed=seed + 17 * k)
        total += amp
        amp *= 0.5
    return out / total


def surface_uv(hall: Hall, material: np.ndarray, point_m: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-D texture coordinates (m) of hit points: floor/ceiling use (x, y), walls (along, z)."""
    x, y, z = point_m[:, 0], point_m[:, 1], point_m[:, 2]
    horizontal = np.abs(normal[:, 2]) > 0.7
    along_x = np.abs(normal[:, 0]) < np.abs(normal[:, 1])
    u = np.where(horizontal, x, np.where(along_x, x, y))
    v = np.where(horizontal, y, z)
    return u, v


# BGR albedo per material (0..1).
ALBEDO_BGR = {
    Material.FLOOR: (0.40, 0.42, 0.44),
    Material.CEILING: (0.80, 0.80, 0.80),
    Material.WALL: (0.70, 0.73, 0.75),
    Material.DOORWAY: (0.10, 0.11, 0.12),
    Material.PILLAR: (0.52, 0.53, 0.54),
    Material.TRIPOD: (0.06, 0.06, 0.06),
    Material.LAMP: (0.20, 0.20, 0.22),
    Material.TABLE: (0.22, 0.36, 0.52),
    Material.CASE: (0.08, 0.32, 0.85),
    Material.VICON_CAM: (0.07, 0.07, 0.08),
    Material.CEILING_LIGHT: (1.0, 1.0, 1.0),
    Material.NONE: (0.0, 0.0, 0.0),
}


def albedo_bgr(hall: Hall, material: np.ndarray, point_m: np.ndarray, normal: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """``(N, 3) float32`` textured albedo of hit points."""
    n = len(material)
    out = np.zeros((n, 3), np.float32)
    for mat, rgb in ALBEDO_BGR.items():
        out[material == mat] = rgb
    u, v = surface_uv(hall, material, point_m, normal)
    grain = fractal_noise(u, v, scale_m=0.08, seed=seed + 1)
    mottle = fractal_noise(u, v, scale_m=0.9, seed=seed + 2)
    shade = np.ones(n, np.float32)
    # Floor: 0.5 m vinyl tiles, each a slightly different shade, dark grout, fine grain.
    m = material == Material.FLOOR
    tu, tv = np.floor(u[m] / 0.5).astype(np.int64), np.floor(v[m] / 0.5).astype(np.int64)
    tile = _table(seed + 3)[tu & 255, tv & 255]
    grout = (np.minimum(np.mod(u[m], 0.5), np.mod(v[m], 0.5)) < 0.008)
    shade[m] = (0.85 + 0.3 * tile) * (0.88 + 0.24 * grain[m]) * np.where(grout, 0.45, 1.0)
    # Walls: painted panels 1.2 m wide with seams, mottling, dark skirting, a blue stripe.
    m = material == Material.WALL
    seam = np.mod(u[m], 1.2) < 0.012
    shade[m] = (0.9 + 0.14 * mottle[m]) * (0.95 + 0.1 * grain[m]) * np.where(seam, 0.6, 1.0)
    skirting = m & (v < 0.12)
    out[skirting] = (0.18, 0.18, 0.2)
    stripe = m & (v > 1.75) & (v < 1.9)
    out[stripe] = (0.55, 0.30, 0.12)
    # Ceiling tiles 0.6 m.
    m = material == Material.CEILING
    grid = np.minimum(np.mod(u[m], 0.6), np.mod(v[m], 0.6)) < 0.015
    shade[m] = (0.95 + 0.1 * grain[m]) * np.where(grid, 0.7, 1.0)
    # Concrete pillar, wood table (grain along x), case with ribs.
    m = material == Material.PILLAR
    shade[m] = 0.75 + 0.5 * fractal_noise(point_m[m, 2], np.arctan2(point_m[m, 1] - 2.0, point_m[m, 0] - 6.0) * 0.2,
                                          scale_m=0.05, seed=seed + 4)
    m = material == Material.TABLE
    shade[m] = 0.8 + 0.4 * value_noise(point_m[m, 0] * 0.3, point_m[m, 1] * 8.0 + point_m[m, 2] * 8.0,
                                       scale_m=0.05, seed=seed + 5)
    m = material == Material.CASE
    shade[m] = np.where(np.mod(point_m[m, 2], 0.12) < 0.02, 0.75, 1.0)
    m = material == Material.DOORWAY
    shade[m] = 0.8 + 0.4 * mottle[m]
    return out * shade[:, None]


def temperature_c(hall: Hall, material: np.ndarray, point_m: np.ndarray, normal: np.ndarray, *, ambient_c: float,
                  lamp_c: float, seed: int = 0) -> np.ndarray:
    """``(N,) float32`` surface temperature (deg C): stratified air (warmer up high), cooler floor,
    warm light panels, VICON cameras and lamp, a cooler corridor behind the doorway."""
    z = point_m[:, 2]
    u, v = surface_uv(hall, material, point_m, normal)
    mottle = fractal_noise(u, v, scale_m=1.2, seed=seed + 11)
    t = ambient_c - 0.6 + 0.45 * z + 0.8 * (mottle - 0.5)
    t = np.where(material == Material.FLOOR, ambient_c - 1.5 + 0.6 * (mottle - 0.5)
                 - 0.05 * np.abs(point_m[:, 1]), t)
    t = np.where(material == Material.CEILING, ambient_c + 1.8 + 0.6 * (mottle - 0.5), t)
    t = np.where(material == Material.CEILING_LIGHT, ambient_c + 13.0, t)
    t = np.where(material == Material.VICON_CAM, ambient_c + 11.0, t)
    t = np.where(material == Material.LAMP, lamp_c, t)
    t = np.where(material == Material.TRIPOD, ambient_c + 0.5 + 2.0 * np.clip((z - 1.3) / 0.4, 0, 1), t)
    t = np.where(material == Material.DOORWAY, ambient_c - 3.0, t)
    t = np.where(material == Material.PILLAR, ambient_c - 0.3 + 0.3 * mottle, t)
    t = np.where(material == Material.CASE, ambient_c + 2.5, t)  # electronics inside
    return t.astype(np.float32)
