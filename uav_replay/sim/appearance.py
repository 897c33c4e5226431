"""Randomised appearance: labelled RGB frames of many halls and many drones, by named family.

The rig simulator (:mod:`uav_replay.sim.rgb`) ray-casts one hall and one Phantom; a detector
trained only on it learns that renderer (issue #17: score 0.99 boxes on the ceiling lamps of a
brick hall, 0 % correct there). This module draws frames in image space, fast enough to make
thousands per minute on 2 cores, from a *family*: a set of hall styles and a set of drone styles.

* **Hall** (:data:`HALLS`): a one-point-perspective room (back wall, side walls, floor, ceiling,
  each a textured quad): brick, tiles, concrete, glass curtain walls, painted walls; floors of
  epoxy, concrete, wood or tiles; bright lamp fixtures (strips, round spots, wall floods, with
  glow and saturation), windows and a glass door showing a bright outside, clutter (cabinets,
  radiators, safety nets, pipes, boxes).
* **Drone** (:data:`DRONES`): a quadcopter of 0.25-0.6 m diagonal, X or + frame, body from black
  to white or coloured, coloured arm tips or LEDs, optional prop guards and skids; seen from a
  random elevation (-40..+40 deg) and yaw, semi-transparent rotor discs, optional backlighting.
  Drawn with 4x supersampling; the label is the bounding box of everything drawn (rotor discs
  included, as :func:`uav_replay.app.labels.project_drone_box` boxes the rotor rims).
* **Camera**: exposure gain and colour cast, vignetting, defocus and motion blur, resolution
  loss, Gaussian noise (1-12 levels), JPEG quality 35-95. A quarter of the frames hold no drone:
  lamps, windows and clutter are the hard negatives.

Families are nameable so some halls and drones are held out of training: :data:`TRAIN_FAMILY`
never draws the ``tiles`` hall nor the ``guarded`` drone; :data:`HELD_OUT_FAMILIES` are the
unseen combinations the held-out benchmark reports (``benchmarks/bench_rgb_heldout.py``).

Deterministic for a seed: frame ``i`` of ``render_family_samples(fam, n=, seed=s)`` comes from
``np.random.default_rng([s, i, hash of the family name])``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from uav_replay.pipeline.rgb_train import TrainSample

HALLS = ("concrete", "brick", "tiles", "glass", "painted")
DRONES = ("white_x", "black_x", "grey_plus", "coloured", "guarded")


@dataclass(frozen=True, slots=True)
class Family:
    """A named appearance family: which hall and drone styles its frames draw from.

    :param p_empty: share of frames without a drone (negatives).
    :param size_px: range of the drone's longest drawn side, px (log-uniform).
    :param image_wh: frame size, px (960x540: a 1080p frame at half resolution).
    """

    name: str
    halls: tuple[str, ...]
    drones: tuple[str, ...]
    p_empty: float = 0.25
    size_px: tuple[float, float] = (12.0, 170.0)
    image_wh: tuple[int, int] = (960, 540)

    def __post_init__(self) -> None:
        bad = [h for h in self.halls if h not in HALLS] + [d for d in self.drones if d not in DRONES]
        if bad or not self.halls or not self.drones:
            raise ValueError(f"expected halls from {HALLS} and drones from {DRONES}, found {self.halls} {self.drones}")


HELD_OUT_HALLS = ("tiles",)
HELD_OUT_DRONES = ("guarded",)
TRAIN_FAMILY = Family("train", tuple(h for h in HALLS if h not in HELD_OUT_HALLS),
                      tuple(d for d in DRONES if d not in HELD_OUT_DRONES))
HELD_OUT_FAMILIES = (
    Family("unseen_hall", HELD_OUT_HALLS, TRAIN_FAMILY.drones),
    Family("unseen_drone", TRAIN_FAMILY.halls, HELD_OUT_DRONES),
    Family("unseen_hall_and_drone", HELD_OUT_HALLS, HELD_OUT_DRONES),
)


def family_by_name(name: str) -> Family:
    """``train``, a held-out family's name, or ``hall/drone`` (one style of each)."""
    for fam in (TRAIN_FAMILY, *HELD_OUT_FAMILIES):
        if fam.name == name:
            return fam
    hall, _, drone = name.partition("/")
    return Family(name, (hall,), (drone,))


# ---------------------------------------------------------------------------------------------
# Textures: (T, T, 3) float32 BGR on [0, 1]


