"""One camera frame with every record matched to it: the unit that ``replay.sync`` emits and
every later stage (the runner, the review logger, the frame dump) consumes.

It holds records only, not decoded images, and knows nothing of how it was matched (slop,
horizon, clock model: :mod:`uav_replay.replay.sync`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uav_replay.schemas.records import (CameraInfoRecord, ExposureRecord, Record, ScanRecord, TransformRecord,
                                        TransformsRecord, TruthBoxesRecord)


@dataclass(frozen=True, slots=True)
class Bundle:
    """One camera frame with everything matched to it.

    :param camera: ``"rgb"`` or ``"thermal"``. :param index: frame number of this camera, from 0.
    :param t_ns: the frame's time on the common clock (the clock model's mode), ns.
    :param frame: the image record (CompressedImageRecord / RawImageRecord; not decoded).
    :param scan: nearest lidar scan with ``|t_scan - t_ns| <= slop``, else None;
        ``scan_dt_ns = t_scan - t_ns``.
    :param T_world_drone: / :param T_world_rig: VICON poses interpolated at ``t_ns``
        (``stamp_ns = t_ns``), None outside VICON coverage or across a VICON gap.
    :param iso: ISO of the exposure in force (RGB only), None when none precedes the frame.
    :param truth: truth boxes whose stamp equals the frame's, None if the recording has none.
    """

    camera: str
    index: int
    topic: str
    t_ns: int
    stamp_ns: int
    log_time_ns: int
    frame: Record = field(repr=False)
    scan: ScanRecord | None = field(repr=False, default=None)
    scan_dt_ns: int | None = None
    T_world_drone: TransformRecord | None = field(repr=False, default=None)
    T_world_rig: TransformRecord | None = field(repr=False, default=None)
    iso: float | None = None
    exposure: ExposureRecord | None = field(repr=False, default=None)
    camera_info: CameraInfoRecord | None = field(repr=False, default=None)
    tf_static: TransformsRecord | None = field(repr=False, default=None)
    truth: TruthBoxesRecord | None = field(repr=False, default=None)
