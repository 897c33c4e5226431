"""One logging function per entity of the review recording (DESIGN.md section 6).

Every function takes the recording explicitly (``rec=``) and plain numpy values, never a pipeline
object, so the same functions serve ``run``, ``frame`` and tests. Calibration is static; images,
boxes, points and scalars are logged at the time set by :func:`set_frame_time`.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from uav_replay.errors import OutputWriteError
from uav_replay.outputs import PartialLock, hard_exit, why_stalled
from uav_replay.viz import paths

APP_ID = "uav-replay"

# Colours (RGBA) per box class; also used for the 3D points of each estimate source.
COLOURS = {
    paths.CLASS_CANDIDATE: (160, 160, 160, 255),
    paths.CLASS_DETECTION: (40, 220, 60, 255),
    paths.CLASS_TRACK: (255, 200, 0, 255),
    paths.CLASS_TRUTH: (230, 40, 230, 255),
    # B of an A/B review: cool colours no A class uses, so B's boxes read apart over A's image
    paths.CLASS_B_CANDIDATE: (110, 130, 210, 255),
    paths.CLASS_B_DETECTION: (0, 215, 255, 255),
    paths.CLASS_B_TRACK: (190, 120, 255, 255),
}
SOURCE_COLOURS = {"truth": (230, 40, 230, 255), "rgb": (40, 220, 60, 255), "thermal": (255, 110, 30, 255),
                  "fused": (40, 160, 255, 255), "lidar": (255, 255, 255, 255)}
# B's estimates: the same hue per source, paler, so a 3D view and an error plot pair A and B at a glance.
B_SOURCE_COLOURS = {"rgb": (160, 255, 170, 255), "thermal": (255, 200, 150, 255), "fused": (160, 215, 255, 255)}
_CLASS_LABELS = {paths.CLASS_CANDIDATE: "candidate", paths.CLASS_DETECTION: "detection", paths.CLASS_TRACK: "track",
                 paths.CLASS_TRUTH: "truth", paths.CLASS_B_CANDIDATE: "B candidate",
                 paths.CLASS_B_DETECTION: "B detection", paths.CLASS_B_TRACK: "B track"}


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
    ctx = rr.AnnotationContext([rr.ClassDescription(info=rr.AnnotationInfo(id=i, label=label, color=COLOURS[i]))
                                for i, label in _CLASS_LABELS.items()])
    rec.log(paths.RIG, ctx, static=True)
    _log_mask_styling(rec, None, (255, 40, 40, 255))
    for source in ("rgb", "thermal", "fused"):
        for axis in "xyz":
            rec.log(paths.error_path(source, axis), rr.SeriesLines(colors=SOURCE_COLOURS[source],
                                                                    names=f"{source} {axis}"), static=True)
    rec.log(paths.METRIC_ISO, rr.SeriesLines(colors=(200, 200, 200, 255), names="ISO"), static=True)
    # What does not change from frame to frame is static, so the per-frame columns hold only data.
    for modality in paths.CAMERAS:
        for kind in ("candidates", "detection", "track", "truth"):
            rec.log(paths.boxes_path(modality, kind), rr.Boxes2D.from_fields(show_labels=kind == "detection"),
                    static=True)
    rec.log(paths.mask_path(), rr.SegmentationImage.from_fields(opacity=0.35), static=True)
    rec.log(paths.LIDAR_SCAN, rr.Points3D.from_fields(radii=0.02), static=True)
    rec.log(paths.LIDAR_CLUSTERS, rr.Points3D.from_fields(radii=0.06, colors=(255, 80, 80, 255)), static=True)
    rec.log(paths.VICON_DRONE, rr.Points3D.from_fields(radii=0.05, colors=SOURCE_COLOURS["truth"], labels=["VICON"]),
            static=True)
    for source in ("rgb", "thermal", "fused"):
        rec.log(paths.estimate_path(source), rr.Points3D.from_fields(radii=0.05, colors=SOURCE_COLOURS[source]),
                static=True)


def _log_mask_styling(rec: rr.RecordingStream, variant: str | None, colour: tuple[int, int, int, int]) -> None:
    """The thermal mask: background transparent, foreground in ``colour``."""
    rec.log(paths.mask_path(variant), rr.AnnotationContext([
        rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0, 0)),
        rr.AnnotationInfo(id=1, label="foreground", color=colour)]), static=True)
    if variant is not None:
        rec.log(paths.mask_path(variant), rr.SegmentationImage.from_fields(opacity=0.35), static=True)


def log_variant_styling(rec: rr.RecordingStream, variant: str, *, lanes: Sequence[str]) -> None:
    """Static styling of a comparison's (B's) entities: its boxes, mask, estimates, error series
    and one disagreement lane per kind in ``lanes``. A's styling (:func:`log_static_styling`) is logged too."""
    for modality in paths.CAMERAS:
        for kind in paths.B_CLASSES:
            rec.log(paths.boxes_path(modality, kind, variant), rr.Boxes2D.from_fields(show_labels=kind == "detection"),
                    static=True)
    _log_mask_styling(rec, variant, (40, 200, 255, 255))
    for source, colour in B_SOURCE_COLOURS.items():
        for axis in "xyz":
            rec.log(paths.error_path(source, axis, variant), rr.SeriesLines(colors=colour, names=f"B {source} {axis}"),
                    static=True)
        rec.log(paths.estimate_path(source, variant), rr.Points3D.from_fields(radii=0.04, colors=colour), static=True)
    rec.log(paths.modality_path(variant), rr.SeriesLines(colors=(0, 215, 255, 255), names="B modality"), static=True)
    for i, kind in enumerate(lanes):
        rec.log(paths.disagreement_lane_path(kind), rr.SeriesPoints(colors=_SCAN_PALETTE[i % len(_SCAN_PALETTE)],
                                                                     names=kind, markers="circle", marker_sizes=4.0),
                static=True)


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


