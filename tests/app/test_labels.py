"""Labelled samples: VICON projected through a recording's calibration, and LabelImg folders."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from uav_replay.app.labels import (CameraClock, DroneSizeModel, LabelParams, clock_from_truth, iter_folder_labels,
                                   iter_labels, iter_recording_labels, project_drone_box, read_voc_label,
                                   read_yolo_label)
from uav_replay.errors import ReplayError
from uav_replay.geometry import R_BODY_OPTICAL, intrinsics_from_fov, make_T
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import FRAME_IPHONE, FRAME_RIG, Role
from uav_replay.schemas.records import (CameraInfoRecord, CompressedImageRecord, ExposureRecord, TransformRecord,
                                        TransformsRecord)

W, H = 1920, 1080
K = intrinsics_from_fov(W, H, np.deg2rad(67.0))
T0 = 1_700_000_000_000_000_000
CUBE = DroneSizeModel(diagonal_m=2 * np.sqrt(2) * 0.2, rotor_radius_m=0.0, top_z_m=0.1, bottom_z_m=-0.1,
                      gear_half_length_m=0.2, gear_half_width_m=0.2)  # hull = box +-0.2 x +-0.2 x +-0.1 m


def test_projected_box_of_a_known_hull() -> None:
    """A 0.4 x 0.4 x 0.2 m hull 10 m straight ahead: its near face (9.8 m) spans the box."""
    T_cam_drone = make_T(R_BODY_OPTICAL.T, [0.0, 0.0, 10.0])  # drone x axis along the optical axis
    box, vis = project_drone_box(K, np.zeros(5), T_cam_drone, CUBE, (W, H))
    fx = K[0, 0]
    expect = [W / 2 - fx * 0.2 / 9.8, H / 2 - fx * 0.1 / 9.8, W / 2 + fx * 0.2 / 9.8, H / 2 + fx * 0.1 / 9.8]
    np.testing.assert_allclose(box, expect, atol=1e-6)
    assert vis == 1.0
    # Cut by the left border: near face (9.8 m) gives the left edge, far face (10.2 m) the right.
    X = (W / 2) / fx * 10.0
    T_left = make_T(R_BODY_OPTICAL.T, [-X, 0.0, 10.0])
    box, vis = project_drone_box(K, np.zeros(5), T_left, CUBE, (W, H))
    left, right = W / 2 + fx * (-X - 0.2) / 9.8, W / 2 + fx * (-X + 0.2) / 10.2
    np.testing.assert_allclose(box, [0.0, expect[1], right, expect[3]], atol=1e-6)
    assert vis == pytest.approx(right / (right - left), abs=1e-9) and 0.3 < vis < 0.7
    assert project_drone_box(K, np.zeros(5), make_T(np.eye(3), [0, 0, -3.0]), CUBE, (W, H)) == (None, 0.0)


def test_phantom_hull_dimensions() -> None:
    pts = DroneSizeModel().corners_m()
    ext = pts.max(axis=0) - pts.min(axis=0)
    np.testing.assert_allclose(ext, [0.35 / np.sqrt(2) + 0.24, 0.35 / np.sqrt(2) + 0.24, 0.188], atol=1e-3)
    m = DroneSizeModel.from_truth({"diagonal_m": 0.35, "length_m": 0.5, "height_m": 0.2})
    assert m.rotor_radius_m == pytest.approx(0.25 - 0.35 / (2 * np.sqrt(2))) and m.height_m == pytest.approx(0.2)


def test_camera_clock_inverts_offset_and_drift() -> None:
    c = CameraClock(offset_ns=35_000_000, drift_ppm=20.0, t_ref_ns=T0)
    host = T0 + 10_000_000_000
    stamp = host + 35_000_000 + int(20e-6 * 10_000_000_000)
    assert c.to_host_ns(stamp) == host
    truth = {"t0_ns": T0, "sensors": {"iphone": {"offset_ms": 35.0, "drift_ppm": 20.0}}}
    assert clock_from_truth(truth) == c
    assert clock_from_truth({}) is None


def _tiny_jpeg() -> bytes:
    return cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))[1].tobytes()


def _write_recording(path: Path, *, offset_ns: int, iso_dark_from: int) -> list[tuple[int, np.ndarray]]:
    """1 s: drone flying +y at 2 m/s, 8 m ahead; camera frames at 30 Hz stamped ``offset_ns`` late.

    Returns ``(host capture ns, expected box)`` for every frame.
    """
    T_rig_cam = make_T(R_BODY_OPTICAL, [0.0, 0.0, 0.0])
    T_world_rig = make_T(np.eye(3), [0.0, 0.0, 1.2])
    jpeg = _tiny_jpeg()
    msgs = []  # (log_time, role, record)
    msgs.append((T0, Role.TF_STATIC, TransformsRecord((TransformRecord(
        T0, FRAME_RIG, FRAME_IPHONE, T_rig_cam[:3, 3], np.array([0.5, -0.5, 0.5, -0.5])),))))
    msgs.append((T0, Role.RGB_INFO, CameraInfoRecord(T0 + offset_ns, FRAME_IPHONE, W, H, K, np.zeros(5))))

    def drone_pos(t_ns: int) -> np.ndarray:
        return np.array([8.0, -1.0 + 2.0 * (t_ns - T0) / 1e9, 1.3])

    for i in range(101):
        t = T0 + i * 10_000_000
        msgs.append((t + 1_000_000, Role.VICON_DRONE, TransformRecord(t, "world", "phantom", drone_pos(t),
                                                                      np.array([0, 0, 0, 1.0]))))
        msgs.append((t + 1_000_000, Role.VICON_RIG, TransformRecord(t, "world", "rig", T_world_rig[:3, 3],
                                                                    np.array([0, 0, 0, 1.0]))))
    expected = []
    for i in range(1, 29):
        host = T0 + i * 33_333_333
        stamp = host + offset_ns
        iso = 8000.0 if i >= iso_dark_from else 100.0
        msgs.append((host + 12_000_000, Role.RGB_IMAGE, CompressedImageRecord(stamp, FRAME_IPHONE, "jpeg", jpeg)))
        msgs.append((host + 12_000_000, Role.RGB_EXPOSURE, ExposureRecord(stamp, FRAME_IPHONE, iso, 0.01)))
        T_cam_drone = np.linalg.inv(T_world_rig @ T_rig_cam) @ make_T(np.eye(3), drone_pos(host))
        expected.append((host, project_drone_box(K, np.zeros(5), T_cam_drone, DroneSizeModel(), (W, H))[0]))
    msgs.sort(key=lambda m: m[0])
    with RecordingWriter(path) as w:
        for log_ns, role, rec in msgs:
            w.write(role, rec, log_time_ns=log_ns)
    return expected


def test_vicon_labels_follow_the_camera_clock(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    expected = _write_recording(path, offset_ns=35_000_000, iso_dark_from=25)
    clock = CameraClock(offset_ns=35_000_000)
    frames = list(iter_recording_labels(path, camera_clock=clock, params=LabelParams(dark_iso=6400.0)))
    assert len(frames) == 28
    for fr, (host, box) in zip(frames, expected):
        assert fr.host_ns == host and fr.image == _tiny_jpeg()
        if fr.iso >= 6400:
            assert fr.dark and fr.boxes_xyxy_px.shape == (0, 4)  # dark frames are negatives
        else:
            np.testing.assert_allclose(fr.boxes_xyxy_px[0], box, atol=0.05)
    assert sum(f.dark for f in frames) == 4
    # Ignoring the 35 ms offset shifts every box by 2 m/s * 35 ms = 7 cm ~ 12 px at 8 m.
    naive = list(iter_recording_labels(path, camera_clock=CameraClock()))  # default: dark frames keep their boxes
    assert all(len(f.boxes_xyxy_px) == 1 for f in naive) and sum(f.dark for f in naive) == 4
    shift = np.array([naive[i].boxes_xyxy_px[0, 0] - expected[i][1][0] for i in range(5)])
    fx = K[0, 0]
    np.testing.assert_allclose(-shift, fx * 0.07 / 7.8, rtol=0.08)
    # No clock given and no truth metadata: the recording's clock fit (log time - stamp, its
    # 12 ms transport latency unknown to it) recovers most of the offset.
    fitted = list(iter_recording_labels(path))
    residual = np.array([fitted[i].boxes_xyxy_px[0, 0] - expected[i][1][0] for i in range(5)])
    assert np.abs(residual).max() < 0.5 * np.abs(shift).min()
    # every_n keeps every n-th frame
    assert [f.source for f in iter_recording_labels(path, params=LabelParams(every_n=10), camera_clock=clock)] == \
        ["rec.mcap#0", "rec.mcap#10", "rec.mcap#20"]


def test_folders_in_yolo_and_voc(tmp_path: Path) -> None:
    img = np.zeros((100, 200, 3), np.uint8)
    cv2.imwrite(str(tmp_path / "a.jpg"), img)
    (tmp_path / "a.txt").write_text("0 0.5 0.5 0.2 0.4\n1 0.1 0.1 0.1 0.1\n")
    cv2.imwrite(str(tmp_path / "b.png"), img)
    (tmp_path / "b.txt").write_text("")  # negative
    cv2.imwrite(str(tmp_path / "c.jpg"), img)  # not labelled yet: skipped
    sub = tmp_path / "voc"
    sub.mkdir()
    cv2.imwrite(str(sub / "d.jpg"), img)
    (sub / "d.xml").write_text(
        "<annotation><filename>d.jpg</filename><size><width>200</width><height>100</height><depth>3</depth></size>"
        "<object><name>drone</name><bndbox><xmin>10</xmin><ymin>20</ymin><xmax>50</xmax><ymax>60</ymax></bndbox>"
        "</object><object><name>bird</name><bndbox><xmin>1</xmin><ymin>2</ymin><xmax>3</xmax><ymax>4</ymax>"
        "</bndbox></object></annotation>")
    frames = {Path(f.source).name: f for f in iter_folder_labels(tmp_path, classes=[0], names=["drone"])}
    assert sorted(frames) == ["a.jpg", "b.png", "d.jpg"]
    np.testing.assert_allclose(frames["a.jpg"].boxes_xyxy_px, [[80, 30, 120, 70]])
    assert frames["b.png"].boxes_xyxy_px.shape == (0, 4)
    np.testing.assert_allclose(frames["d.jpg"].boxes_xyxy_px, [[10, 20, 50, 60]])
    assert frames["a.jpg"].to_sample().image == (tmp_path / "a.jpg").read_bytes()
    all_classes = list(iter_labels([tmp_path]))
    assert sum(len(f.boxes_xyxy_px) for f in all_classes) == 4  # no filter: both YOLO classes, both VOC objects


def test_label_errors(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match="class cx cy w h"):
        read_yolo_label("0 0.5 0.5\n", (10, 10))
    with pytest.raises(ReplayError, match="expected XML"):
        read_voc_label("<annotation>")
    boxes, wh = read_voc_label("<annotation><size><width>4</width><height>3</height></size></annotation>")
    assert boxes.shape == (0, 4) and wh == (4, 3)
    with pytest.raises(ReplayError, match="expected numbers"):
        read_yolo_label("0 0.5 half 0.1 0.1\n", (10, 10))
    with pytest.raises(ReplayError, match="expected numbers in <bndbox>"):
        read_voc_label("<annotation><object><bndbox><xmin>a</xmin></bndbox></object></annotation>")
    folder = tmp_path / "labelled"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.jpg"), np.zeros((8, 8, 3), np.uint8))
    (folder / "a.txt").write_text("0 0.5 0.5 0.2 0.2\n0 0.5\n")
    with pytest.raises(ReplayError, match=r"a\.txt: YOLO label line 2"):
        list(iter_folder_labels(folder))
    with pytest.raises(ReplayError, match="expected a .mcap recording or a folder"):
        list(iter_labels([tmp_path / "missing.txt"]))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(ReplayError):
        list(iter_recording_labels(bad))


def test_vicon_labels_match_the_simulators_truth_boxes(tmp_path: Path) -> None:
    """On a simulated recording (clock offset, drift, latency jitter, drops), labels made from
    VICON + CameraInfo + tf_static land within a few px of ``/truth/iphone/boxes``."""
    from uav_replay.app.simulate import load_scenario, simulate_to_file

    cfg = tmp_path / "fast.toml"
    cfg.write_text("[rgb]\nrate_hz = 15.0\n\n[thermal]\nrate_hz = 5.0\n")  # fewer frames, same geometry
    path = tmp_path / "sim.mcap"
    simulate_to_file(path, load_scenario("default", cfg), seed=31, duration_s=2.0)
    frames = list(iter_labels([path]))
    compared = [f for f in frames if f.truth_xyxy_px is not None and len(f.boxes_xyxy_px)]
    assert len(compared) >= 20
    err = np.array([f.boxes_xyxy_px[0] - f.truth_xyxy_px for f in compared])
    assert np.abs(err).max() < 4.0, np.abs(err).max(axis=0)
    assert np.abs(err.mean(axis=0)).max() < 1.0
    # Without the truth metadata's camera clock (35 ms offset), labels lag the drone.
    lagged = list(iter_recording_labels(path, camera_clock=CameraClock()))
    lag = np.array([f.boxes_xyxy_px[0] - f.truth_xyxy_px for f in lagged if f.truth_xyxy_px is not None
                    and len(f.boxes_xyxy_px)])
    assert np.abs(lag).max() > 2 * np.abs(err).max()


def test_a_recording_without_truth_metadata_or_exposure_labels_every_usable_frame(tmp_path: Path) -> None:
    """Issue #16: another rig's recording (no simulator truth metadata, its exposure topic of a
    type that is not decoded) labelled 20 of 399 frames: the frames waited for an ISO that never
    came, and VICON had moved on when they were let go. Now every usable frame is labelled, on
    the camera clock the recording's clock fit gives, and the skipped ones are counted by reason."""
    from tests.helpers import copy_without
    from uav_replay.app.labels import LabelStats
    from uav_replay.app.simulate import load_scenario, simulate_to_file

    cfg = tmp_path / "fast.toml"
    cfg.write_text("[rgb]\nrate_hz = 15.0\n\n[thermal]\nrate_hz = 5.0\n")
    sim = tmp_path / "sim.mcap"
    simulate_to_file(sim, load_scenario("default", cfg), seed=32, duration_s=4.0)
    foreign = copy_without(sim, tmp_path / "foreign.mcap", drop_topics=["/iphone/exposure"], metadata=False)
    stats = LabelStats()
    frames = list(iter_recording_labels(foreign, stats=stats))
    assert stats.candidates == 60 and len(frames) == stats.labelled + stats.negatives
    assert len(frames) >= 0.9 * stats.candidates, stats.summary()
    assert sum(stats.skipped.values()) == stats.candidates - len(frames)
    assert set(stats.skipped) <= {"no_calibration", "no_vicon", "vicon_gap", "cut_by_border", "too_small"}
    err = np.array([f.boxes_xyxy_px[0] - f.truth_xyxy_px for f in frames
                    if f.truth_xyxy_px is not None and len(f.boxes_xyxy_px)])
    assert len(err) >= 30 and np.abs(err).max() < 6.0, np.abs(err).max(axis=0)  # the clock fit's camera clock
    assert f"{stats.candidates} candidates: {stats.labelled} with the drone" in stats.summary()


