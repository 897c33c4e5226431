"""Labelled images for the RGB detector: from recordings (VICON projected) or labelled folders.

Two kinds of input, both streamed one frame at a time:

* **A recording that follows the contract** (``.mcap``, or a folder holding ``.mcap`` files).
  The drone's box in each RGB frame is made by projecting its VICON pose through the recorded
  CameraInfo, ``/tf_static`` (``rig -> iphone_optical``) and the VICON rig pose: the 8 corners of
  a box hull around the airframe (:class:`DroneSizeModel`, 0.35 m diagonal x ~0.2 m high) are
  projected and their bounding box, clipped to the image, is the label. The paper hand-labelled
  1000 images; this labels every frame. Frames without the drone in view are negatives. Dark
  frames (ISO at or above 6400) keep their boxes by default: the simulated iPhone's
  auto-exposure keeps the drone visible in them, and calling a visible drone "absent" would teach
  the detector to miss it in dim lit frames too; their noisy backgrounds still serve as hard
  negatives through the trainer's random crops. ``LabelParams(dark_iso=6400)`` makes every dark
  frame a negative instead (an RGB detector that must stay silent when thermal takes over).
* **A folder of labelled images** as LabelImg writes them: YOLO (``name.jpg`` + ``name.txt``,
  lines ``class cx cy w h`` normalised to [0, 1]) or Pascal VOC (``name.xml`` with
  ``<object><bndbox><xmin>..``, pixels). An empty label file is a negative; an image without
  any label file is skipped (not labelled yet).

* **A folder of labelled clips in the Svanström layout** (``Video_V/``, ``Video_IR/``,
  ``labels/``; :mod:`uav_replay.app.clips`): only its :attr:`~uav_replay.app.clips.Split.TRAIN`
  clips, never a held-out one. Labelled frames of the drone clips are positives (every
  ``clip_every``-th); every ``clip_every``-th frame of the bird / airplane / helicopter clips is a
  hard negative (what the detector must not box). Drone-clip frames without a label row are left
  out: the dataset does not say whether the drone is out of view or only unlabelled.

Camera stamps are on the camera's clock; VICON's are on the host clock. The label of a frame is
VICON interpolated at the frame's *host* capture time, mapped by ``camera_clock`` (offset +
drift). Without one, the recording's ``uav_replay.truth`` metadata gives it when present (a
simulated recording), else the recording's own clock fit (:func:`uav_replay.replay.clock.
estimate_clock`, what ``run`` uses) maps the iPhone's stamps to host time.

A frame is labelled once VICON has passed its host time; it waits for its exposure (ISO) and
``/truth`` messages only while VICON is less than ``LabelParams.max_wait_ns`` past it, so a
recording whose exposure topic is missing or of another type still labels every frame (issue
#16: 19 of 396 frames were labelled when the frames waited for an exposure that never came, and
VICON had moved on by the time they were let go). :class:`LabelStats` counts every candidate
frame: labelled with the drone, labelled negative, or skipped, by reason (:data:`SKIP_REASONS`).
"""

from __future__ import annotations

import json
import logging
import xml.etree.ElementTree as ET
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from uav_replay.errors import ReplayError
from uav_replay.geometry import invert_T, make_T
from uav_replay.pipeline.projection import DroneSizeModel, project_drone_box
from uav_replay.pipeline.rgb_train import TrainSample
from uav_replay.schemas.contract import (DEFAULT_CONTRACT, FRAME_IPHONE, FRAME_RIG, SENSOR_IPHONE,
                                         TRUTH_METADATA_NAME, Contract, Role)
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, RawImageRecord,
                                        TransformRecord, TransformsRecord, TruthBoxesRecord)

log = logging.getLogger("uav_replay")

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


@dataclass(frozen=True, slots=True)
class CameraClock:
    """Camera stamp -> host capture time: ``stamp = host + offset + drift_ppm * 1e-6 * (host - t_ref)``."""

    offset_ns: int = 0
    drift_ppm: float = 0.0
    t_ref_ns: int = 0

    def to_host_ns(self, stamp_ns: int) -> int:
        d = int(stamp_ns) - self.offset_ns - self.t_ref_ns  # integer maths: ns since t_ref stay exact
        if self.drift_ppm == 0.0:
            return self.t_ref_ns + d
        return self.t_ref_ns + d - int(round(d * self.drift_ppm * 1e-6 / (1.0 + self.drift_ppm * 1e-6)))