def log_jpeg(cols: "Columns", modality: str, jpeg: bytes) -> None:
    """A compressed camera frame, logged as-is (never re-encoded)."""
    cols.add(paths.image_path(modality), rr.EncodedImage, blob=jpeg, media_type="image/jpeg")


def log_mono_image(cols: "Columns", modality: str, image_u8: np.ndarray) -> None:
    """A raw 8-bit frame (thermal), logged as a greyscale image."""
    h, w = image_u8.shape[:2]
    log_mono_pixels(cols, modality, np.ascontiguousarray(image_u8).tobytes(), width_px=w, height_px=h)


def log_mono_pixels(cols: "Columns", modality: str, pixels: bytes | memoryview, *, width_px: int,
                    height_px: int) -> None:
    """A raw 8-bit frame given as its ``width_px * height_px`` row-major bytes (a recording's own
    buffer: logged without a copy of its own)."""
    if len(pixels) != width_px * height_px:
        raise ValueError(f"expected {width_px * height_px} bytes for {width_px}x{height_px} px, found {len(pixels)}")
    cols.add(paths.image_path(modality), rr.Image, buffer=pixels,
             format=rr.components.ImageFormat(width=width_px, height=height_px, color_model="L", channel_datatype="U8"))


def log_mask(cols: "Columns", mask: np.ndarray, *, variant: str | None = None) -> None:
    """The thermal binary mask as a segmentation overlay (class 1 = foreground; opacity is static)."""
    h, w = mask.shape[:2]
    cols.add(paths.mask_path(variant), rr.SegmentationImage, buffer=np.ascontiguousarray(mask, np.uint8).tobytes(),
             format=rr.components.ImageFormat(width=w, height=h, channel_datatype="U8"))


