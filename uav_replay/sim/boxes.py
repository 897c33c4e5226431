"""Truth boxes: the drone projected from its true pose into a camera, with visibility and
occlusion (scene objects or the image border hiding part of its silhouette)."""

from __future__ import annotations

import numpy as np

from uav_replay.schemas.records import TruthBox
from uav_replay.sim.drone import Mesh, Part, project_mesh, rasterise

MAX_SILHOUETTE_PX = 160  # silhouettes are rasterised at most this size for the occlusion estimate


def truth_box(mesh: Mesh, parts: tuple[Part, ...], K: np.ndarray, size_px: tuple[int, int], T_cam_world: np.ndarray,
              T_world_phantom: np.ndarray, background_depth_m: np.ndarray) -> TruthBox:
    """Box ``[x_min, y_min, x_max, y_max]`` px of ``parts`` clipped to the image ``(width, height)``.

    ``visible``: some silhouette pixel is inside the image and in front of the hall;
    ``occlusion``: fraction of the silhouette hidden by objects or outside the image.
    """
    w, h = size_px
    p = project_mesh(mesh, K, T_cam_world, T_world_phantom)
    vidx = mesh.part_vertices(parts)
    uv, z = p.uv_px[vidx], p.z_m[vidx]
    if np.any(z < 0.05):
        return TruthBox(0.0, 0.0, 0.0, 0.0, False, 1.0)
    x0, y0 = uv.min(axis=0)
    x1, y1 = uv.max(axis=0)
    bx0, by0, bx1, by1 = max(x0, 0.0), max(y0, 0.0), min(x1, float(w)), min(y1, float(h))
    if bx1 <= bx0 or by1 <= by0:
        return TruthBox(0.0, 0.0, 0.0, 0.0, False, 1.0)
    depth = float(np.mean(p.z_m))
    if x0 >= 0 and y0 >= 0 and x1 <= w and y1 <= h:
        region = background_depth_m[int(y0):int(np.ceil(y1)) + 1, int(x0):int(np.ceil(x1)) + 1]
        if region.size and float(region.min()) > depth:   # nothing in front of it: no occlusion
            return TruthBox(float(bx0), float(by0), float(bx1), float(by1), True, 0.0)
    scale = min(1.0, MAX_SILHOUETTE_PX / max(x1 - x0, y1 - y0, 1e-6))
    rx0, ry0 = int(np.floor(x0 * scale)) - 1, int(np.floor(y0 * scale)) - 1
    rw, rh = int(np.ceil(x1 * scale)) + 2 - rx0, int(np.ceil(y1 * scale)) + 2 - ry0
    include = np.isin(mesh.parts, [int(q) for q in parts])
    ones = np.ones((len(mesh.faces), 1), np.float32)
    canvas = rasterise(mesh, p, ones, (rx0, ry0, rw, rh), include=include, scale=scale)
    ys, xs = np.nonzero(canvas[..., 1])
    total = len(xs)
    if total == 0:
        return TruthBox(float(bx0), float(by0), float(bx1), float(by1), True, 0.0)
    u = ((xs + rx0 + 0.5) / scale).astype(np.int64)
    v = ((ys + ry0 + 0.5) / scale).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    seen = np.zeros(total, bool)
    seen[inside] = depth < background_depth_m[v[inside], u[inside]]
    occlusion = 1.0 - seen.sum() / total
    return TruthBox(float(bx0), float(by0), float(bx1), float(by1), bool(seen.any()), float(occlusion))