@dataclass(frozen=True, slots=True)
class LabelParams:
    """How frames become labels.

    :param every_n: keep every n-th camera frame (60 Hz neighbours are near duplicates).
    :param dark_iso: frames with ISO at or above this become negatives (None: keep their boxes).
    :param iso_dark: ISO at or above which a frame is flagged ``dark`` (the modality threshold).
    :param min_visible: a drone cut by the image border is labelled when at least this fraction
        of its projected box is inside; below it the frame is skipped (ambiguous), and a drone
        entirely outside makes the frame a negative.
    :param min_box_px: projected boxes smaller than this (either side, px) make the frame skipped.
    :param max_vicon_gap_ns: VICON samples bracketing the frame further apart than this: skipped.
    :param max_pending: frames waiting for the VICON sample after them (bounded buffer; frames
        let go early by it are labelled if VICON still brackets them).
    :param max_wait_ns: once VICON is this far past a frame, the frame is labelled without its
        exposure or truth message (a recording that lacks them, or has them late).
    :param clip_every: every n-th frame of a labelled clip (30 fps neighbours are near copies).
    """

    every_n: int = 1
    dark_iso: float | None = None
    iso_dark: float = 6400.0
    min_visible: float = 0.6
    min_box_px: float = 4.0
    max_vicon_gap_ns: int = 50_000_000
    max_pending: int = 64
    max_wait_ns: int = 500_000_000
    clip_every: int = 3


SKIP_REASONS = {
    "no_calibration": "no CameraInfo or rig -> camera transform yet",
    "no_vicon": "VICON (drone or rig) does not bracket the frame's host time",
    "vicon_gap": "the VICON samples around the frame are more than max_vicon_gap_ns apart",
    "cut_by_border": "the drone is partly outside the image (less than min_visible inside)",
    "too_small": "the projected box is under min_box_px on a side",
}


@dataclass(slots=True)
class LabelStats:
    """What became of the candidate frames (every ``every_n``-th camera frame), per input.

    ``labelled`` frames have the drone's box, ``negatives`` are labelled without it (drone out of
    view, or dark with ``dark_iso``); ``skipped`` counts the rest by reason (:data:`SKIP_REASONS`).
    """

    candidates: int = 0
    labelled: int = 0
    negatives: int = 0
    skipped: dict[str, int] = field(default_factory=dict)

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def summary(self) -> str:
        """``"396 candidates: 390 with the drone, 2 negatives, 4 skipped (cut_by_border 4)"``."""
        n_skip = sum(self.skipped.values())
        why = ", ".join(f"{k} {v}" for k, v in sorted(self.skipped.items()))
        return (f"{self.candidates} candidates: {self.labelled} with the drone, {self.negatives} negatives, "
                f"{n_skip} skipped" + (f" ({why})" if why else ""))


@dataclass(frozen=True, slots=True)
class LabelledFrame:
    """One labelled image.

    :param image: encoded bytes (JPEG/PNG) or a ``(H, W, 3) uint8`` BGR array.
    :param boxes_xyxy_px: ``(N, 4) float64`` drone boxes; ``(0, 4)`` = negative.
    :param source: ``file`` or ``file#frame_index``.
    :param stamp_ns / host_ns: camera stamp and host capture time (recordings only).
    :param iso: exposure ISO of the frame when recorded.
    :param truth_xyxy_px: the recording's own ``/truth`` box for this frame (simulated
        recordings), None when absent or the drone is not visible in it.
    :param truth_occlusion: that truth box's hidden fraction (scene objects, image border).
    """

    image: bytes | np.ndarray = field(repr=False)
    boxes_xyxy_px: np.ndarray
    source: str
    dark: bool = False
    stamp_ns: int | None = None
    host_ns: int | None = None
    iso: float | None = None
    truth_xyxy_px: np.ndarray | None = None
    truth_occlusion: float | None = None

    def to_sample(self) -> TrainSample:
        return TrainSample(self.image, self.boxes_xyxy_px, self.dark, self.source)


# ---------------------------------------------------------------------------------------------
# Recordings