def _noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Smooth noise in about [0, 1]: a ``cells``^2 random grid resized cubically to ``size``^2."""
    small = rng.random((cells, cells)).astype(np.float32)
    return cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)


def _fractal(rng: np.random.Generator, size: int) -> np.ndarray:
    return (0.5 * _noise(rng, size, 4) + 0.3 * _noise(rng, size, 16) + 0.2 * _noise(rng, size, 64))


def _tex_brick(rng: np.random.Generator, t: int) -> np.ndarray:
    base = np.array([rng.uniform(0.12, 0.3), rng.uniform(0.18, 0.35), rng.uniform(0.35, 0.65)], np.float32)
    if rng.random() < 0.25:  # pale or grey brick
        base = np.full(3, rng.uniform(0.4, 0.7), np.float32) * np.array([0.95, 1.0, 1.05], np.float32)
    mortar = np.full(3, rng.uniform(0.45, 0.8), np.float32)
    img = np.empty((t, t, 3), np.float32)
    img[:] = mortar
    bh = int(rng.integers(10, 28))
    bw = int(bh * rng.uniform(2.0, 3.2))
    gap = max(1, bh // 7)
    for r, y in enumerate(range(0, t, bh)):
        off = (bw // 2) * (r % 2)
        for x in range(-off, t, bw):
            c = base * rng.uniform(0.75, 1.2) + rng.normal(0, 0.02, 3).astype(np.float32)
            img[y + gap:y + bh, max(x + gap, 0):max(x + bw, 0)] = c
    return img * (0.85 + 0.3 * _fractal(rng, t))[:, :, None]


def _tex_tiles(rng: np.random.Generator, t: int) -> np.ndarray:
    palette = [(0.92, 0.92, 0.9), (0.78, 0.86, 0.88), (0.7, 0.62, 0.5), (0.55, 0.45, 0.35), (0.3, 0.3, 0.32)]
    base = np.array(palette[int(rng.integers(len(palette)))], np.float32)
    grout = base * rng.uniform(0.4, 0.8)
    img = np.empty((t, t, 3), np.float32)
    img[:] = grout
    s = int(rng.integers(14, 40))
    g = max(1, s // 12)
    for y in range(0, t, s):
        for x in range(0, t, s):
            img[y + g:y + s, x + g:x + s] = base * rng.uniform(0.92, 1.06)
    sheen = np.linspace(0.9, 1.15, t, dtype=np.float32)[None, :, None]
    return img * sheen


def _tex_concrete(rng: np.random.Generator, t: int) -> np.ndarray:
    grey = rng.uniform(0.35, 0.7)
    img = np.repeat((grey * (0.75 + 0.45 * _fractal(rng, t)))[:, :, None], 3, axis=2)
    img *= np.array([1.0, 1.0, rng.uniform(0.95, 1.08)], np.float32)
    if rng.random() < 0.6:  # formwork panels and tie holes
        p = int(rng.integers(60, 160))
        for y in range(0, t, p // 2):
            img[y:y + 1] *= 0.8
            for x in range(p // 4, t, p // 2):
                cv2.circle(img, (x, y + p // 4), 2, (0.15, 0.15, 0.15), -1)
    return img


def _tex_glass(rng: np.random.Generator, t: int) -> np.ndarray:
    top = np.array([rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.9), rng.uniform(0.3, 0.7)], np.float32)
    bottom = top * rng.uniform(0.2, 0.6)
    ramp = np.linspace(0, 1, t, dtype=np.float32)[:, None, None]
    img = np.broadcast_to(top * (1 - ramp) + bottom * ramp, (t, t, 3)).copy()
    for _ in range(int(rng.integers(1, 4))):  # reflections
        x = int(rng.integers(0, t))
        cv2.line(img, (x, 0), (x + int(rng.integers(-60, 60)), t), (1.2, 1.2, 1.2), int(rng.integers(3, 18)))
    img = cv2.GaussianBlur(img, (0, 0), 3)
    frame = tuple(float(v) for v in np.full(3, rng.uniform(0.05, 0.5)))
    p = int(rng.integers(60, 150))
    for k in range(0, t, p):
        cv2.line(img, (k, 0), (k, t), frame, int(rng.integers(3, 8)))
        cv2.line(img, (0, k), (t, k), frame, int(rng.integers(3, 8)))
    return img


def _tex_painted(rng: np.random.Generator, t: int) -> np.ndarray:
    c = np.array([rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9)], np.float32)
    c = 0.6 * c + 0.4 * c.mean()
    return np.ones((t, t, 3), np.float32) * c * (0.93 + 0.1 * _fractal(rng, t))[:, :, None]


def _tex_wood(rng: np.random.Generator, t: int) -> np.ndarray:
    base = np.array([rng.uniform(0.2, 0.4), rng.uniform(0.35, 0.55), rng.uniform(0.5, 0.75)], np.float32)
    img = np.empty((t, t, 3), np.float32)
    w = int(rng.integers(12, 30))
    for x in range(0, t, w):
        img[:, x:x + w] = base * rng.uniform(0.8, 1.15)
        img[:, x:x + 1] *= 0.6
    streaks = cv2.resize(rng.random((t, 8)).astype(np.float32), (t, t), interpolation=cv2.INTER_CUBIC)
    return img * (0.85 + 0.25 * streaks)[:, :, None]


def _tex_epoxy(rng: np.random.Generator, t: int) -> np.ndarray:
    c = np.array([rng.uniform(0.3, 0.6), rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.55)], np.float32)
    img = np.ones((t, t, 3), np.float32) * c * (0.9 + 0.15 * _fractal(rng, t))[:, :, None]
    for _ in range(int(rng.integers(0, 4))):  # court lines
        y = int(rng.integers(0, t))
        cv2.line(img, (0, y), (t, y + int(rng.integers(-80, 80))), (0.9, 0.9, 0.9), int(rng.integers(2, 6)))
    return img


def _tex_ceiling(rng: np.random.Generator, t: int) -> np.ndarray:
    if rng.random() < 0.5:  # suspended panels
        img = np.ones((t, t, 3), np.float32) * rng.uniform(0.6, 0.9)
        p = int(rng.integers(30, 70))
        for k in range(0, t, p):
            img[k:k + 2] *= 0.7
            img[:, k:k + 2] *= 0.7
        return img
    img = _tex_concrete(rng, t) * rng.uniform(0.4, 0.9)  # industrial: beams
    for k in range(0, t, int(rng.integers(40, 100))):
        img[k:k + int(rng.integers(4, 12))] *= 0.5
    return img


WALL_TEXTURES = {"brick": _tex_brick, "tiles": _tex_tiles, "concrete": _tex_concrete, "glass": _tex_glass,
                 "painted": _tex_painted}
HALL_FLOORS = {"brick": ("concrete", "epoxy", "wood"), "tiles": ("tiles", "epoxy"),
               "concrete": ("concrete", "epoxy"), "glass": ("wood", "tiles", "concrete"),
               "painted": ("epoxy", "wood", "concrete")}
FLOOR_TEXTURES = {"concrete": _tex_concrete, "epoxy": _tex_epoxy, "wood": _tex_wood, "tiles": _tex_tiles}


# ---------------------------------------------------------------------------------------------
# The hall


def _warp(tex: np.ndarray, quad: np.ndarray, wh: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Map the texture onto the image quadrilateral ``quad`` ``(4, 2)`` (tl, tr, br, bl)."""
    t = tex.shape[0]
    src = np.array([[0, 0], [t, 0], [t, t], [0, t]], np.float32)
    H = cv2.getPerspectiveTransform(src, quad.astype(np.float32))
    img = cv2.warpPerspective(tex, H, wh, flags=cv2.INTER_LINEAR)
    mask = np.zeros((wh[1], wh[0]), np.uint8)
    cv2.fillConvexPoly(mask, np.round(quad).astype(np.int32), 1)
    return img, mask.astype(bool)