def log_boxes(cols: "Columns", modality: str, kind: str, boxes_xyxy_px: np.ndarray, *,
              class_id: int, labels: Sequence[str] | None = None, variant: str | None = None) -> None:
    """Boxes of one kind on a camera image; an empty array shows none from this time on.

    Without ``labels`` no text is drawn (the class colour says what the box is; ``show_labels``
    is static per kind), which keeps overlapping detection / track / truth boxes readable.
    """
    b = np.asarray(boxes_xyxy_px, np.float32).reshape(-1, 4)
    parts = {"centers": (b[:, :2] + b[:, 2:]) / 2, "half_sizes": (b[:, 2:] - b[:, :2]) / 2,
             "class_ids": np.full(len(b), class_id, np.uint16)}
    if labels is not None or kind == "detection":
        parts["labels"] = list(labels or [])
    cols.add_instances(paths.boxes_path(modality, kind, variant), rr.Boxes2D, len(b), **parts)


_SCAN_PALETTE = np.array([(255, 80, 80, 255), (80, 200, 255, 255), (255, 220, 60, 255), (120, 255, 120, 255),
                          (255, 120, 255, 255)], np.uint8)


def log_scan(cols: "Columns", points_lidar_m: np.ndarray, cluster_ids: np.ndarray) -> None:
    """Scan points in the lidar frame, coloured by cluster (-1 = background, grey)."""
    pts = np.asarray(points_lidar_m, np.float32).reshape(-1, 3)
    ids = np.asarray(cluster_ids).reshape(-1)
    colours = np.full((len(pts), 4), (120, 120, 120, 255), np.uint8)
    fg = ids >= 0
    colours[fg] = _SCAN_PALETTE[ids[fg] % len(_SCAN_PALETTE)]
    cols.add_instances(paths.LIDAR_SCAN, rr.Points3D, len(pts), positions=pts, colors=colours)


def log_clusters(cols: "Columns", centres_lidar_m: np.ndarray, labels: Sequence[str]) -> None:
    """Cluster centres with their D and L (labels such as ``"D 4.12 m  L 0.31 m"``); none = empty."""
    c = np.asarray(centres_lidar_m, np.float32).reshape(-1, 3)
    cols.add_instances(paths.LIDAR_CLUSTERS, rr.Points3D, len(c), positions=c, labels=list(labels))


def log_point(cols: "Columns", path: str, position_m: np.ndarray | None) -> None:
    """A current 3D position (truth or an estimate; colour, size and label are static); None = none shown."""
    p = np.zeros((0, 3), np.float32) if position_m is None else np.asarray(position_m, np.float32).reshape(1, 3)
    cols.add_instances(path, rr.Points3D, len(p), positions=p)


def log_trajectory(rec: rr.RecordingStream, path: str, positions_m: np.ndarray, *, source: str,
                   variant: str | None = None) -> None:
    """A whole trajectory as one line strip (static: written once, at the end of a run)."""
    p = np.asarray(positions_m, np.float32).reshape(-1, 3)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) >= 2:
        colour = SOURCE_COLOURS[source] if variant is None else B_SOURCE_COLOURS[source]
        rec.log(path, rr.LineStrips3D([p], colors=colour, radii=0.008), static=True)


def log_scalar(cols: "Columns", path: str, value: float) -> None:
    cols.add(path, rr.Scalars, scalars=float(value))