def _iter_decoded(path: Path, topics: list[str], contract: Contract, *, fit_clock: bool
                  ) -> Iterator[tuple[str, Any, Any]]:
    """First ``("", None, (truth_metadata_or_None, clock_model_or_None))``, then ``(topic, record,
    None)`` in log-time order. The clock model is the recording's clock fit, made only when
    ``fit_clock`` and the recording has no truth metadata."""
    from uav_replay.replay.clock import estimate_clock
    from uav_replay.replay.source import open_source

    with open_source(path, contract=contract) as src:
        meta = src.metadata(TRUTH_METADATA_NAME)
        truth = json.loads(meta["json"]) if meta and "json" in meta else None
        model = estimate_clock(src, contract=contract) if fit_clock and truth is None else None
        yield "", None, (truth, model)
        for m in src.iter_decoded(topics=topics):
            yield m.raw.topic, m.record, None


def clock_from_truth(truth: dict[str, Any] | None, sensor: str = SENSOR_IPHONE) -> CameraClock | None:
    """The camera clock a simulated recording's truth metadata states, or None."""
    if not truth or sensor not in truth.get("sensors", {}):
        return None
    s = truth["sensors"][sensor]
    return CameraClock(int(round(float(s.get("offset_ms", 0.0)) * 1e6)), float(s.get("drift_ppm", 0.0)),
                       int(truth.get("t0_ns", 0)))


class _PoseBuffer:
    """The last second of one VICON stream; interpolates linearly (position) and by slerp."""

    def __init__(self, horizon_ns: int = 1_000_000_000) -> None:
        self.samples: deque[TransformRecord] = deque()
        self.horizon_ns = horizon_ns

    def add(self, tf: TransformRecord) -> None:
        if self.samples and tf.stamp_ns <= self.samples[-1].stamp_ns:
            return  # duplicate or reordered: keep the buffer sorted
        self.samples.append(tf)
        while self.samples and self.samples[0].stamp_ns < tf.stamp_ns - self.horizon_ns:
            self.samples.popleft()

    @property
    def latest_ns(self) -> int | None:
        return self.samples[-1].stamp_ns if self.samples else None

    def at(self, t_ns: int, max_gap_ns: int) -> np.ndarray | None:
        """``T_parent_child`` at ``t_ns``, or None when not bracketed within ``max_gap_ns``."""
        from scipy.spatial.transform import Rotation, Slerp

        s = self.samples
        if not s or t_ns < s[0].stamp_ns or t_ns > s[-1].stamp_ns:
            return None
        stamps = np.fromiter((x.stamp_ns for x in s), np.int64, len(s))
        j = int(np.searchsorted(stamps, t_ns, side="left"))
        if stamps[j] == t_ns:
            return make_T(s[j].rotation_xyzw, s[j].translation_m)
        a, b = s[j - 1], s[j]
        if b.stamp_ns - a.stamp_ns > max_gap_ns:
            return None
        u = (t_ns - a.stamp_ns) / (b.stamp_ns - a.stamp_ns)
        rot = Slerp([0.0, 1.0], Rotation.from_quat([a.rotation_xyzw, b.rotation_xyzw]))([u])[0]
        return make_T(rot.as_matrix(), (1 - u) * a.translation_m + u * b.translation_m)