def render_hall(rng: np.random.Generator, hall: str, wh: tuple[int, int]) -> np.ndarray:
    """A hall background in linear radiance, ``(H, W, 3) float32`` (1.0 = a white lit surface;
    lamps and windows are brighter, they saturate when exposed)."""
    w, h = wh
    vp = np.array([w * rng.uniform(0.3, 0.7), h * rng.uniform(0.3, 0.65)])
    hw, hh = w * rng.uniform(0.12, 0.3), h * rng.uniform(0.15, 0.35)
    b = np.array([[vp[0] - hw, vp[1] - hh], [vp[0] + hw, vp[1] - hh], [vp[0] + hw, vp[1] + hh], [vp[0] - hw, vp[1] + hh]])
    big = 3.0 * max(w, h)  # the outer corners, far outside the image, along the rays from the vanishing point
    outer = np.array([vp + (c - vp) / np.linalg.norm(c - vp) * big for c in b])
    t = 256
    wall = WALL_TEXTURES[hall]
    floor = FLOOR_TEXTURES[str(rng.choice(HALL_FLOORS[hall]))]
    img = np.zeros((h, w, 3), np.float32)
    quads = [(b, wall(rng, t)), (np.array([outer[0], outer[1], b[1], b[0]]), _tex_ceiling(rng, t)),
             (np.array([b[3], b[2], outer[2], outer[3]]), floor(rng, t)),
             (np.array([outer[0], b[0], b[3], outer[3]]), wall(rng, t)),
             (np.array([b[1], outer[1], outer[2], b[2]]), wall(rng, t))]
    shade = [1.0, rng.uniform(0.5, 1.0), rng.uniform(0.6, 1.1), rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0)]
    for (quad, tex), s in zip(quads, shade):
        part, mask = _warp(tex * s, quad, wh)
        np.copyto(img, part, where=mask[:, :, None])
    _windows(rng, img, b, vp, hall)
    _clutter(rng, img, b, vp)
    _lamps(rng, img, b, vp)
    return img


