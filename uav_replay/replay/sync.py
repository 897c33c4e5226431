"""Synchronised bundles keyed on camera frames, streamed from a source with bounded buffers.

For each camera frame (RGB or thermal) a :class:`~uav_replay.schemas.bundle.Bundle` holds the frame, its common-clock time
``t_ns`` (:class:`~uav_replay.replay.clock.ClockModel`), the nearest lidar scan within ``slop_ns``,
the VICON drone and rig poses interpolated at ``t_ns`` (linear position, slerp rotation), the
ISO in force (latest exposure whose stamp is at or before the frame's; both on the iPhone clock),
the latest CameraInfo and ``/tf_static``, and the frame's truth boxes when the recording has them.

Streaming: messages are read once in log-time order. A frame is emitted once the reader is
``horizon_ns`` of log time past the frame's arrival (partners that are late in transport have
arrived by then) or at the end; scan / pose / exposure buffers keep only what pending frames can
still use, so memory is bounded by the horizon, not the recording. Bundles come out in frame
arrival order (equal log times keep file order).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from uav_replay.replay.clock import ClockModel
from uav_replay.schemas.bundle import Bundle
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Contract, Role
from uav_replay.schemas.records import (CameraInfoRecord, ExposureRecord, ScanRecord, TransformRecord,
                                        TransformsRecord, TruthBoxesRecord)

CAMERA_ROLES: dict[str, tuple[Role, Role, Role]] = {
    "rgb": (Role.RGB_IMAGE, Role.RGB_INFO, Role.TRUTH_RGB_BOXES),
    "thermal": (Role.THERMAL_IMAGE, Role.THERMAL_INFO, Role.TRUTH_THERMAL_BOXES),
}
DEFAULT_SLOP_NS = 12_500_000       # half a 40 Hz scan period
DEFAULT_HORIZON_NS = 500_000_000   # how late (log time) a partner may arrive after its frame
MAX_POSE_GAP_NS = 100_000_000      # no interpolation across a VICON gap longer than this


@dataclass(slots=True)
class SyncStats:
    """Counts per camera, filled while a :class:`BundleStream` runs (``{camera: n}`` each)."""

    frames: dict[str, int] = field(default_factory=dict)
    without_scan: dict[str, int] = field(default_factory=dict)
    without_pose: dict[str, int] = field(default_factory=dict)
    without_iso: dict[str, int] = field(default_factory=dict)
    without_truth: dict[str, int] = field(default_factory=dict)

    def _add(self, name: str, camera: str) -> None:
        d = getattr(self, name)
        d[camera] = d.get(camera, 0) + 1


def _sample_time(sample: tuple[int, Any]) -> int:
    """The time of a ``(t, record)`` buffer entry (the key the buffers are sorted and searched by)."""
    return sample[0]


def interpolate_pose(samples: list[tuple[int, TransformRecord]], t_ns: int, *,
                     max_gap_ns: int = MAX_POSE_GAP_NS) -> TransformRecord | None:
    """Pose at ``t_ns`` from ``(t, pose)`` samples sorted by t: linear position, slerp rotation.

    :returns: None when ``t_ns`` is outside the samples or the bracketing samples are more than
        ``max_gap_ns`` apart. An exact hit returns that sample (re-stamped).
    """
    if not samples:
        return None
    j = bisect.bisect_left(samples, t_ns, key=_sample_time)
    if j < len(samples) and samples[j][0] == t_ns:
        p = samples[j][1]
        return TransformRecord(t_ns, p.parent_frame, p.child_frame, p.translation_m.copy(), p.rotation_xyzw.copy())
    if j == 0 or j == len(samples):
        return None
    (ta, a), (tb, b) = samples[j - 1], samples[j]
    if tb - ta > max_gap_ns:
        return None
    u = (t_ns - ta) / (tb - ta)
    pos = (1.0 - u) * a.translation_m + u * b.translation_m
    return TransformRecord(t_ns, a.parent_frame, a.child_frame, pos, slerp_xyzw(a.rotation_xyzw, b.rotation_xyzw, u))


def slerp_xyzw(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions ``[x, y, z, w]`` at ``u`` in [0, 1].

    The shorter arc, as ``scipy.spatial.transform.Slerp`` takes it, on Python floats: ~3 us against
    ~17 us with numpy on 4-vectors and ~500 us with scipy for one pair (two poses are interpolated
    for every camera frame).
    """
    ax, ay, az, aw = (float(v) for v in q0)
    bx, by, bz, bw = (float(v) for v in q1)
    na = math.sqrt(ax * ax + ay * ay + az * az + aw * aw)
    nb = math.sqrt(bx * bx + by * by + bz * bz + bw * bw)
    ax, ay, az, aw = ax / na, ay / na, az / na, aw / na
    bx, by, bz, bw = bx / nb, by / nb, bz / nb, bw / nb
    d = ax * bx + ay * by + az * bz + aw * bw
    if d < 0.0:  # the same rotation as -b, along the shorter arc
        bx, by, bz, bw, d = -bx, -by, -bz, -bw, -d
    if d > 0.9999995:  # (nearly) the same rotation: linear is exact to rounding
        wa, wb = 1.0 - u, u
    else:
        th = math.acos(d)
        s = math.sin(th)
        wa, wb = math.sin((1.0 - u) * th) / s, math.sin(u * th) / s
    x, y, z, w = wa * ax + wb * bx, wa * ay + wb * by, wa * az + wb * bz, wa * aw + wb * bw
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array([x / n, y / n, z / n, w / n])


