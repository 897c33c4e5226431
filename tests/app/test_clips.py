"""``app.clips``: the Svanström clip layout read in place, the by-clip split, label errors."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import SHARED_DATA
from uav_replay.app.clips import Split, clip_split, iter_clip, list_clips, read_clip_labels
from uav_replay.errors import ReplayError

DATA = SHARED_DATA / "svanstrom-train"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"no reference clips at {DATA}")


def test_split_is_by_clip_number() -> None:
    assert [clip_split("DRONE", n) for n in (1, 2, 3, 4, 5, 7)] == [
        Split.JUDGE, Split.TRAIN, Split.HELD_OUT, Split.TRAIN, Split.JUDGE, Split.HELD_OUT]
    assert [clip_split("BIRD", n) for n in (1, 2, 3, 4, 5, 6)] == [
        Split.JUDGE, Split.JUDGE, Split.TRAIN, Split.HELD_OUT, Split.TRAIN, Split.HELD_OUT]


@needs_data
def test_listing_never_gives_a_judged_clip_and_splits_disjoint() -> None:
    for modality in ("thermal", "visible"):
        train = list_clips(DATA, modality, split=Split.TRAIN)
        held = list_clips(DATA, modality, split=Split.HELD_OUT)
        both = list_clips(DATA, modality)
        assert train and held and {c.name for c in both} == {c.name for c in train} | {c.name for c in held}
        assert not {c.name for c in train} & {c.name for c in held}
        assert all(c.split is not Split.JUDGE for c in both)
        assert any(c.negative for c in held) and any(not c.negative for c in held)


@needs_data
def test_frames_carry_the_csv_boxes() -> None:
    clip = next(c for c in list_clips(DATA, "thermal", split=Split.TRAIN) if not c.negative)
    rows = read_clip_labels(clip.labels)
    frames = list(iter_clip(clip, every=50))
    assert frames and frames[0].image.shape == (256, 320, 3)
    for fr in frames:
        want = np.array([b for _, b in rows.get(fr.index, [])]).reshape(-1, 4)
        np.testing.assert_allclose(fr.boxes_xyxy_px, want)
        assert (fr.drone_boxes_xyxy_px[:, 2:] > fr.drone_boxes_xyxy_px[:, :2]).all()


def test_unreadable_label_line_names_file_and_line(tmp_path) -> None:
    p = tmp_path / "X_LABELS.csv"
    p.write_text("frame,label,x,y,width,height\n0,DRONE,1,2,3,4\n1,DRONE,1,two,3,4\n")
    with pytest.raises(ReplayError, match=r"X_LABELS.csv line 3: expected"):
        read_clip_labels(p)
    p.write_text("frame,x,y\n")
    with pytest.raises(ReplayError, match="line 1: expected the header"):
        read_clip_labels(p)


def test_missing_folder_is_a_replay_error(tmp_path) -> None:
    with pytest.raises(ReplayError, match="expected a folder of clips"):
        list_clips(tmp_path, "visible")