def test_skip_reasons_are_counted(tmp_path: Path) -> None:
    from uav_replay.app.labels import LabelStats

    path = tmp_path / "rec.mcap"
    _write_recording(path, offset_ns=0, iso_dark_from=99)
    stats = LabelStats()
    assert list(iter_recording_labels(path, params=LabelParams(min_box_px=500.0), stats=stats)) == []
    assert stats.candidates == 28 and stats.skipped == {"too_small": 28}
    stats = LabelStats()
    out = list(iter_recording_labels(path, params=LabelParams(max_vicon_gap_ns=1), stats=stats))
    assert stats.skipped == {"vicon_gap": 28 - len(out)} and stats.skipped["vicon_gap"] > 20


def _write_clip(path: Path, n: int) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (64, 48))
    for i in range(n):
        w.write(np.full((48, 64, 3), 20 * i, np.uint8))
    w.release()


def test_clip_folders_give_the_training_split_only(tmp_path: Path) -> None:
    """A Svanström-layout folder: labelled frames of training drone clips, every frame of the
    training negative clips as negatives; never a held-out clip (V_DRONE_003, V_BIRD_004)."""
    from uav_replay.app.labels import LabelStats, iter_clip_labels

    (tmp_path / "Video_V").mkdir()
    (tmp_path / "labels" / "V").mkdir(parents=True)
    for name in ("V_DRONE_002", "V_DRONE_003", "V_BIRD_003", "V_BIRD_004"):
        _write_clip(tmp_path / "Video_V" / f"{name}.mp4", 6)
    rows = "frame,label,x,y,width,height\n0,DRONE,1,2,10,8\n2,DRONE,3,4,10,8\n3,BIRD,5,5,4,4\n"
    for name in ("V_DRONE_002", "V_DRONE_003"):
        (tmp_path / "labels" / "V" / f"{name}_LABELS.csv").write_text(rows)
    (tmp_path / "labels" / "V" / "V_BIRD_003_LABELS.csv").write_text("frame,label,x,y,width,height\n1,BIRD,5,5,4,4\n")
    stats: dict = {}
    frames = list(iter_labels([tmp_path], params=LabelParams(clip_every=1), stats=stats))
    assert [f.source for f in frames] == ["V_BIRD_003#" + str(i) for i in range(6)] + [
        "V_DRONE_002#0", "V_DRONE_002#2"]
    assert all(len(f.boxes_xyxy_px) == 0 for f in frames[:6])
    np.testing.assert_allclose(frames[6].boxes_xyxy_px, [[1, 2, 11, 10]])
    st = stats[str(tmp_path)]
    assert (st.candidates, st.labelled, st.negatives, st.skipped) == (9, 2, 6, {"no_drone_label": 1})
    assert cv2.imdecode(np.frombuffer(frames[0].image, np.uint8), cv2.IMREAD_COLOR).shape == (48, 64, 3)
    # An unreadable label line names the file and the line.
    (tmp_path / "labels" / "V" / "V_DRONE_002_LABELS.csv").write_text(rows + "4,DRONE,x,1,2,3\n")
    with pytest.raises(ReplayError, match=r"V_DRONE_002_LABELS.csv line 5"):
        list(iter_clip_labels(tmp_path, every=1, stats=LabelStats()))
    with pytest.raises(ReplayError, match="expected a folder of clips"):
        list(iter_clip_labels(tmp_path, modality="thermal"))