class BundleStream:
    """Iterator over :class:`Bundle`; :attr:`stats` fills as it runs (complete once exhausted)."""

    def __init__(self, source, *, clock: ClockModel, cameras: tuple[str, ...], slop_ns: int,
                 start_ns: int | None, end_ns: int | None, horizon_ns: int, contract: Contract) -> None:
        for cam in cameras:
            if cam not in CAMERA_ROLES:
                raise ValueError(f"unknown camera {cam!r}; expected one of {', '.join(CAMERA_ROLES)}")
        self.stats = SyncStats()
        self._it = self._run(source, clock, tuple(cameras), int(slop_ns), start_ns, end_ns, int(horizon_ns), contract)

    def __iter__(self) -> "BundleStream":
        return self

    def __next__(self) -> Bundle:
        return next(self._it)

    def _run(self, source, clock, cameras, slop_ns, start_ns, end_ns, horizon_ns, contract) -> Iterator[Bundle]:
        c = contract
        image_cam = {c.topic(CAMERA_ROLES[k][0]): k for k in cameras}
        info_cam = {c.topic(CAMERA_ROLES[k][1]): k for k in cameras}
        truth_cam = {c.topic(CAMERA_ROLES[k][2]): k for k in cameras}
        t_lidar, t_drone, t_rig = c.topic(Role.LIDAR), c.topic(Role.VICON_DRONE), c.topic(Role.VICON_RIG)
        t_exp, t_tf = c.topic(Role.RGB_EXPOSURE), c.topic(Role.TF_STATIC)
        topics = [*image_cam, *info_cam, *truth_cam, t_lidar, t_drone, t_rig, t_exp, t_tf]
        lookback = max(horizon_ns, 2 * slop_ns)
        read_start = None if start_ns is None else start_ns - lookback
        read_end = None if end_ns is None else end_ns + horizon_ns
        tf_static: TransformsRecord | None = None
        infos: dict[str, CameraInfoRecord] = {}
        if start_ns is not None:  # latched context from before the window: the first tf, recent infos
            for m in source.iter_decoded([t_tf], None, start_ns):
                tf_static = m.record
                break
            for m in source.iter_decoded(list(info_cam), start_ns - 2_000_000_000, start_ns):
                infos[info_cam[m.raw.topic]] = m.record
            for topic, cam in info_cam.items():  # none in the last 2 s: the recording's first one
                if cam not in infos:
                    for m in source.iter_decoded([topic], None, start_ns):
                        infos[cam] = m.record
                        break
        scans: list[tuple[int, ScanRecord]] = []
        poses: dict[str, list[tuple[int, TransformRecord]]] = {"drone": [], "rig": []}
        exposures: list[tuple[int, ExposureRecord]] = []
        truths: dict[str, dict[int, TruthBoxesRecord]] = {k: {} for k in cameras}
        pending: deque = deque()  # (log_ns, t_ns, camera, topic, record)
        index = {k: 0 for k in cameras}

        def emit(item) -> Bundle:
            log_ns, t_ns, cam, topic, rec = item
            st = self.stats
            st._add("frames", cam)
            scan, scan_dt = None, None
            if scans:
                j = bisect.bisect_left(scans, t_ns, key=_sample_time)
                best = None
                for k in (j - 1, j):
                    if 0 <= k < len(scans) and abs(scans[k][0] - t_ns) <= slop_ns:
                        if best is None or abs(scans[k][0] - t_ns) < abs(scans[best][0] - t_ns):
                            best = k
                if best is not None:
                    scan, scan_dt = scans[best][1], scans[best][0] - t_ns
            if scan is None:
                st._add("without_scan", cam)
            drone = interpolate_pose(poses["drone"], t_ns)
            rig = interpolate_pose(poses["rig"], t_ns)
            if drone is None:
                st._add("without_pose", cam)
            exposure = None
            if cam == "rgb":
                j = bisect.bisect_right(exposures, rec.stamp_ns, key=_sample_time)
                exposure = exposures[j - 1][1] if j else None
                if exposure is None:
                    st._add("without_iso", cam)
            truth = truths[cam].pop(rec.stamp_ns, None)
            if truth is None:
                st._add("without_truth", cam)
            b = Bundle(cam, index[cam], topic, t_ns, rec.stamp_ns, log_ns, rec, scan, scan_dt, drone, rig,
                       exposure.iso if exposure is not None else None, exposure, infos.get(cam), tf_static, truth)
            index[cam] += 1
            return b

        def prune(now_t: int) -> None:
            oldest = pending[0][1] if pending else now_t
            cut = min(oldest, now_t) - lookback - slop_ns
            for buf in (scans, poses["drone"], poses["rig"], exposures):
                k = bisect.bisect_left([x[0] for x in buf], cut)
                if k > 1:
                    del buf[: k - 1]  # keep one before the cut for interpolation / latest exposure
            if pending:
                oldest_stamp = min(p[4].stamp_ns for p in pending)
                for d in truths.values():
                    for s in [s for s in d if s < oldest_stamp - lookback]:
                        del d[s]

        count = 0
        for m in source.iter_decoded(topics, read_start, read_end):
            raw, rec = m.raw, m.record
            topic, log_ns = raw.topic, raw.log_time_ns
            stamp = getattr(rec, "stamp_ns", None)
            t_ns = clock.time_ns(topic, stamp, log_ns)
            if topic in image_cam:
                in_window = (start_ns is None or log_ns >= start_ns) and (end_ns is None or log_ns < end_ns)
                if in_window:
                    pending.append((log_ns, t_ns, image_cam[topic], topic, rec))
            elif topic == t_lidar:
                bisect.insort(scans, (t_ns, rec), key=_sample_time)
            elif topic == t_drone:
                bisect.insort(poses["drone"], (t_ns, rec), key=_sample_time)
            elif topic == t_rig:
                bisect.insort(poses["rig"], (t_ns, rec), key=_sample_time)
            elif topic == t_exp:
                bisect.insort(exposures, (rec.stamp_ns, rec), key=_sample_time)
            elif topic in info_cam:
                infos[info_cam[topic]] = rec
            elif topic in truth_cam:
                truths[truth_cam[topic]][rec.stamp_ns] = rec
            elif topic == t_tf and tf_static is None:
                tf_static = rec
            while pending and pending[0][0] + horizon_ns <= log_ns:
                yield emit(pending.popleft())
            count += 1
            if count % 256 == 0:
                prune(t_ns)
        while pending:
            yield emit(pending.popleft())