class Columns:
    """Temporal rows buffered per entity and sent as columns (``send_columns``), not one ``log`` each.

    One ``rec.log`` costs ~0.1-0.4 ms in the SDK whatever it holds, and a frame logs about twenty
    (image, mask, four box kinds, scan, clusters, three points, a dozen scalars); a column of
    hundreds of rows costs about as much as one. That is the difference between the sink taking
    about half of a thermal run's wall time and a small share of it.

    Usage mirrors the SDK: :meth:`set_time`, then :meth:`add` (one instance a row: images,
    scalars) or :meth:`add_instances` (boxes, points: any number a row, zero = none shown).
    Rows carry the ``time`` timeline and, when given, their camera's ``<camera>_frame`` index.
    At most ``max_rows`` rows are held, and ``max_bytes`` of blobs per entity: an image entity
    that reaches it is sent alone (memory stays fixed); :meth:`close` before the recording is closed.

    Why 4 MB: the SDK's file sink spent 5.0 CPU-s per GB of JPEG in 16 MB chunks against 2.1 in
    4 MB ones (1.7 in 2 MB, 2.1 in 1 MB; ``rerun-sdk`` 0.41, ``benchmarks/bench_sink.py``), and in a 300 s
    thermal run the larger chunks' allocations grew the peak RSS: 1.26x the 10 s run's, 1.06x
    with 4 MB ones (``benchmarks/bench_run.py``).

    The SDK encodes and writes on its own threads, and a fast replay (``--passthrough``) produces
    faster than they write: a send that leaves more than ``max_pending_bytes`` of blobs unwritten
    waits (:class:`_SinkWatch`). Without that the backlog grows with the recording's length
    (passthrough of the 60 s default recording peaked at 906 MB; ~420 MB with it). With ``sink``
    (the :class:`FileSink` of ``rec``), a failed file sink is raised as
    :class:`~uav_replay.errors.OutputWriteError` by the next row or send.
    """

    def __init__(self, rec: rr.RecordingStream, *, max_rows: int = 4096, max_bytes: int = 4_000_000,
                 max_pending_bytes: int = 96_000_000, sink: "FileSink | None" = None) -> None:
        self.rec = rec
        self.sink = sink
        self.max_rows = max_rows
        self.max_bytes = max_bytes
        self.max_pending_bytes = max_pending_bytes
        self.sink_waits = 0  # times a send waited for the sink
        self._watch = _SinkWatch(rec, sink)
        self._rows: dict[tuple[str, type, str | None], _Rows] = {}
        self._n = 0
        self._t_ns = 0
        self._modality: str | None = None
        self._frame: int | None = None

    def set_time(self, t_ns: int, *, modality: str | None = None, frame: int | None = None) -> None:
        """Common-clock ``t_ns`` (ns) and, for a camera frame, its modality and frame index."""
        self._t_ns = int(t_ns)
        self._modality, self._frame = (modality, int(frame)) if modality is not None and frame is not None \
            else (None, None)

    def add(self, path: str, archetype: type, **components) -> None:
        """One row of a single-instance archetype (``rr.Image``, ``rr.Scalars``...), one value per component."""
        self._row(path, archetype, None, components)

    def add_instances(self, path: str, archetype: type, n: int, **components) -> None:
        """One row of ``n`` instances (0 = none shown from this time on); every component holds ``n`` values."""
        self._row(path, archetype, int(n), components)

    def _row(self, path: str, archetype: type, n: int | None, components: dict) -> None:
        if self.sink is not None:  # a fault the watch thread found; the name gone (one stat per 0.5 s)
            self.sink.check()
        key = (path, archetype, self._modality)
        rows = self._rows.get(key)
        if rows is None:
            rows = self._rows[key] = _Rows(set(components))
        elif set(components) != rows.names:
            raise ValueError(f"{path}: expected components {sorted(rows.names)} in every row, "
                             f"got {sorted(components)}")
        rows.t_ns.append(self._t_ns)
        rows.frames.append(self._frame if self._frame is not None else 0)
        rows.lengths.append(n)
        for name, value in components.items():
            rows.values.setdefault(name, []).append(value)
            if isinstance(value, _BUFFERS):
                rows.nbytes += memoryview(value).nbytes
        self._n += 1
        if rows.nbytes >= self.max_bytes:  # an image entity: send its chunk alone
            self._send(key, rows)
            self._rows[key] = _Rows(rows.names)
            self._n -= len(rows.t_ns)
            self._sent(rows.nbytes)
        elif self._n >= self.max_rows:
            self.flush()

    def flush(self) -> None:
        """Send every buffered row (one ``send_columns`` per entity, archetype and camera)."""
        nbytes = 0
        for key, rows in self._rows.items():
            if rows.t_ns:
                self._send(key, rows)
                nbytes += rows.nbytes
        self._rows.clear()
        self._n = 0
        self._sent(nbytes)

    def close(self) -> None:
        """:meth:`flush`, then wait until the sink confirmed every row (bounded: a failed file
        sink raises :class:`~uav_replay.errors.OutputWriteError`); :meth:`FileSink.close` then
        finishes the ``.rrd``."""
        self.flush()
        self._watch.join()

    def _sent(self, nbytes: int) -> None:
        if self.sink is not None:
            self.sink.check()
        if nbytes and self._watch.add(nbytes, self.max_pending_bytes):
            self.sink_waits += 1

    def _send(self, key: tuple[str, type, str | None], rows: "_Rows") -> None:
        if self.sink is not None:  # never hand data to a sink known to be dead: the send may block
            self.sink.check()
        path, archetype, modality = key
        stamps = np.asarray(rows.t_ns, np.int64).astype("datetime64[ns]")
        indexes = [rr.TimeColumn(paths.TIMELINE_TIME, timestamp=stamps)]
        if modality is not None:
            timeline = paths.TIMELINE_RGB_FRAME if modality == "rgb" else paths.TIMELINE_THERMAL_FRAME
            indexes.append(rr.TimeColumn(timeline, sequence=np.asarray(rows.frames, np.int64)))
        if rows.lengths[0] is None:  # one instance a row
            columns = archetype.columns(**{name: _blob_column(vals) if isinstance(vals[0], _BUFFERS) else vals
                                           for name, vals in rows.values.items()})
        else:
            columns = archetype.columns(**{name: _concat(vals) for name, vals in rows.values.items()})
            columns = columns.partition(rows.lengths)
        self.rec.send_columns(path, indexes=indexes, columns=columns)


