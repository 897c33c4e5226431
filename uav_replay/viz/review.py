"""Log a run's :class:`~uav_replay.pipeline.frame.FrameResult` stream into a Rerun recording.

One function per thing logged, called in order by :func:`log_frame`; ``run`` and ``frame`` share
them, so the single-frame ``.rrd`` of ``frame`` holds exactly what ``run`` logged for that frame.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from uav_replay.pipeline.disagree import KINDS as DISAGREEMENT_KINDS
from uav_replay.pipeline.disagree import Disagreement
from uav_replay.pipeline.frame import FrameResult, RigCalibration
from uav_replay.schemas.records import CompressedImageRecord, RawImageRecord
from uav_replay.viz import paths, rrd


class ReviewLogger:
    """Stateful logger for one run: static calibration once, then every frame.

    :param images: log camera images (False = boxes and trajectories only: a tiny ``.rrd``).
    :param sink: the recording's :class:`~uav_replay.viz.rrd.FileSink` (None: another sink).
    :param variant: the name of an A/B review's second setting (B): this logger then logs only
        what B computes (boxes in B's colours over A's image, mask, estimates, errors, modality,
        latencies) under B's paths (:mod:`uav_replay.viz.paths`), into A's logger's ``cols``;
        images, truth, lidar and calibration are A's logger's.

    Per-frame data is buffered and sent as columns (:class:`uav_replay.viz.rrd.Columns`, far cheaper
    than one ``log`` per entity per frame); :meth:`finish` sends the rest and must be called.
    An empty box / cluster set is logged (as a row of none) only when something was shown before:
    what the viewer displays at any time is the same, the row per empty entity per frame is not.
    """

    def __init__(self, rec, rig: RigCalibration, *, images: bool = True, sink: rrd.FileSink | None = None,
                 variant: str | None = None, cols: rrd.Columns | None = None) -> None:
        if variant is not None and cols is None:
            raise ValueError("a variant's logger writes into A's columns: expected cols")
        self.rec = rec
        self.rig = rig
        self.images = images
        self.variant = variant
        # sink: its write faults are raised by the logging calls
        self.cols = cols if cols is not None else rrd.Columns(rec, sink=sink)
        self._owns_cols = cols is None
        self._shown: set[str] = set()  # entities whose latest logged value is non-empty
        self._static_done: set[str] = set()
        self._rig_done = False
        self.truth_track: list[np.ndarray] = []
        self.tracks: dict[str, list[np.ndarray]] = {"rgb": [], "thermal": [], "fused": []}
        if variant is not None:
            rrd.log_variant_styling(rec, variant, lanes=DISAGREEMENT_KINDS)
            return
        rrd.log_static_styling(rec)
        rrd.log_scene_box(rec, (10.0, 8.0, 4.0), (0.0, -4.0, 0.0))

    def log_static(self, fr: FrameResult) -> None:
        """Calibration of this frame's camera (and the rig / lidar mount), once each."""
        calib = self.rig.calibration(fr.camera)
        if fr.camera not in self._static_done and calib is not None:
            rrd.log_camera_calibration(self.rec, fr.camera, K=calib.K, width_px=calib.width, height_px=calib.height,
                                       T_rig_cam=calib.T_rig_cam)
            self._static_done.add(fr.camera)
        if not self._rig_done and fr.bundle.T_world_rig is not None:
            from uav_replay.geometry import make_T

            T = make_T(fr.bundle.T_world_rig.rotation_xyzw, fr.bundle.T_world_rig.translation_m)
            rrd.log_rig_pose(self.rec, T)
            if self.rig.T_rig_lidar is not None:
                rrd.log_lidar_mount(self.rec, self.rig.T_rig_lidar)
            self._rig_done = True

    def log_image(self, fr: FrameResult) -> None:
        frame = fr.bundle.frame
        if not self.images:
            return
        if isinstance(frame, CompressedImageRecord):
            rrd.log_jpeg(self.cols, fr.camera, frame.data)
        elif isinstance(frame, RawImageRecord):
            if frame.encoding in ("mono8", "8UC1") and frame.step == frame.width:  # the recording's bytes as they are
                rrd.log_mono_pixels(self.cols, fr.camera, frame.data, width_px=frame.width, height_px=frame.height)
                return
            img = frame.to_array()
            rrd.log_mono_image(self.cols, fr.camera, img if img.ndim == 2 else img[..., 0])

    def _changed(self, path: str, empty: bool) -> bool:
        """Whether an (empty or not) value at ``path`` needs logging: empty only after a non-empty one."""
        if not empty:
            self._shown.add(path)
            return True
        if path in self._shown:
            self._shown.discard(path)
            return True
        return False

    def _boxes(self, fr: FrameResult, kind: str, boxes, *, class_id: int, labels) -> None:
        boxes = np.zeros((0, 4)) if boxes is None else np.asarray(boxes).reshape(-1, 4)
        if self.variant is not None:
            class_id = paths.B_CLASSES[kind]
        if self._changed(paths.boxes_path(fr.camera, kind, self.variant), len(boxes) == 0):
            rrd.log_boxes(self.cols, fr.camera, kind, boxes, class_id=class_id, labels=labels, variant=self.variant)

    def log_boxes(self, fr: FrameResult) -> None:
        # Only the chosen detection carries text (its score); candidates, the track prediction and
        # the truth box are told apart by their class colour, so overlapping boxes stay readable.
        who = f"{fr.camera}" if self.variant is None else f"B {fr.camera}"
        self._boxes(fr, "candidates", fr.candidates_xyxy_px, class_id=paths.CLASS_CANDIDATE, labels=None)
        self._boxes(fr, "detection", fr.detection_xyxy_px, class_id=paths.CLASS_DETECTION,
                    labels=[f"{who} {fr.detection_score:.2f}"] if fr.detection_xyxy_px is not None else None)
        trk = fr.track.predicted_box_xyxy_px if fr.track is not None else None
        self._boxes(fr, "track", trk, class_id=paths.CLASS_TRACK, labels=None)
        if self.variant is None:  # the truth is A's to draw
            self._boxes(fr, "truth", fr.truth_xyxy_px, class_id=paths.CLASS_TRUTH, labels=None)

    def log_mask(self, fr: FrameResult) -> None:
        if fr.camera != "thermal" or fr.thermal is None or not self.images:
            return
        th = fr.thermal
        x1, y1, x2, y2 = (int(v) for v in th.roi_xyxy_px)
        calib = self.rig.calibration("thermal")
        h, w = (calib.height, calib.width) if calib is not None else (y2, x2)
        full = np.zeros((h, w), np.uint8)
        full[y1:y2, x1:x2] = th.mask[: y2 - y1, : x2 - x1]
        rrd.log_mask(self.cols, full, variant=self.variant)

    def log_lidar(self, fr: FrameResult) -> None:
        if fr.lidar is None or not fr.lidar_is_new:
            return
        lf = fr.lidar
        rrd.log_scan(self.cols, lf.points_lidar_m, lf.cluster_ids)
        cl = lf.result.clusters
        if self._changed(paths.LIDAR_CLUSTERS, len(cl) == 0):
            rrd.log_clusters(self.cols, np.array([c.centre_lidar_m for c in cl]).reshape(-1, 3),
                             [f"D {c.mean_range_m:.2f} m  L {c.length_m:.2f} m  N {c.n_points}" for c in cl])

    def log_positions(self, fr: FrameResult) -> None:
        if fr.truth_m is not None and self.variant is None:
            rrd.log_point(self.cols, paths.VICON_DRONE, fr.truth_m)
            if fr.camera == self.rig.cameras[0]:
                self.truth_track.append(fr.truth_m)
        if fr.position_m is not None:
            rrd.log_point(self.cols, paths.estimate_path(fr.camera, self.variant), fr.position_m)
            self.tracks[fr.camera].append(fr.position_m)
        if fr.fused_m is not None:
            rrd.log_point(self.cols, paths.estimate_path("fused", self.variant), fr.fused_m)
            self.tracks["fused"].append(fr.fused_m)

    def _scalar(self, path: str, value: float) -> None:
        rrd.log_scalar(self.cols, path, value)

    def log_metrics(self, fr: FrameResult) -> None:
        if fr.truth_m is not None:
            for source, p in ((fr.camera, fr.position_m), ("fused", fr.fused_m)):
                if p is not None:
                    for i, ax in enumerate("xyz"):
                        self._scalar(paths.error_path(source, ax, self.variant), float(p[i] - fr.truth_m[i]))
        if fr.camera == "rgb" and fr.bundle.iso is not None and self.variant is None:
            self._scalar(paths.METRIC_ISO, fr.bundle.iso)
        if fr.modality is not None:
            self._scalar(paths.modality_path(self.variant), 0.0 if fr.modality.modality == "rgb" else 1.0)
        for stage, ms in fr.latency_ms.items():
            self._scalar(paths.latency_path(stage, self.variant), ms)
        if fr.verifier_probability is not None:
            self._scalar(paths.verifier_path(fr.camera, self.variant), fr.verifier_probability)

    def log_frame(self, fr: FrameResult) -> None:
        """Everything of one frame, at its common-clock time and camera frame index."""
        if self.variant is None:
            self.log_static(fr)
        self.cols.set_time(fr.t_ns, modality=fr.camera, frame=fr.index)
        if self.variant is None:
            self.log_image(fr)
            self.log_lidar(fr)
        self.log_boxes(fr)
        self.log_mask(fr)
        self.log_positions(fr)
        self.log_metrics(fr)
        if fr.not_localized is not None:
            # the reason first: a narrow log view shows the start of the line
            who = "" if self.variant is None else f" [{self.variant}]"
            rrd.log_frame_note(self.cols, f"box not localized ({fr.not_localized}){who}: {fr.camera} frame {fr.index}")

    def log_disagreement(self, d: Disagreement) -> None:
        """An A/B disagreement, at the frame's time (set by this frame's :meth:`log_frame`)."""
        rrd.log_disagreement(self.cols, d.text(), d.kinds, lanes=DISAGREEMENT_KINDS)

    def log_problems(self, problems: Iterable[dict[str, Any]], t0_ns: int) -> None:
        """The ``check`` problems as TextLog entries at their times."""
        for p in problems:
            t_ns = p.get("t_ns")
            if t_ns is None:
                t_ns = t0_ns + int(float(p.get("t_s") or 0.0) * 1e9)
            rrd.set_frame_time(self.rec, int(t_ns))
            level = "ERROR" if p.get("fails") else "WARN"
            rrd.log_text(self.rec, f"[{p.get('kind')}] {p.get('topic')}: {p.get('message')}", level=level)

    def finish(self) -> None:
        """Buffered rows, then whole trajectories as static line strips (truth and each estimate).

        Returns once the sink has confirmed every row (``Columns.close``): the recording may then
        be dropped, which finishes its ``.rrd``. A variant's logger does not close A's columns:
        finish it before A's."""
        if self._owns_cols:
            self.cols.close()
            rrd.log_trajectory(self.rec, paths.VICON_TRAJECTORY, np.array(self.truth_track), source="truth")
        for source, pts in self.tracks.items():
            rrd.log_trajectory(self.rec, paths.estimate_trajectory_path(source, self.variant), np.array(pts),
                               source=source, variant=self.variant)
