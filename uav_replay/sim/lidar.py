"""The Hokuyo UST-10LX: 721 beams over -90..+90 deg in the lidar's xy plane, ray-cast against the
hall (once) and the drone's solids (per scan, only when the drone reaches the plane).

ROS conventions: NaN for an invalid return (random dropouts, below ``range_min``), +inf when
nothing is within ``range_max`` (the open doorway). Range noise is Gaussian.
"""

from __future__ import annotations

import numpy as np

from uav_replay.schemas.records import ScanRecord
from uav_replay.sim.drone import ray_drone
from uav_replay.sim.hall import Hall, cast
from uav_replay.sim.rig import Rig
from uav_replay.sim.scenario import LidarParams

DRONE_REACH_M = 0.3  # bounding radius of the drone's solids


class LidarModel:
    """Precomputes beam directions and the static scan; :meth:`scan` adds the drone and noise."""

    def __init__(self, hall: Hall, rig: Rig, params: LidarParams) -> None:
        self.params = params
        n = int(round((params.angle_max_deg - params.angle_min_deg) / params.angle_increment_deg)) + 1
        self.angles_rad = np.deg2rad(params.angle_min_deg + params.angle_increment_deg * np.arange(n))
        T = rig.T_world_hokuyo
        d_local = np.stack([np.cos(self.angles_rad), np.sin(self.angles_rad), np.zeros(n)], axis=1)
        self.origin_m = T[:3, 3].copy()
        self.dirs_world = d_local @ T[:3, :3].T
        self.background_m = cast(hall, self.origin_m, self.dirs_world).t_m
        self.plane_z_m = float(self.origin_m[2])

    def true_ranges(self, T_world_phantom: np.ndarray) -> np.ndarray:
        """``(N,)`` noiseless ranges (m) with the drone at ``T_world_phantom``."""
        r = self.background_m.copy()
        if abs(T_world_phantom[2, 3] - self.plane_z_m) < DRONE_REACH_M:
            # Only beams within the drone's angular reach can hit it.
            rel = T_world_phantom[:3, 3] - self.origin_m
            dist = float(np.linalg.norm(rel[:2]))
            if dist <= DRONE_REACH_M:
                beams = np.arange(len(r))
            else:
                ang = np.arctan2(self.dirs_world[:, 1], self.dirs_world[:, 0])
                centre = np.arctan2(rel[1], rel[0])
                half = np.arcsin(min(1.0, DRONE_REACH_M / dist))
                beams = np.nonzero(np.abs(np.angle(np.exp(1j * (ang - centre)))) <= half)[0]
            if len(beams):
                r[beams] = np.minimum(r[beams], ray_drone(self.origin_m, self.dirs_world[beams], T_world_phantom))
        return r

    def scan(self, T_world_phantom: np.ndarray, rng: np.random.Generator, *, stamp_ns: int, frame_id: str) -> ScanRecord:
        p = self.params
        r = self.true_ranges(T_world_phantom)
        noisy = r + rng.normal(0.0, p.range_noise_m, len(r))
        out = np.where(r > p.range_max_m, np.inf, noisy)
        out = np.where(rng.random(len(r)) < p.dropout_rate, np.nan, out)
        out = np.where(out < p.range_min_m, np.nan, out).astype(np.float32)
        inc = np.deg2rad(p.angle_increment_deg)
        scan_time = 1.0 / p.rate_hz
        return ScanRecord(stamp_ns, frame_id, float(self.angles_rad[0]), float(self.angles_rad[-1]), float(inc),
                          scan_time / (2 * np.pi / inc), scan_time, p.range_min_m, p.range_max_m, out,
                          np.empty(0, np.float32))