class _SinkWatch:
    """Bounds the SDK's backlog without draining it, and never waits without a bound.

    A thread calls ``rec.flush(timeout_sec=FLUSH_PROBE_S)`` over and over while bytes are
    unconfirmed; each return proves that everything sent before that call is written. A sender
    waits only while more than the bound is unconfirmed, so the sink never runs dry. (Waiting in
    the sender with ``rec.flush()`` itself drained the pipeline at every wait: the main thread
    idled while the sink finished, ~1 s of the 60 s recording's passthrough.) The thread ends when
    it has caught up, so it holds the recording only while there is something to confirm.

    A flush that times out is not a fault by itself (a slow disk): :meth:`FileSink.progress`
    decides from the file's growth. Without a :class:`FileSink` (a gRPC viewer) a sink that
    confirms nothing for ``UNKNOWN_SINK_STALL_S`` is the fault. A fault is raised in the sender.
    """

    def __init__(self, rec: rr.RecordingStream, sink: "FileSink | None" = None) -> None:
        self._rec = rec
        self._sink = sink
        self._cv = threading.Condition()
        self.sent = 0  # blob bytes handed to the SDK
        self.written = 0  # of which confirmed written
        self.fault: OutputWriteError | None = None
        self._thread: threading.Thread | None = None
        self._confirmed_at = time.monotonic()

    def add(self, nbytes: int, max_pending: int) -> bool:
        """Count ``nbytes`` just sent; wait while more than ``max_pending`` are unconfirmed.

        :returns: whether it waited.
        :raises OutputWriteError: the sink failed (found by the watch thread).
        """
        with self._cv:
            self.sent += nbytes
            self._start()
            waited = False
            while self.sent - self.written > max_pending and self.fault is None:
                waited = True
                self._cv.wait(timeout=FLUSH_PROBE_S)  # a timeout: Ctrl-C is seen here too
            self._raise()
            return waited

    def _start(self) -> None:
        if self._thread is None and self.fault is None and self.sent != self.written:
            self._thread = threading.Thread(target=self._run, name="uav-replay-sink-watch", daemon=True)
            self._thread.start()

    def _raise(self) -> None:
        if self.fault is not None:
            if self._sink is not None:
                self._sink.raise_fault()
            raise self.fault

    def _run(self) -> None:
        while True:
            with self._cv:
                mark = self.sent
                if mark == self.written or self.fault is not None:
                    self._thread = None
                    return
            try:
                self._rec.flush(timeout_sec=FLUSH_PROBE_S)  # the GIL is released while it waits
                ok = True
            except RuntimeError:  # "Flush timed out - not all log messages were sent"
                ok = False
            with self._cv:
                if ok:
                    self.written = mark
                    self._confirmed_at = time.monotonic()
                    if self._sink is not None:
                        self._sink.confirmed()
                elif self._sink is not None:
                    self.fault = self._sink.progress()
                elif time.monotonic() - self._confirmed_at > UNKNOWN_SINK_STALL_S:
                    self.fault = OutputWriteError(f"the Rerun sink confirmed nothing for "
                                                  f"{UNKNOWN_SINK_STALL_S:.0f} s; stopped waiting for it")
                self._cv.notify_all()

    def join(self) -> None:
        """Wait until the thread has confirmed everything and let go of the recording.

        :raises OutputWriteError: the sink failed meanwhile.
        """
        while True:
            with self._cv:
                t = self._thread
                self._raise()
            if t is None:
                return
            t.join(timeout=FLUSH_PROBE_S)