def _on_wall(rng: np.random.Generator, b: np.ndarray, vp: np.ndarray, side: str, u: float, v: float,
             du: float, dv: float) -> np.ndarray:
    """A quad on a wall (``back``, ``left``, ``right``): ``u`` along, ``v`` up (0 floor .. 1 ceiling)."""
    def back(uu: float, vv: float) -> np.ndarray:
        return np.array([b[0, 0] + uu * (b[1, 0] - b[0, 0]), b[3, 1] - vv * (b[3, 1] - b[0, 1])])

    def side_pt(uu: float, vv: float, left: bool) -> np.ndarray:
        p = back(0.0 if left else 1.0, vv)
        d = (p - vp) / max(np.linalg.norm(p - vp), 1.0)
        return p + d * uu * 2.5 * np.linalg.norm(b[2] - b[0])

    if side == "back":
        f = back
    else:
        def f(uu: float, vv: float) -> np.ndarray:
            return side_pt(uu, vv, side == "left")
    return np.array([f(u, v + dv), f(u + du, v + dv), f(u + du, v), f(u, v)])


def _windows(rng: np.random.Generator, img: np.ndarray, b: np.ndarray, vp: np.ndarray, hall: str) -> None:
    n = int(rng.integers(0, 4)) + (2 if hall == "glass" else 0)
    for _ in range(n):
        side = str(rng.choice(["back", "left", "right"]))
        door = rng.random() < 0.3
        u, du = rng.uniform(0, 0.8), rng.uniform(0.08, 0.25)
        v, dv = (0.0, rng.uniform(0.4, 0.6)) if door else (rng.uniform(0.35, 0.6), rng.uniform(0.15, 0.35))
        quad = _on_wall(rng, b, vp, side, u, v, du, dv)
        sky = np.array([rng.uniform(1.0, 3.0), rng.uniform(1.0, 2.6), rng.uniform(0.8, 2.2)], np.float32)
        cv2.fillConvexPoly(img, np.round(quad).astype(np.int32), tuple(float(x) for x in sky))
        c = np.round(quad.mean(0)).astype(np.int32)
        frame = (0.1, 0.1, 0.1)
        cv2.polylines(img, [np.round(quad).astype(np.int32)], True, frame, int(rng.integers(2, 6)))
        cv2.line(img, tuple(np.round((quad[0] + quad[1]) / 2).astype(int)), tuple(np.round((quad[2] + quad[3]) / 2).astype(int)),
                 frame, 2)
        if not door:
            cv2.line(img, tuple(np.round((quad[0] + quad[3]) / 2).astype(int)),
                     tuple(np.round((quad[1] + quad[2]) / 2).astype(int)), frame, 2)
        del c


def _clutter(rng: np.random.Generator, img: np.ndarray, b: np.ndarray, vp: np.ndarray) -> None:
    h, w = img.shape[:2]
    floor_y = b[3, 1]
    for _ in range(int(rng.integers(1, 7))):
        kind = rng.choice(["cabinet", "radiator", "box", "pipe", "net", "pole"])
        colour = tuple(float(x) for x in rng.uniform(0.05, 0.9, 3))
        x = rng.uniform(-0.1 * w, 1.0 * w)
        s = rng.uniform(0.5, 2.0) * (b[2, 1] - b[0, 1]) * 0.3
        y = floor_y + rng.uniform(0, h - floor_y) if rng.random() < 0.5 else floor_y
        if kind == "cabinet":
            cv2.rectangle(img, (int(x), int(y - 2.5 * s)), (int(x + s), int(y)), colour, -1)
            cv2.line(img, (int(x + s / 2), int(y - 2.5 * s)), (int(x + s / 2), int(y)), (0.05, 0.05, 0.05), 1)
        elif kind == "radiator":
            x2, y1 = int(x + 1.5 * s), int(y - 0.6 * s)
            cv2.rectangle(img, (int(x), y1), (x2, int(y - 0.1 * s)), colour, -1)
            for xx in range(int(x), x2, max(3, int(s / 8))):
                cv2.line(img, (xx, y1), (xx, int(y - 0.1 * s)), tuple(c * 0.6 for c in colour), 1)
        elif kind == "box":
            cv2.rectangle(img, (int(x), int(y - s)), (int(x + 1.3 * s), int(y)), colour, -1)
            cv2.rectangle(img, (int(x), int(y - s)), (int(x + 1.3 * s), int(y - 0.8 * s)),
                          tuple(min(c * 1.3, 1.0) for c in colour), -1)
        elif kind == "pipe":
            yy = int(rng.uniform(0, b[0, 1] + 0.3 * (b[3, 1] - b[0, 1])))
            cv2.line(img, (0, yy), (w, int(yy + rng.uniform(-0.3, 0.3) * h)), colour, int(rng.integers(2, 9)))
        elif kind == "net":
            x0, x1 = int(x), int(x + rng.uniform(0.2, 0.6) * w)
            step = int(rng.integers(6, 20))
            for xx in range(x0, x1, step):
                cv2.line(img, (xx, 0), (xx, int(floor_y)), colour, 1)
            for yy in range(0, int(floor_y), step):
                cv2.line(img, (x0, yy), (x1, yy), colour, 1)
        else:
            cv2.line(img, (int(x), 0), (int(x), int(y)), colour, int(rng.integers(3, 14)))