def iter_recording_labels(path: str | Path, *, params: LabelParams = LabelParams(),
                          size: DroneSizeModel | None = None, camera_clock: CameraClock | None = None,
                          contract: Contract = DEFAULT_CONTRACT,
                          stats: LabelStats | None = None) -> Iterator[LabelledFrame]:
    """Label the RGB frames of one recording by projecting VICON; streams (bounded buffers).

    :param size: the drone's hull; None: from the truth metadata when present, else the default.
    :param camera_clock: maps camera stamps to host time; None: from the truth metadata when
        present, else the recording's clock fit (module docstring).
    :param stats: filled with what became of every candidate frame (None: not counted).
    :raises ReplayError: unreadable file, or no CameraInfo / tf_static / VICON in it.
    """
    stats = LabelStats() if stats is None else stats
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"expected a recording at {path}, found no file")
    t_img, t_info, t_exp = contract.topic(Role.RGB_IMAGE), contract.topic(Role.RGB_INFO), contract.topic(Role.RGB_EXPOSURE)
    t_drone, t_rig = contract.topic(Role.VICON_DRONE), contract.topic(Role.VICON_RIG)
    t_tf, t_truth = contract.topic(Role.TF_STATIC), contract.topic(Role.TRUTH_RGB_BOXES)
    stream = _iter_decoded(path, [t_img, t_info, t_exp, t_drone, t_rig, t_tf, t_truth], contract,
                           fit_clock=camera_clock is None)
    try:
        _, _, (truth, model) = next(stream)
    except ReplayError:
        raise
    except Exception as e:  # the mcap reader raises several kinds for a non-MCAP file
        raise ReplayError(f"cannot read {path} as an MCAP recording: {type(e).__name__}: {e}") from None
    if size is None:
        size = DroneSizeModel.from_truth(truth["drone"]) if truth and "drone" in truth else DroneSizeModel()
    if camera_clock is None:
        camera_clock = clock_from_truth(truth)
    if camera_clock is not None:
        to_host = camera_clock.to_host_ns
    elif model is not None:
        def to_host(stamp_ns: int) -> int:
            return model.to_host_ns(SENSOR_IPHONE, stamp_ns)
    else:
        to_host = CameraClock().to_host_ns
    info: CameraInfoRecord | None = None
    T_rig_cam: np.ndarray | None = None
    drone, rig = _PoseBuffer(horizon_ns=4 * params.max_wait_ns + 2_000_000_000), _PoseBuffer(
        horizon_ns=4 * params.max_wait_ns + 2_000_000_000)
    iso_by_stamp: dict[int, float] = {}
    truth_by_stamp: dict[int, Any] = {}  # stamp -> the visible TruthBox, or None
    pending: deque[tuple[int, int, Any]] = deque()  # (index, host_ns, image record)
    index = 0
    n_out = 0

    def emit(idx: int, host_ns: int, img: Any) -> LabelledFrame | None:
        if info is None or T_rig_cam is None:
            stats.skip("no_calibration")
            return None
        T_w_d = drone.at(host_ns, params.max_vicon_gap_ns)
        T_w_r = rig.at(host_ns, params.max_vicon_gap_ns)
        if T_w_d is None or T_w_r is None:
            bracketed = all(b.samples and b.samples[0].stamp_ns <= host_ns <= b.samples[-1].stamp_ns
                            for b in (drone, rig))
            stats.skip("vicon_gap" if bracketed else "no_vicon")
            return None
        iso = iso_by_stamp.get(img.stamp_ns)
        dark = iso is not None and iso >= params.iso_dark
        negative_dark = params.dark_iso is not None and iso is not None and iso >= params.dark_iso
        T_cam_d = invert_T(T_w_r @ T_rig_cam) @ T_w_d
        box, vis = project_drone_box(info.k, info.d, T_cam_d, size, (info.width, info.height))
        if box is not None and vis < params.min_visible:
            stats.skip("cut_by_border")
            return None
        if box is not None and min(box[2] - box[0], box[3] - box[1]) < params.min_box_px:
            stats.skip("too_small")
            return None
        boxes = np.zeros((0, 4)) if (box is None or negative_dark) else box[None]
        if len(boxes):
            stats.labelled += 1
        else:
            stats.negatives += 1
        data = img.data if isinstance(img, CompressedImageRecord) else _raw_to_png(img)
        tb = truth_by_stamp.get(img.stamp_ns)
        return LabelledFrame(data, boxes, f"{path.name}#{idx}", bool(dark), img.stamp_ns, host_ns, iso,
                             None if tb is None else tb.xyxy, None if tb is None else float(tb.occlusion))

    def flush(force: bool) -> Iterator[LabelledFrame]:
        nonlocal n_out
        while pending:
            idx, host_ns, img = pending[0]
            latest = min(x for x in (drone.latest_ns, rig.latest_ns) if x is not None) if (
                drone.latest_ns is not None and rig.latest_ns is not None) else None
            vicon_past = latest is not None and latest >= host_ns
            complete = img.stamp_ns in iso_by_stamp and (truth is None or img.stamp_ns in truth_by_stamp)
            waited = latest is not None and latest >= host_ns + params.max_wait_ns
            calibrated = info is not None and T_rig_cam is not None
            ready = calibrated and vicon_past and (complete or waited)
            if not (ready or force or len(pending) > params.max_pending):
                return
            pending.popleft()
            out = emit(idx, host_ns, img)
            if out is not None:
                n_out += 1
                yield out

    try:
        for topic, rec, _ in stream:
            if topic == t_drone:
                drone.add(rec)
            elif topic == t_rig:
                rig.add(rec)
            elif topic == t_info:
                info = rec
            elif topic == t_exp:
                iso_by_stamp[rec.stamp_ns] = float(rec.iso)
                _trim(iso_by_stamp, 4 * params.max_pending)
            elif topic == t_tf and isinstance(rec, TransformsRecord):
                for tf in rec.transforms:
                    if tf.parent_frame == FRAME_RIG and tf.child_frame == (info.frame_id if info else FRAME_IPHONE):
                        T_rig_cam = make_T(tf.rotation_xyzw, tf.translation_m)
            elif topic == t_truth and isinstance(rec, TruthBoxesRecord):
                vis = [b for b in rec.boxes if b.visible]
                truth_by_stamp[rec.stamp_ns] = vis[0] if vis else None
                _trim(truth_by_stamp, 4 * params.max_pending)
            elif topic == t_img and isinstance(rec, (CompressedImageRecord, RawImageRecord)):
                if index % params.every_n == 0:
                    pending.append((index, to_host(rec.stamp_ns), rec))
                    stats.candidates += 1
                index += 1
            yield from flush(False)
        yield from flush(True)
    finally:
        stream.close()
    if index == 0:
        log.warning("%s: no RGB frames on %s", path, t_img)
    elif info is None or T_rig_cam is None:
        raise ReplayError(f"{path}: expected CameraInfo on {t_info} and rig -> camera in {t_tf}, "
                          f"found {'no CameraInfo' if info is None else 'no rig -> camera transform'}")