FLUSH_PROBE_S = 0.5  # each bounded flush; also how often a waiting sender looks at the sink
UNKNOWN_SINK_STALL_S = 30.0  # a sink with no file to watch (gRPC): this long without a confirmation is a fault
LAST_RESORT_S = 3.0  # a fault not raised in the main thread within this is ended by hard_exit
_ABANDONED: list[rr.RecordingStream] = []  # recordings whose file sink failed: never dropped


def abandoned() -> bool:
    """True when this process holds a recording whose file sink failed.

    rerun-sdk 0.41 blocks forever in the drop (and the disconnect, and an unbounded flush) of such
    a recording, so it is kept referenced here and the process must end with ``os._exit`` (the CLI
    does) instead of letting the interpreter's shutdown drop it.
    """
    return bool(_ABANDONED)


class FileSink:
    """The ``.rrd`` being written: the SDK's file sink on ``OUT.partial`` (locked), watched.

    rerun-sdk 0.41 reports a failed write of its file sink only in its own log (``Failed to write
    log stream to ...: No space left on device (os error 28)``) and then consumes nothing: a flush
    times out (``RuntimeError``), and ``disconnect()``, ``flush()`` without a timeout and dropping
    the recording block forever (measured on a full 20 MB tmpfs: all three still blocked when
    killed after 20-60 s; the GIL is released meanwhile). So every wait here is bounded, progress
    is the file's growth, and a file that did not grow for ``stall_s`` while data was pending is a fault whose
    cause :func:`uav_replay.outputs.why_stalled` finds (name gone, file size limit, free space, a
    probe write's errno). The name is also checked on every send: a removed folder raises no
    error at all (the sink writes on into the unlinked file).

    On a fault the ``.partial`` is removed (on a full disk that frees the space; a prefix without
    the footer is not worth keeping), the recording is abandoned (:func:`abandoned`), and the
    error is raised in the sending thread; if that thread is itself stuck in the SDK (a send into
    the dead sink's full channel), :func:`~uav_replay.outputs.hard_exit` ends the process after
    ``LAST_RESORT_S`` with the same one line.
    """

    def __init__(self, rec: rr.RecordingStream, path: str | Path, blueprint, *, stall_s: float = 3.0,
                 lock: PartialLock | None = None) -> None:
        self.path = Path(path)
        # OutputBusyError while another process writes it; ``lock``: taken earlier by the caller
        self.lock = PartialLock(self.path) if lock is None else lock
        self.partial = self.lock.partial
        self.rec = rec
        self.stall_s = stall_s
        self.fault: OutputWriteError | None = None
        self._raised = False
        self._size = -1
        self._grew_at = time.monotonic()
        self._checked_at = 0.0
        self.left = ""  # what a fault left on disk, in words
        gone = self.lock.gone()  # the lock may have been taken seconds ago (before the check pass)
        try:
            if gone is None:
                rec.save(self.partial, default_blueprint=blueprint)
        except RuntimeError as e:  # "Failed to create file: ..." (the SDK's words, no errno)
            gone = self.lock.gone() or why_stalled(self.partial) or " ".join(str(e).split())
        except BaseException:
            self.lock.discard()
            raise
        if gone is not None:
            raise OutputWriteError(f"cannot write {self.path}: {gone}; {self.lock.discard()}")

    # -- health ------------------------------------------------------------------------------
    def confirmed(self) -> None:
        """A flush returned: everything sent so far is written."""
        self._grew_at = time.monotonic()

    def progress(self) -> OutputWriteError | None:
        """After a flush timed out: None while the file grows (or for ``stall_s``), else the fault."""
        if self.fault is not None:
            return self.fault
        gone = self.lock.gone()
        if gone is not None:
            return self._fail(gone)
        size = os.fstat(self.lock.fd).st_size if self.lock.fd is not None else 0
        now = time.monotonic()
        if size != self._size:
            self._size, self._grew_at = size, now
            return None
        # Not grown over one probe: a visible cause (full, size limit, a refused probe write) is
        # the fault now; without one, a slow disk gets ``stall_s`` before it is called stuck.
        cause = why_stalled(self.partial, self.lock.ident)
        if cause is None and now - self._grew_at < self.stall_s:
            return None
        return self._fail(cause or f"the Rerun file sink wrote nothing for {self.stall_s:.0f} s")

    def check(self) -> None:
        """Raise a fault found by the watch thread; look whether the name is still ours (at most
        every ``FLUSH_PROBE_S``: a send's cost, not a syscall per row)."""
        if self.fault is not None:
            self.raise_fault()
        now = time.monotonic()
        if now - self._checked_at >= FLUSH_PROBE_S:
            self._checked_at = now
            gone = self.lock.gone()
            if gone is not None:
                self._fail(gone)
                self.raise_fault()

    def _fail(self, cause: str) -> OutputWriteError:
        if self.fault is None:
            _ABANDONED.append(self.rec)
            left = self.left = self.lock.discard()
            self.fault = OutputWriteError(f"cannot write {self.path}: {cause}; {left}")
            t = threading.Timer(LAST_RESORT_S, self._last_resort)
            t.daemon = True
            t.start()
        return self.fault

    def _last_resort(self) -> None:
        if not self._raised:
            hard_exit(f"error: {self.fault} (the Rerun SDK did not return)", OutputWriteError.exit_code)

    def raise_fault(self) -> None:
        self._raised = True
        raise self.fault

    # -- the end -----------------------------------------------------------------------------
    def _bounded(self, fn) -> None:
        """``fn()`` (a flush, the disconnect) on a helper thread, watched like the sink's writes."""
        done = threading.Event()
        box: list[BaseException] = []

        def call() -> None:
            try:
                fn()
            except BaseException as e:  # noqa: BLE001 - handed to the waiting thread
                box.append(e)
            finally:
                done.set()

        threading.Thread(target=call, name="uav-replay-sink-close", daemon=True).start()
        while not done.wait(FLUSH_PROBE_S):
            if self.progress() is not None:
                self.raise_fault()
        if box:
            raise box[0]

    def close(self) -> Path:
        """Flush, write the footer (``disconnect``), check the name, rename to the final path.

        :raises OutputWriteError: the sink failed or the folder went away; nothing is under the final name.
        """
        if self.fault is not None:
            self.raise_fault()
        self._size, self._grew_at = -1, time.monotonic()
        self._bounded(self.rec.disconnect)  # flushes, then writes the footer
        gone = self.lock.gone()
        if gone is not None:
            self._fail(gone)
            self.raise_fault()
        return self.lock.commit()

    def abort(self) -> str:
        """Stop writing and remove the ``.partial`` (an error elsewhere); returns what is left."""
        if self.fault is None:
            try:
                self._bounded(self.rec.disconnect)
            except OutputWriteError:
                self._raised = True  # this error is not the one being reported
            except Exception:  # noqa: BLE001 - the error being handled is what the user must see
                pass
        if self.fault is not None:
            return self.left
        return self.lock.discard()