def _lamps(rng: np.random.Generator, img: np.ndarray, b: np.ndarray, vp: np.ndarray) -> None:
    """Bright fixtures: ceiling strips and round spots (perspective-spaced rows), wall floods."""
    h, w = img.shape[:2]
    glow = np.zeros_like(img)
    kind = rng.choice(["strip", "round", "square"])
    rows, cols = int(rng.integers(1, 4)), int(rng.integers(1, 4))
    level = rng.uniform(3.0, 12.0)
    tint = np.array([rng.uniform(0.8, 1.1), 1.0, rng.uniform(0.85, 1.15)], np.float32) * level
    for i in range(rows):
        depth = (i + 1) / (rows + 1)  # 0 near the camera, 1 at the back wall
        y = vp[1] + (b[0, 1] - vp[1]) / max(depth, 0.05) * rng.uniform(0.9, 1.1)
        if y < -20:
            continue
        for j in range(cols):
            x = vp[0] + (j - (cols - 1) / 2) * rng.uniform(0.5, 1.2) * (b[1, 0] - b[0, 0]) / max(depth, 0.2)
            s = rng.uniform(3, 18) / max(depth, 0.25)
            if kind == "strip":
                cv2.ellipse(glow, (int(x), int(y)), (int(s * 2.5), max(1, int(s * 0.3))), 0, 0, 360, tuple(map(float, tint)), -1)
            elif kind == "round":
                cv2.ellipse(glow, (int(x), int(y)), (int(s), max(1, int(s * 0.5))), 0, 0, 360, tuple(map(float, tint)), -1)
            else:
                cv2.rectangle(glow, (int(x - s), int(y - s * 0.4)), (int(x + s), int(y + s * 0.4)), tuple(map(float, tint)), -1)
    for _ in range(int(rng.integers(0, 3))):  # wall floods / exit signs
        x, y = rng.uniform(0, w), rng.uniform(b[0, 1], b[3, 1])
        s = rng.uniform(3, 20)
        c = tint if rng.random() < 0.7 else np.array([0.3, 1.0, 0.3], np.float32) * level * 0.3
        cv2.rectangle(glow, (int(x - s), int(y - s * 0.6)), (int(x + s), int(y + s * 0.6)), tuple(map(float, c)), -1)
    np.copyto(img, glow, where=(glow.max(axis=2) > 0)[:, :, None])
    small = cv2.resize(glow, (w // 4, h // 4), interpolation=cv2.INTER_AREA)  # the halo, blurred at 1/4 size
    halo = cv2.resize(cv2.GaussianBlur(small, (0, 0), rng.uniform(1, 3.5)), (w, h), interpolation=cv2.INTER_LINEAR)
    img += halo * rng.uniform(0.1, 0.4)


# ---------------------------------------------------------------------------------------------
# The drone


@dataclass(frozen=True, slots=True)
class DroneLook:
    """One drone's appearance. Colours BGR on [0, 1]; ``plus``: arms along x and y (+ frame)."""

    plus: bool
    body_bgr: tuple[float, float, float]
    arm_bgr: tuple[float, float, float]
    tip_bgr: tuple[tuple[float, float, float], ...]  # 4 arm tips (motors or LEDs)
    tip_lights: bool
    guards: bool
    skids: bool
    body_scale: float
    rotor_scale: float


def _grey(v: float) -> tuple[float, float, float]:
    return (v, v, v)


def draw_drone_look(rng: np.random.Generator, style: str) -> DroneLook:
    """A random drone of one style of :data:`DRONES`."""
    red, green, white = (0.1, 0.1, 0.9), (0.1, 0.8, 0.2), (0.95, 0.95, 0.95)
    tips = (red, red, green, green) if rng.random() < 0.5 else tuple(_grey(rng.uniform(0.05, 0.3)) for _ in range(4))
    plus = bool(rng.random() < 0.3)
    if style == "white_x":
        body, plus = _grey(rng.uniform(0.7, 0.97)), False
        arm = body
    elif style == "black_x":
        body, plus = _grey(rng.uniform(0.03, 0.25)), False
        arm = _grey(rng.uniform(0.03, 0.3))
        tips = (red, red, green, green) if rng.random() < 0.6 else tuple(_grey(rng.uniform(0.5, 0.95)) for _ in range(4))
    elif style == "grey_plus":
        body, plus = _grey(rng.uniform(0.25, 0.65)), True
        arm = _grey(rng.uniform(0.15, 0.6))
    elif style == "coloured":
        hue = [(0.1, 0.2, 0.85), (0.1, 0.8, 0.9), (0.8, 0.4, 0.1), (0.2, 0.6, 0.2), (0.1, 0.5, 0.95)]
        body = hue[int(rng.integers(len(hue)))]
        arm = body if rng.random() < 0.5 else _grey(rng.uniform(0.05, 0.5))
    elif style == "guarded":
        body = _grey(rng.uniform(0.05, 0.95))
        arm = _grey(rng.uniform(0.05, 0.95))
    else:
        raise ValueError(f"expected a drone style in {DRONES}, found {style!r}")
    lights = bool(rng.random() < 0.4)
    if lights:
        tips = tuple((0.3, 0.3, 1.0) if i < 2 else (0.3, 1.0, 0.3) for i in range(4)) if rng.random() < 0.6 else (white,) * 4
    return DroneLook(plus, body, arm, tips, lights, style == "guarded", bool(rng.random() < 0.5),
                     float(rng.uniform(0.25, 0.45)), float(rng.uniform(0.22, 0.32)))


def render_drone(rng: np.random.Generator, look: DroneLook, extent_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The drone seen from a random elevation and yaw: ``(colour (S, S, 3) float32, alpha (S, S) float32)``,
    its diagonal about ``extent_px`` px; 4x supersampled."""
    ss = 4
    el = np.deg2rad(rng.uniform(-40, 40))
    yaw = rng.uniform(0, 2 * np.pi)
    # Drone frame (x fwd, y left, z up), diagonal 1; view from azimuth yaw, elevation el.
    scale = extent_px * ss
    size = int(np.ceil(extent_px * 1.6 + 6)) * ss
    c0 = size / 2

    def proj(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.atleast_2d(p)
        x = p[:, 0] * np.cos(yaw) - p[:, 1] * np.sin(yaw)
        y = p[:, 0] * np.sin(yaw) + p[:, 1] * np.cos(yaw)
        u = c0 + y * scale
        v = c0 - (p[:, 2] * np.cos(el) - x * np.sin(el)) * scale
        depth = x * np.cos(el) + p[:, 2] * np.sin(el)  # towards the camera is larger
        return np.stack([u, v], 1), depth

    col = np.zeros((size, size, 3), np.float32)
    alpha = np.zeros((size, size), np.float32)
    items: list[tuple[float, callable]] = []
    angles = np.deg2rad([0, 90, 180, 270]) if look.plus else np.deg2rad([45, 135, 225, 315])
    r = 0.5
    motors = np.stack([r * np.cos(angles), r * np.sin(angles), np.zeros(4)], 1)
    light = 0.75 + 0.35 * np.sin(el)  # top faces brighter when seen from above

    def shade(c: tuple[float, float, float], k: float) -> tuple[float, float, float]:
        return tuple(float(min(v * k, 1.5)) for v in c)

    def poly(pts: np.ndarray, colour: tuple, a: float = 1.0) -> None:
        uv, _ = proj(pts)
        hull = cv2.convexHull(np.round(uv).astype(np.int32))
        cv2.fillConvexPoly(col, hull, colour, lineType=cv2.LINE_AA)
        cv2.fillConvexPoly(alpha, hull, a, lineType=cv2.LINE_AA)

    def ellipse(centre: np.ndarray, radius: float, colour: tuple, a: float, thick: int = -1) -> None:
        uv, _ = proj(centre)
        ax = (max(1, int(radius * scale)), max(1, int(radius * scale * abs(np.sin(el)))))
        layer_c = np.zeros_like(col)
        layer_a = np.zeros_like(alpha)
        cv2.ellipse(layer_c, tuple(np.round(uv[0]).astype(int)), ax, 0, 0, 360, colour, thick, cv2.LINE_AA)
        cv2.ellipse(layer_a, tuple(np.round(uv[0]).astype(int)), ax, 0, 0, 360, 1.0, thick, cv2.LINE_AA)
        layer_a *= a
        col[:] = col * (1 - layer_a[:, :, None]) + layer_c * layer_a[:, :, None] / 1.0
        alpha[:] = alpha + layer_a * (1 - alpha)

    bs = look.body_scale
    body = np.array([[sx * bs * 0.5, sy * bs * 0.35, sz * bs * 0.25] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    for k in range(4):
        arm_w = 0.035
        a0 = np.array([np.cos(angles[k]), np.sin(angles[k]), 0.0])
        n = np.array([-a0[1], a0[0], 0.0]) * arm_w
        pts = np.array([n, -n, motors[k] - n, motors[k] + n, n + [0, 0, 0.03], motors[k] + n + [0, 0, 0.03]])
        items.append((float(proj(motors[k] / 2)[1][0]), lambda pts=pts: poly(pts, shade(look.arm_bgr, light))))
        mot = np.array([motors[k] + [dx, dy, dz] for dx in (-0.045, 0.045) for dy in (-0.045, 0.045) for dz in (-0.03, 0.06)])
        tip = look.tip_bgr[k]
        items.append((float(proj(motors[k])[1][0]) + 0.01, lambda mot=mot, tip=tip: poly(mot, shade(tip, 1.6 if look.tip_lights else light))))
        rotor_c = motors[k] + [0, 0, 0.07]
        items.append((float(proj(rotor_c)[1][0]) + 0.02, lambda rc=rotor_c: ellipse(rc, look.rotor_scale, shade(_grey(0.55), light), 0.3)))
        if look.guards:
            items.append((float(proj(rotor_c)[1][0]) + 0.03,
                          lambda rc=rotor_c: ellipse(rc, look.rotor_scale * 1.12, shade(look.arm_bgr, light), 1.0,
                                                     max(1, int(0.02 * scale)))))
    items.append((float(proj(np.zeros(3))[1][0]) + 0.005, lambda: poly(body, shade(look.body_bgr, light))))
    if look.skids:
        for sy in (-1, 1):
            pts = np.array([[-0.25, sy * 0.18, -0.22], [0.25, sy * 0.18, -0.22], [0, sy * 0.12, -0.05],
                            [-0.25, sy * 0.18, -0.2], [0.25, sy * 0.18, -0.2]])
            items.append((float(proj(pts.mean(0))[1][0]), lambda pts=pts: poly(pts, shade(look.body_bgr, light * 0.9))))
    for _, draw in sorted(items, key=lambda it: it[0]):  # far to near
        draw()
    if look.tip_lights:  # LED glow
        glow = np.zeros_like(col)
        for k in range(4):
            uv, _ = proj(motors[k])
            cv2.circle(glow, tuple(np.round(uv[0]).astype(int)), max(1, int(0.04 * scale)), look.tip_bgr[k], -1)
        g = cv2.GaussianBlur(glow, (0, 0), max(1.0, 0.03 * scale)) * 2.0
        col += g
        alpha[:] = np.maximum(alpha, np.clip(g.max(axis=2), 0, 1))
    out = (size // ss, size // ss)
    col = cv2.resize(col * alpha[:, :, None], out, interpolation=cv2.INTER_AREA)
    alpha = cv2.resize(alpha, out, interpolation=cv2.INTER_AREA)
    return col / np.maximum(alpha, 1e-3)[:, :, None], alpha


# ---------------------------------------------------------------------------------------------
# Frames


def render_frame(rng: np.random.Generator, family: Family) -> tuple[np.ndarray, np.ndarray]:
    """One frame of ``family``: ``(JPEG bytes decoded as (H, W, 3) uint8 BGR, (K, 4) float64 boxes)``."""
    w, h = family.image_wh
    hall = str(rng.choice(family.halls))
    radiance = render_hall(rng, hall, (w, h))
    boxes = np.zeros((0, 4))
    if rng.random() >= family.p_empty:
        look = draw_drone_look(rng, str(rng.choice(family.drones)))
        extent = float(np.exp(rng.uniform(*np.log(family.size_px)))) / 1.3
        col, alpha = render_drone(rng, look, extent)
        col = col * rng.uniform(0.5, 1.3)  # the drone's own lighting
        if rng.random() < 0.2:
            col = col * rng.uniform(0.05, 0.3)  # backlit: a silhouette against lamps or windows
        ys, xs = np.nonzero(alpha > 0.1)
        if len(xs):
            s = alpha.shape[0]
            x0 = int(rng.integers(-s // 4, max(w - 3 * s // 4, 1)))
            y0 = int(rng.integers(-s // 4, max(h - 3 * s // 4, 1)))
            k = _motion_kernel(rng, extent)
            if k is not None:
                col = cv2.filter2D(col * alpha[:, :, None], -1, k)
                alpha = cv2.filter2D(alpha, -1, k)
                col = col / np.maximum(alpha, 1e-3)[:, :, None]
                ys, xs = np.nonzero(alpha > 0.1)
            bx = np.array([xs.min() + x0, ys.min() + y0, xs.max() + 1 + x0, ys.max() + 1 + y0], np.float64)
            cx1, cy1, cx2, cy2 = max(x0, 0), max(y0, 0), min(x0 + s, w), min(y0 + s, h)
            if cx2 > cx1 and cy2 > cy1:
                a = alpha[cy1 - y0:cy2 - y0, cx1 - x0:cx2 - x0, None]
                radiance[cy1:cy2, cx1:cx2] = radiance[cy1:cy2, cx1:cx2] * (1 - a) + col[cy1 - y0:cy2 - y0, cx1 - x0:cx2 - x0] * a
            clipped = np.array([max(bx[0], 0), max(bx[1], 0), min(bx[2], w), min(bx[3], h)])
            area = (bx[2] - bx[0]) * (bx[3] - bx[1])
            vis = max(clipped[2] - clipped[0], 0) * max(clipped[3] - clipped[1], 0) / max(area, 1e-6)
            if vis >= 0.6 and min(clipped[2] - clipped[0], clipped[3] - clipped[1]) >= 4:
                boxes = clipped[None]
    return _camera(rng, radiance), boxes


def _motion_kernel(rng: np.random.Generator, extent: float) -> np.ndarray | None:
    if rng.random() < 0.5:
        return None
    length = rng.uniform(1, max(2.0, 0.25 * extent))
    ang = rng.uniform(0, np.pi)
    n = int(np.ceil(length)) | 1
    k = np.zeros((n, n), np.float32)
    c = n // 2
    cv2.line(k, (int(round(c - np.cos(ang) * length / 2)), int(round(c - np.sin(ang) * length / 2))),
             (int(round(c + np.cos(ang) * length / 2)), int(round(c + np.sin(ang) * length / 2))), 1.0, 1)
    return k / k.sum()


_LUT_SIZE = 4096
_GAMMA_LUT = (np.linspace(0, 1, _LUT_SIZE) ** (1 / 2.2) * 255 + 0.5).astype(np.uint8)


def _camera(rng: np.random.Generator, radiance: np.ndarray) -> np.ndarray:
    """Exposure, colour cast, vignetting, gamma, blur, resolution loss, noise, JPEG -> uint8 BGR."""
    cv2.setRNGSeed(int(rng.integers(2**31)))
    h, w = radiance.shape[:2]
    gain = rng.uniform(0.35, 1.4) * np.array([rng.uniform(0.85, 1.15), 1.0, rng.uniform(0.85, 1.15)], np.float32)
    yy, xx = np.ogrid[0:h, 0:w]
    r2 = ((xx.astype(np.float32) - w / 2) / w) ** 2 + ((yy.astype(np.float32) - h / 2) / h) ** 2
    x = radiance * ((1 - rng.uniform(0, 0.8) * r2)[:, :, None] * gain * (_LUT_SIZE - 1))
    img = _GAMMA_LUT[np.clip(x, 0, _LUT_SIZE - 1).astype(np.uint16)]
    sigma = rng.uniform(0, 1.3)
    if sigma > 0.4:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if rng.random() < 0.25:
        f = rng.uniform(0.4, 0.8)
        small = cv2.resize(img, (int(w * f), int(h * f)), interpolation=cv2.INTER_AREA)
        img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    noise = np.empty(img.shape, np.int16)
    cv2.randn(noise, 0, float(rng.uniform(1, 12)))  # cv2's own generator, seeded below from rng
    img = np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(35, 96))])
    return cv2.imdecode(enc, cv2.IMREAD_COLOR)


def render_family_samples(family: Family, *, n: int, seed: int) -> list[TrainSample]:
    """``n`` labelled frames of ``family`` as detector samples (JPEG bytes at quality 95 of the
    frame, which already carries its own JPEG loss), deterministic for ``seed``."""
    key = zlib.crc32(family.name.encode())
    out = []
    for i in range(n):
        rng = np.random.default_rng([int(seed), i, key])
        img, boxes = render_frame(rng, family)
        data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
        out.append(TrainSample(data, boxes, False, f"sim:{family.name}#{seed}:{i}"))
    return out