def iter_bundles(source, *, clock: ClockModel, cameras: tuple[str, ...] = ("rgb", "thermal"),
                 slop_ns: int = DEFAULT_SLOP_NS, start_ns: int | None = None, end_ns: int | None = None,
                 horizon_ns: int = DEFAULT_HORIZON_NS, contract: Contract | None = None) -> BundleStream:
    """Bundles for every frame of ``cameras`` whose log time is in ``[start_ns, end_ns)``.

    :param source: a :class:`~uav_replay.replay.source.Source`.
    :param clock: maps stamps onto the common clock (see :func:`~uav_replay.replay.clock.estimate_clock`).
    :param slop_ns: largest accepted |scan time - frame time|, ns.
    :param start_ns: / :param end_ns: absolute log-time window, ns; None = open. Context (poses,
        scans, exposures, CameraInfo, tf_static) is read from before ``start_ns`` as needed.
    :param horizon_ns: how much log time to wait after a frame for late partners, ns.
    :returns: a :class:`BundleStream` (iterate it; its ``stats`` holds the unmatched counts).
    """
    contract = contract or getattr(source, "contract", None) or DEFAULT_CONTRACT
    return BundleStream(source, clock=clock, cameras=cameras, slop_ns=slop_ns, start_ns=start_ns, end_ns=end_ns,
                        horizon_ns=horizon_ns, contract=contract)