class _Rows:
    __slots__ = ("names", "t_ns", "frames", "lengths", "values", "nbytes")

    def __init__(self, names: set[str]) -> None:
        self.names = names
        self.nbytes = 0  # blob bytes held
        self.t_ns: list[int] = []
        self.frames: list[int] = []
        self.lengths: list[int | None] = []
        self.values: dict[str, list] = {}


_BUFFERS = (bytes, bytearray, memoryview)
_BLOB_TYPE = pa.list_(pa.field("item", pa.uint8(), nullable=False))  # rerun's Blob and ImageBuffer


def _blob_column(values: list) -> pa.ListArray:
    """One row per buffer as a ``list<uint8>`` array built with a single copy (the SDK's own
    conversion copies each buffer, then concatenates them: twice the memory traffic)."""
    lengths = np.fromiter((memoryview(v).nbytes for v in values), np.int64, len(values))
    offsets = np.zeros(len(values) + 1, np.int32)
    np.cumsum(lengths, out=offsets[1:])
    flat = np.frombuffer(b"".join(values), np.uint8)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat), type=_BLOB_TYPE)


def _concat(values: list) -> np.ndarray | list:
    if values and isinstance(values[0], list):  # labels
        return [x for v in values for x in v]
    return np.concatenate([np.asarray(v) for v in values])