def _trim(d: dict, keep: int) -> None:
    while len(d) > keep:
        d.pop(next(iter(d)))


def _raw_to_png(img: RawImageRecord) -> bytes:
    import cv2

    a = img.to_array()
    if a.ndim == 2:
        a = cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
    elif img.encoding.startswith("rgb"):
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    return cv2.imencode(".png", a)[1].tobytes()


# ---------------------------------------------------------------------------------------------
# Labelled folders (LabelImg: YOLO txt or Pascal VOC xml)


def read_yolo_label(text: str, image_wh: tuple[int, int], *, classes: Sequence[int] | None = None) -> np.ndarray:
    """YOLO lines ``class cx cy w h`` (normalised) -> ``(N, 4)`` px boxes; ``classes`` filters."""
    w, h = image_wh
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 5:
            raise ReplayError(f"YOLO label line {n}: expected 'class cx cy w h', found {line.strip()!r}")
        try:
            c, cx, cy, bw, bh = int(float(parts[0])), *map(float, parts[1:])
        except ValueError:
            raise ReplayError(f"YOLO label line {n}: expected numbers 'class cx cy w h', found {line.strip()!r}") from None
        if classes is not None and c not in classes:
            continue
        out.append([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
    return np.asarray(out, np.float64).reshape(-1, 4)


def read_voc_label(text: str, *, names: Sequence[str] | None = None) -> tuple[np.ndarray, tuple[int, int] | None]:
    """Pascal VOC xml -> ``((N, 4) px boxes, (width, height) or None)``; ``names`` filters objects."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ReplayError(f"VOC label: expected XML, found a parse error ({e})") from None
    size = root.find("size")
    wh = None
    if size is not None and size.findtext("width") and size.findtext("height"):
        wh = (int(float(size.findtext("width"))), int(float(size.findtext("height"))))
    out = []
    for obj in root.iter("object"):
        if names is not None and (obj.findtext("name") or "").strip() not in names:
            continue
        bb = obj.find("bndbox")
        if bb is None:
            continue
        try:
            out.append([float(bb.findtext(k)) for k in ("xmin", "ymin", "xmax", "ymax")])
        except (TypeError, ValueError):
            found = {k: bb.findtext(k) for k in ("xmin", "ymin", "xmax", "ymax")}
            raise ReplayError(f"VOC label: expected numbers in <bndbox>, found {found}") from None
    return np.asarray(out, np.float64).reshape(-1, 4), wh


def iter_folder_labels(folder: str | Path, *, classes: Sequence[int] | None = None,
                       names: Sequence[str] | None = None) -> Iterator[LabelledFrame]:
    """Labelled images of a folder (recursive, sorted): YOLO ``.txt`` or VOC ``.xml`` per image.

    :param classes: YOLO class ids that are the drone (None: every class).
    :param names: VOC object names that are the drone (None: every object).
    """
    import cv2

    folder = Path(folder)
    if not folder.is_dir():
        raise ReplayError(f"expected a folder of labelled images at {folder}, found none")
    for img_path in sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
        txt, xml = img_path.with_suffix(".txt"), img_path.with_suffix(".xml")
        if not txt.is_file() and not xml.is_file():
            continue
        data = img_path.read_bytes()
        label = xml if xml.is_file() else txt
        try:
            if xml.is_file():
                boxes, wh = read_voc_label(xml.read_text(encoding="utf-8"), names=names)
            else:
                img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                if img is None:
                    raise ReplayError(f"cannot decode image {img_path}")
                boxes = read_yolo_label(txt.read_text(encoding="utf-8"), (img.shape[1], img.shape[0]), classes=classes)
        except ReplayError as e:  # name the file: the parsers know only the text
            raise ReplayError(f"{label}: {e}") from None
        yield LabelledFrame(data, boxes, str(img_path))


def is_recording(path: Path) -> bool:
    return path.is_file() and path.suffix == ".mcap" or path.is_dir() and any(path.glob("*.mcap"))


def is_clip_folder(path: Path) -> bool:
    """A folder in the Svanström layout (``Video_V/`` or ``Video_IR/`` beside ``labels/``)."""
    from uav_replay.app.clips import MODALITY_DIRS

    return path.is_dir() and any((path / v).is_dir() for v, _ in MODALITY_DIRS.values())


def iter_clip_labels(root: str | Path, *, modality: str = "visible", every: int = 3,
                     stats: LabelStats | None = None) -> Iterator[LabelledFrame]:
    """The training split of a Svanström-layout folder as labelled frames (module docstring):
    JPEG-encoded (quality 95) so a few thousand frames fit in memory.

    :raises ReplayError: no clip folder of that modality, a clip that cannot be read, a label
        file with an unreadable line (named with its line).
    """
    import cv2

    from uav_replay.app.clips import Split, iter_clip, list_clips

    stats = LabelStats() if stats is None else stats
    clips = list_clips(root, modality, split=Split.TRAIN)
    if not clips:
        raise ReplayError(f"expected {modality} training clips under {root}, found none")
    for clip in clips:
        for fr in iter_clip(clip, every=every, labelled_only=not clip.negative):
            stats.candidates += 1
            boxes = fr.drone_boxes_xyxy_px
            if clip.negative:
                stats.negatives += 1
            elif len(boxes):
                stats.labelled += 1
            else:
                stats.skip("no_drone_label")  # only another class labelled in a drone clip
                continue
            data = cv2.imencode(".jpg", fr.image, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
            yield LabelledFrame(data, boxes, f"{clip.name}#{fr.index}")


def iter_labels(paths: Iterable[str | Path], *, params: LabelParams = LabelParams(),
                contract: Contract = DEFAULT_CONTRACT, modality: str = "visible",
                stats: dict[str, LabelStats] | None = None) -> Iterator[LabelledFrame]:
    """Every labelled frame of recordings (``.mcap`` files, folders of them), Svanström-layout
    clip folders (``modality``'s training clips) and labelled image folders.

    :param stats: filled with one :class:`LabelStats` per recording or clip folder, by path.
    """
    stats = {} if stats is None else stats
    for p in map(Path, paths):
        if p.is_file() and p.suffix == ".mcap":
            yield from iter_recording_labels(p, params=params, contract=contract,
                                             stats=stats.setdefault(str(p), LabelStats()))
        elif p.is_dir() and any(p.glob("*.mcap")):
            for f in sorted(p.glob("*.mcap")):
                yield from iter_recording_labels(f, params=params, contract=contract,
                                                 stats=stats.setdefault(str(f), LabelStats()))
        elif is_clip_folder(p):
            yield from iter_clip_labels(p, modality=modality, every=params.clip_every,
                                        stats=stats.setdefault(str(p), LabelStats()))
        elif p.is_dir():
            yield from iter_folder_labels(p)
        else:
            raise ReplayError(f"expected a .mcap recording or a folder of labelled images, found {p}")
