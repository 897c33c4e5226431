"""Labelled video clips of real drones (the Svanström layout), read frame by frame, and the
project's held-out split of them.

Layout (``../shared/data/svanstrom-train/``, the public drone-detection dataset of Svanström,
Englund and Alonso-Fernandez, 2021)::

    Video_IR/IR_DRONE_001.mp4   Video_V/V_BIRD_003.mp4   ...   (H.264; cv2.VideoCapture reads them)
    labels/IR/IR_DRONE_001_LABELS.csv                          frame,label,x,y,width,height

``frame`` is 0-based; ``x, y`` the box's top-left corner and ``width, height`` its size, px; a frame
without a row has no labelled object. Labels are ``DRONE``, ``BIRD``, ``AIRPLANE``, ``HELICOPTER``.

**The split is by clip, never by frame**: neighbouring frames of one clip are near copies, so a
detector tuned on some frames of a clip and scored on others is scored on what it has seen. A
clip is *held out* (never trained or tuned on, reported first) when it is a drone clip whose
number ``n`` has ``n % 4 == 3``, or a negative clip (bird, airplane, helicopter) with an even
number. The dataset's own quarter that is not shared (drone clips with ``n % 4 == 1``, negatives
001-002) is how the project is judged and must never be used at all, wherever it is found:
:func:`clip_split` refuses it.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from uav_replay.errors import ReplayError
from uav_replay.pipeline.rgb_train import TrainSample

CLIP_DT_S = 1 / 30  # the Svanström clips are 30 fps
MODALITY_DIRS = {"thermal": ("Video_IR", "IR"), "visible": ("Video_V", "V")}
CLASSES = ("DRONE", "BIRD", "AIRPLANE", "HELICOPTER")
_NAME = re.compile(r"^(IR|V)_(DRONE|BIRD|AIRPLANE|HELICOPTER)_(\d+)$")


class Split(str, Enum):
    """Which use a clip may be put to."""

    TRAIN = "train"        # training and tuning
    HELD_OUT = "held_out"  # reported, never trained or tuned on
    JUDGE = "judge"        # the dataset's unshared quarter: never read


@dataclass(frozen=True, slots=True)
class Clip:
    """One clip: its video, its label file and what its name says.

    :param modality: ``"thermal"`` or ``"visible"``. :param kind: ``DRONE`` or a negative class.
    :param number: the clip's number in its kind (``IR_DRONE_017`` -> 17).
    """

    name: str
    video: Path
    labels: Path | None
    modality: str
    kind: str
    number: int

    @property
    def split(self) -> Split:
        return clip_split(self.kind, self.number)

    @property
    def negative(self) -> bool:
        """A clip of something that is not a drone (bird, airplane, helicopter)."""
        return self.kind != "DRONE"


@dataclass(slots=True)
class ClipFrame:
    """One frame of a clip and its labelled objects.

    :param image: ``(H, W, 3)`` uint8 BGR as decoded (thermal clips are grey stored in 3 channels).
    :param boxes_xyxy_px: ``(N, 4)`` float64 ``[x1, y1, x2, y2]`` px; ``labels``: their classes.
    """

    clip: str
    index: int
    image: np.ndarray = field(repr=False)
    boxes_xyxy_px: np.ndarray
    labels: tuple[str, ...]

    @property
    def drone_boxes_xyxy_px(self) -> np.ndarray:
        """``(K, 4)`` the boxes labelled ``DRONE``."""
        keep = [i for i, lab in enumerate(self.labels) if lab == "DRONE"]
        return self.boxes_xyxy_px[keep].reshape(-1, 4)

    def to_sample(self) -> TrainSample:
        """The frame as a detector sample: its drone boxes only, so a bird, an airplane or a
        helicopter frame is a negative (a hard one: the thing the detector must not box)."""
        return TrainSample(self.image, self.drone_boxes_xyxy_px, False, f"{self.clip}#{self.index}")


def clip_split(kind: str, number: int) -> Split:
    """The split a clip belongs to (module docstring): by clip kind and number only."""
    if kind == "DRONE":
        return {1: Split.JUDGE, 3: Split.HELD_OUT}.get(number % 4, Split.TRAIN)
    if number <= 2:
        return Split.JUDGE
    return Split.HELD_OUT if number % 2 == 0 else Split.TRAIN


def list_clips(root: str | Path, modality: str, *, split: Split | None = None,
               kinds: tuple[str, ...] = CLASSES) -> list[Clip]:
    """The clips of one modality under ``root``, sorted by name; never a :attr:`Split.JUDGE` one.

    :param split: only this split (None: train and held-out).
    :raises ReplayError: ``root`` lacks the modality's video folder.
    """
    if modality not in MODALITY_DIRS:
        raise ValueError(f"expected modality in {', '.join(MODALITY_DIRS)}, found {modality!r}")
    vdir, ldir = MODALITY_DIRS[modality]
    videos = Path(root) / vdir
    if not videos.is_dir():
        raise ReplayError(f"expected a folder of clips at {videos}, found none")
    out = []
    for video in sorted(videos.glob("*.mp4")):
        m = _NAME.match(video.stem)
        if m is None or m.group(2) not in kinds:
            continue
        clip = Clip(video.stem, video, None, modality, m.group(2), int(m.group(3)))
        if clip.split is Split.JUDGE or (split is not None and clip.split is not split):
            continue
        labels = Path(root) / "labels" / ldir / f"{video.stem}_LABELS.csv"
        out.append(Clip(clip.name, video, labels if labels.is_file() else None, modality, clip.kind, clip.number))
    return out


def read_clip_labels(path: str | Path) -> dict[int, list[tuple[str, np.ndarray]]]:
    """``{frame: [(label, [x1, y1, x2, y2] px), ...]}`` from a ``frame,label,x,y,width,height`` CSV.

    :raises ReplayError: a missing column or an unreadable row, naming the file and line.
    """
    path = Path(path)
    out: dict[int, list[tuple[str, np.ndarray]]] = {}
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows, None)
        want = ["frame", "label", "x", "y", "width", "height"]
        if header is None or [h.strip().lower() for h in header[:6]] != want:
            raise ReplayError(f"{path} line 1: expected the header {','.join(want)}, found {header!r}")
        for line, row in enumerate(rows, start=2):
            if not row:
                continue
            try:
                frame, label = int(row[0]), row[1].strip().upper()
                x, y, w, h = (float(v) for v in row[2:6])
            except (ValueError, IndexError):
                raise ReplayError(f"{path} line {line}: expected 'frame,label,x,y,width,height', "
                                  f"found {','.join(row)!r}") from None
            if w <= 0 or h <= 0 or label not in CLASSES:
                raise ReplayError(f"{path} line {line}: expected a positive size and a label in "
                                  f"{', '.join(CLASSES)}, found {','.join(row)!r}")
            out.setdefault(frame, []).append((label, np.array([x, y, x + w, y + h])))
    return out


def iter_clip(clip: Clip, *, every: int = 1, labelled_only: bool = False) -> Iterator[ClipFrame]:
    """The clip's frames in order with their labelled boxes (streamed: one frame in memory).

    :param every: yield every N-th frame. :param labelled_only: skip frames without a label row.
    :raises ReplayError: the video cannot be opened, or its labels cannot be read.
    """
    if every < 1:
        raise ValueError(f"expected every >= 1, found {every}")
    labels = read_clip_labels(clip.labels) if clip.labels is not None else {}
    cap = cv2.VideoCapture(str(clip.video))
    if not cap.isOpened():
        raise ReplayError(f"cannot open the clip {clip.video} as a video")
    try:
        index = 0
        while True:
            ok, image = cap.read()
            if not ok:
                break
            rows = labels.get(index, [])
            if index % every == 0 and (rows or not labelled_only):
                boxes = np.array([b for _, b in rows], float).reshape(-1, 4)
                yield ClipFrame(clip.name, index, image, boxes, tuple(lab for lab, _ in rows))
            index += 1
    finally:
        cap.release()