def log_frame_note(cols: "Columns", text: str, *, level: str = "INFO") -> None:
    """A line in the check's log at the current frame's time (a frame-level event, such as a box
    that was not localized), batched with the frame's other rows."""
    cols.add(paths.LOG, rr.TextLog, text=text, level=level)


def log_disagreement(cols: "Columns", text: str, kinds: Sequence[str], *, lanes: Sequence[str]) -> None:
    """One A/B disagreement at the frame's time: a log line, and a point on the lane of each of its
    ``kinds`` (lane ``i`` of ``lanes`` at height ``i + 1``, so the kinds do not cover each other)."""
    cols.add(paths.COMPARE_LOG, rr.TextLog, text=text, level="WARN")
    for kind in kinds:
        cols.add(paths.disagreement_lane_path(kind), rr.Scalars, scalars=float(lanes.index(kind) + 1))


def log_text(rec: rr.RecordingStream, text: str, *, level: str = "WARN") -> None:
    """A line of the ``check`` report (or a run event) at the current time."""
    rec.log(paths.LOG, rr.TextLog(text, level=level))


def log_scene_box(rec: rr.RecordingStream, size_m: Sequence[float], origin_m: Sequence[float]) -> None:
    """The hall's outline (static), so the 3D view has a sense of scale."""
    size = np.asarray(size_m, np.float32)
    centre = np.asarray(origin_m, np.float32) + size / 2
    rec.log(paths.SCENE, rr.Boxes3D(centers=[centre], half_sizes=[size / 2], colors=(90, 90, 90, 255), radii=0.01),
            static=True)


def save(rec: rr.RecordingStream, path: str | Path, blueprint, *, lock: PartialLock | None = None) -> FileSink:
    """Stream everything logged from now on into ``path.partial`` (locked) with the blueprint
    embedded; :meth:`FileSink.close` renames it to ``path``.

    :param lock: the :class:`~uav_replay.outputs.PartialLock` of ``path`` if the caller took it
        before its other work (None: taken here).
    :raises OutputBusyError: another process is writing ``path``.
    """
    return FileSink(rec, path, blueprint, lock=lock)
