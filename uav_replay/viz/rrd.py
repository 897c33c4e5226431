"""One logging function per entity of the review recording (DESIGN.md section 6).

Every function takes the recording explicitly (``rec=``) and plain numpy values, never a pipeline
object, so the same functions serve ``run``, ``frame`` and tests. Calibration is static; images,
boxes, points and scalars are logged at the time set by :func:`set_frame_time`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr

from uav_replay.viz import paths

APP_ID = "uav-replay"

# Colours (RGBA) per box class; also used for the 3D points of each estimate source.
COLOURS = {
    paths.CLASS_CANDIDATE: (160, 160, 160, 255),
    paths.CLASS_DETECTION: (40, 220, 60, 255),
    paths.CLASS_TRACK: (255, 200, 0, 255),
    paths.CLASS_TRUTH: (230, 40, 230, 255),
}
SOURCE_COLOURS = {"truth": (230, 40, 230, 255), "rgb": (40, 220, 60, 255), "thermal": (255, 110, 30, 255),
                  "fused": (40, 160, 255, 255), "lidar": (255, 255, 255, 255)}


def new_recording(recording_id: str) -> rr.RecordingStream:
    """A recording stream that is not the global default (library code never uses the global one)."""
    return rr.RecordingStream(APP_ID, recording_id=recording_id)


def set_frame_time(rec: rr.RecordingStream, t_ns: int, *, modality: str | None = None, frame: int | None = None) -> None:
    """Set the common-clock ``time`` (ns, exact) and, for a camera frame, its ``<modality>_frame`` index."""
    rec.set_time(paths.TIMELINE_TIME, timestamp=np.datetime64(int(t_ns), "ns"))
    if modality is not None and frame is not None:
        timeline = paths.TIMELINE_RGB_FRAME if modality == "rgb" else paths.TIMELINE_THERMAL_FRAME
        rec.set_time(timeline, sequence=int(frame))


def log_static_styling(rec: rr.RecordingStream) -> None:
    """World axes, box classes, series colours: logged once, static."""
    rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    ctx = rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=paths.CLASS_CANDIDATE, label="candidate", color=COLOURS[0])),
        rr.ClassDescription(info=rr.AnnotationInfo(id=paths.CLASS_DETECTION, label="detection", color=COLOURS[1])),
        rr.ClassDescription(info=rr.AnnotationInfo(id=paths.CLASS_TRACK, label="track", color=COLOURS[2])),
        rr.ClassDescription(info=rr.AnnotationInfo(id=paths.CLASS_TRUTH, label="truth", color=COLOURS[3])),
    ])
    rec.log(paths.RIG, ctx, static=True)
    # The thermal mask: background transparent, foreground red.
    rec.log(paths.mask_path(), rr.AnnotationContext([
        rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
        rr.AnnotationInfo(id=1, label="foreground", color=(255, 40, 40, 255))]), static=True)
    for source in ("rgb", "thermal", "fused"):
        for axis in "xyz":
            rec.log(paths.error_path(source, axis), rr.SeriesLines(colors=SOURCE_COLOURS[source],
                                                                    names=f"{source} {axis}"), static=True)
    rec.log(paths.METRIC_ISO, rr.SeriesLines(colors=(200, 200, 200, 255), names="ISO"), static=True)


def log_rig_pose(rec: rr.RecordingStream, T_world_rig: np.ndarray, *, static: bool = True) -> None:
    """The rig in the world (VICON ``/vicon/rig/rig``); the rig is fixed, so static by default."""
    rec.log(paths.RIG, rr.Transform3D(translation=T_world_rig[:3, 3], mat3x3=T_world_rig[:3, :3]), static=static)


def log_camera_calibration(rec: rr.RecordingStream, modality: str, *, K: np.ndarray, width_px: int,
                           height_px: int, T_rig_cam: np.ndarray) -> None:
    """Pinhole + extrinsics of one camera so its image sits in the 3D world (static)."""
    path = paths.camera_path(modality)
    rec.log(path, rr.Transform3D(translation=T_rig_cam[:3, 3], mat3x3=T_rig_cam[:3, :3]), static=True)
    rec.log(paths.image_path(modality), rr.Pinhole(image_from_camera=K, width=width_px, height=height_px,
                                                    camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.6),
            static=True)


def log_lidar_mount(rec: rr.RecordingStream, T_rig_lidar: np.ndarray) -> None:
    rec.log(paths.LIDAR, rr.Transform3D(translation=T_rig_lidar[:3, 3], mat3x3=T_rig_lidar[:3, :3]), static=True)


def log_jpeg(rec: rr.RecordingStream, modality: str, jpeg: bytes) -> None:
    """A compressed camera frame, logged as-is (never re-encoded)."""
    rec.log(paths.image_path(modality), rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))


def log_mono_image(rec: rr.RecordingStream, modality: str, image_u8: np.ndarray) -> None:
    """A raw 8-bit frame (thermal), logged as a greyscale image."""
    rec.log(paths.image_path(modality), rr.Image(image_u8, color_model="L"))


def log_mask(rec: rr.RecordingStream, mask: np.ndarray | None) -> None:
    """The thermal binary mask as a segmentation overlay (class 1 = foreground)."""
    if mask is None:
        rec.log(paths.mask_path(), rr.Clear(recursive=False))
        return
    rec.log(paths.mask_path(), rr.SegmentationImage(mask.astype(np.uint8), opacity=0.35))


def log_boxes(rec: rr.RecordingStream, modality: str, kind: str, boxes_xyxy_px: np.ndarray, *,
              class_id: int, labels: Sequence[str] | None = None) -> None:
    """Boxes of one kind on a camera image; an empty array clears them for this time.

    Without ``labels`` no text is drawn (the class colour says what the box is), which keeps
    overlapping detection / track / truth boxes readable.
    """
    boxes = np.asarray(boxes_xyxy_px, np.float32).reshape(-1, 4)
    path = paths.boxes_path(modality, kind)
    if len(boxes) == 0:
        rec.log(path, rr.Clear(recursive=False))
        return
    rec.log(path, rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY, class_ids=[class_id] * len(boxes),
                             labels=list(labels) if labels is not None else None,
                             show_labels=labels is not None))


def log_scan(rec: rr.RecordingStream, points_lidar_m: np.ndarray, cluster_ids: np.ndarray) -> None:
    """Scan points in the lidar frame, coloured by cluster (-1 = background, grey)."""
    pts = np.asarray(points_lidar_m, np.float32).reshape(-1, 3)
    ids = np.asarray(cluster_ids).reshape(-1)
    colours = np.full((len(pts), 4), (120, 120, 120, 255), np.uint8)
    palette = np.array([(255, 80, 80, 255), (80, 200, 255, 255), (255, 220, 60, 255), (120, 255, 120, 255),
                        (255, 120, 255, 255)], np.uint8)
    fg = ids >= 0
    colours[fg] = palette[ids[fg] % len(palette)]
    rec.log(paths.LIDAR_SCAN, rr.Points3D(pts, colors=colours, radii=0.02))


def log_clusters(rec: rr.RecordingStream, centres_lidar_m: np.ndarray, labels: Sequence[str]) -> None:
    """Cluster centres with their D and L (labels such as ``"D 4.12 m  L 0.31 m"``)."""
    c = np.asarray(centres_lidar_m, np.float32).reshape(-1, 3)
    if len(c) == 0:
        rec.log(paths.LIDAR_CLUSTERS, rr.Clear(recursive=False))
        return
    rec.log(paths.LIDAR_CLUSTERS, rr.Points3D(c, radii=0.06, labels=list(labels), colors=(255, 80, 80, 255)))


def log_point(rec: rr.RecordingStream, path: str, position_m: np.ndarray | None, *, source: str,
              label: str | None = None) -> None:
    """A current 3D position (truth or an estimate); None clears it for this time."""
    if position_m is None:
        rec.log(path, rr.Clear(recursive=False))
        return
    rec.log(path, rr.Points3D([np.asarray(position_m, np.float32)], radii=0.05, colors=SOURCE_COLOURS[source],
                              labels=[label] if label else None))


def log_trajectory(rec: rr.RecordingStream, path: str, positions_m: np.ndarray, *, source: str) -> None:
    """A whole trajectory as one line strip (static: written once, at the end of a run)."""
    p = np.asarray(positions_m, np.float32).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) >= 2:
        rec.log(path, rr.LineStrips3D([p], colors=SOURCE_COLOURS[source], radii=0.008), static=True)


def log_scalar(rec: rr.RecordingStream, path: str, value: float) -> None:
    rec.log(path, rr.Scalars(float(value)))


class ScalarColumns:
    """Scalar samples buffered per (entity, camera) and sent as columns (``send_columns``).

    One ``rec.log`` per scalar costs ~0.1-0.3 ms in the SDK (a dozen a frame: error x/y/z, ISO,
    modality, stage latencies); a column of hundreds of rows costs about the same as one. Rows carry
    the ``time`` timeline and their camera's ``<camera>_frame`` index. At most ``max_rows`` rows are
    held (memory stays fixed); call :meth:`flush` before the recording is closed.
    """

    def __init__(self, rec: rr.RecordingStream, *, max_rows: int = 2048) -> None:
        self.rec = rec
        self.max_rows = max_rows
        self._rows: dict[tuple[str, str | None], tuple[list[int], list[int], list[float]]] = {}
        self._n = 0

    def add(self, path: str, t_ns: int, value: float, *, modality: str | None = None, frame: int | None = None) -> None:
        """One sample at common-clock ``t_ns`` (ns); ``modality`` / ``frame`` set its frame timeline."""
        key = (path, modality if frame is not None else None)
        rows = self._rows.get(key)
        if rows is None:
            rows = self._rows[key] = ([], [], [])
        rows[0].append(int(t_ns))
        rows[1].append(int(frame) if frame is not None else 0)
        rows[2].append(float(value))
        self._n += 1
        if self._n >= self.max_rows:
            self.flush()

    def flush(self) -> None:
        """Send every buffered row (one ``send_columns`` per entity and camera)."""
        for (path, modality), (t_ns, frames, values) in self._rows.items():
            if not t_ns:
                continue
            stamps = np.asarray(t_ns, np.int64).astype("datetime64[ns]")
            indexes = [rr.TimeColumn(paths.TIMELINE_TIME, timestamp=stamps)]
            if modality is not None:
                timeline = paths.TIMELINE_RGB_FRAME if modality == "rgb" else paths.TIMELINE_THERMAL_FRAME
                indexes.append(rr.TimeColumn(timeline, sequence=np.asarray(frames, np.int64)))
            self.rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values)))
        self._rows.clear()
        self._n = 0


def log_text(rec: rr.RecordingStream, text: str, *, level: str = "WARN") -> None:
    """A line of the ``check`` report (or a run event) at the current time."""
    rec.log(paths.LOG, rr.TextLog(text, level=level))


def log_scene_box(rec: rr.RecordingStream, size_m: Sequence[float], origin_m: Sequence[float]) -> None:
    """The hall's outline (static), so the 3D view has a sense of scale."""
    size = np.asarray(size_m, np.float32)
    centre = np.asarray(origin_m, np.float32) + size / 2
    rec.log(paths.SCENE, rr.Boxes3D(centers=[centre], half_sizes=[size / 2], colors=(90, 90, 90, 255), radii=0.01),
            static=True)


def save(rec: rr.RecordingStream, path: str | Path, blueprint) -> None:
    """Stream everything logged from now on into ``path`` with the blueprint embedded."""
    rec.save(path, default_blueprint=blueprint)
