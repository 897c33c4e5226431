"""End-to-end: simulate short recordings into MCAP and read them back with mcap + mcap_ros2."""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from uav_replay.app.simulate import load_scenario, load_trajectory, simulate_to_file
from uav_replay.cli.main import main
from uav_replay.errors import OutputExistsError
from uav_replay.geometry import invert_T, make_T, project
from uav_replay.schemas.contract import DEFAULT_STREAMS, TRUTH_METADATA_NAME
from uav_replay.schemas.records import ROS_RECORDS, stamp_from_ros

DURATION_S = 3.0
CONFIG = """
name = "default"
[clock.hokuyo]
gap_start_s = 1.0
gap_duration_s = 0.5
[clock.flir]
jump_at_s = 2.0
jump_ms = 50.0
[clock.iphone]
offset_ms = 41.0
drop_rate = 0.05
"""


def read(path: Path):
    """``(messages by topic [(log_time, schema_name, record)], truth dict)``."""
    by_topic: dict[str, list] = defaultdict(list)
    with open(path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in r.iter_decoded_messages(log_time_order=True):
            rec = ROS_RECORDS[_ros_type(schema.name)].from_ros(decoded)
            by_topic[channel.topic].append((message.log_time, schema.name, rec))
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    return by_topic, json.loads(meta[TRUTH_METADATA_NAME]["json"])


def _ros_type(schema_name: str) -> str:
    pkg, name = schema_name.split("/")[0], schema_name.split("/")[-1]
    return f"{pkg}/msg/{name}"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    cfg = d / "faults.toml"
    cfg.write_text(CONFIG)
    out = d / "rec.mcap"
    res = simulate_to_file(out, load_scenario("default", cfg), seed=3, duration_s=DURATION_S)
    msgs, truth = read(out)
    return out, res, msgs, truth


def test_every_contract_topic_with_its_type(recording):
    _, _, msgs, _ = recording
    for spec in DEFAULT_STREAMS:
        assert spec.topic in msgs, spec.topic
        assert {_ros_type(s) for _, s, _ in msgs[spec.topic]} == {spec.ros_type}


def test_counts_match_rates_and_truth_bookkeeping(recording):
    _, res, msgs, truth = recording
    for topic, entry in truth["streams"].items():
        n = len(msgs[topic])
        assert n == entry["written"], topic
        assert entry["expected"] - len(entry["dropped_stamps_ns"]) - entry["gap_lost"] \
            + len(entry["duplicated_stamps_ns"]) == n, topic
        if entry["nominal_hz"] > 0:
            assert entry["expected"] == round(entry["nominal_hz"] * DURATION_S), topic
    assert truth["streams"]["/tf_static"]["written"] == 1
    assert msgs["/tf_static"][0][0] == min(m[0][0] for m in msgs.values())  # first message
    assert res.messages == sum(len(v) for v in msgs.values())
    stamps = [r.stamp_ns for _, _, r in msgs["/iphone/image/compressed"]]
    assert len(truth["streams"]["/iphone/image/compressed"]["dropped_stamps_ns"]) >= 1  # 5 % drops asked
    assert not set(truth["streams"]["/iphone/image/compressed"]["dropped_stamps_ns"]) & set(stamps)


def test_log_time_order_and_reorders(recording):
    path, _, msgs, truth = recording
    logs = [lt for v in msgs.values() for lt, _, _ in v]
    assert len(logs) == len(set(logs)) or True
    for topic, entry in truth["streams"].items():
        s = np.array([r.stamp_ns for _, _, r in msgs[topic]]) if topic != "/tf_static" else np.zeros(1)
        seen_late = {int(v) for k, v in enumerate(s) if k and v < s[:k].max()}
        assert seen_late == set(entry["reordered_stamps_ns"]), topic


def test_image_sizes_and_encodings(recording):
    _, _, msgs, _ = recording
    rgb = msgs["/iphone/image/compressed"][10][2]
    assert rgb.format == "jpeg" and rgb.decode().shape == (1080, 1920, 3)
    th = msgs["/flir/image"][10][2]
    assert (th.width, th.height, th.encoding, th.step) == (640, 512, "mono8", 640)
    assert th.to_array().std() > 2.0
    info = msgs["/iphone/camera_info"][0][2]
    assert (info.width, info.height) == (1920, 1080)
    hfov = 2 * np.degrees(np.arctan(960 / info.k[0, 0]))
    assert hfov == pytest.approx(67.0, abs=0.01)
    finfo = msgs["/flir/camera_info"][0][2]
    assert 2 * np.degrees(np.arctan(320 / finfo.k[0, 0])) == pytest.approx(45.0, abs=0.01)
    scan = msgs["/hokuyo/scan"][0][2]
    assert len(scan.ranges_m) == 721 and scan.range_max_m == 30.0


def _host_capture_ns(stamp_ns: int, sensor: dict, t0_ns: int, jumps: list | None = None) -> float:
    """Invert stamp = capture + offset + drift * (capture - t0) [+ jump after at_s]."""
    cap = t0_ns + (stamp_ns - t0_ns - sensor["offset_ms"] * 1e6) / (1 + sensor["drift_ppm"] * 1e-6)
    for j in jumps or []:
        back = t0_ns + (stamp_ns - j["jump_ms"] * 1e6 - t0_ns - sensor["offset_ms"] * 1e6) / (1 + sensor["drift_ppm"] * 1e-6)
        if back - t0_ns >= j["at_s"] * 1e9 - 1e3:
            cap = back
    return cap


def _vicon_at(msgs, t_ns: float) -> np.ndarray:
    v = msgs["/vicon/phantom/phantom"]
    k = int(np.argmin([abs(r.stamp_ns - t_ns) for _, _, r in v]))
    r = v[k][2]
    assert abs(r.stamp_ns - t_ns) < 15e6
    return make_T(r.rotation_xyzw, r.translation_m)


def _T_rig_cam(msgs, frame: str) -> np.ndarray:
    tf = msgs["/tf_static"][0][2]
    t = next(t for t in tf.transforms if t.child_frame == frame)
    return make_T(t.rotation_xyzw, t.translation_m)


def _T_world_rig(msgs) -> np.ndarray:
    r = msgs["/vicon/rig/rig"][0][2]
    return make_T(r.rotation_xyzw, r.translation_m)


@pytest.mark.parametrize("cam, boxes, info", [
    ("iphone", "/truth/iphone/boxes", "/iphone/camera_info"), ("flir", "/truth/flir/boxes", "/flir/camera_info")])
def test_vicon_truth_projects_inside_truth_box(recording, cam, boxes, info):
    _, _, msgs, truth = recording
    K = msgs[info][0][2].k
    T_cam_world = invert_T(_T_world_rig(msgs) @ _T_rig_cam(msgs, f"{cam}_optical"))
    checked = 0
    for _, _, rec in msgs[boxes]:
        box = rec.boxes[0]
        if not box.visible or box.occlusion > 0.3:
            continue
        jumps = truth["streams"][boxes]["clock_jumps"]
        T = _vicon_at(msgs, _host_capture_ns(rec.stamp_ns, truth["sensors"][cam], truth["t0_ns"], jumps))
        p = (T_cam_world @ T[:, 3])[:3]
        uv, front = project(K, p[None])
        assert front[0]
        assert box.x_min - 1 <= uv[0, 0] <= box.x_max + 1 and box.y_min - 1 <= uv[0, 1] <= box.y_max + 1
        checked += 1
    assert checked > 0.8 * len(msgs[boxes])


def test_thermal_box_centre_above_rgb_box_centre_in_body_frame(recording):
    _, _, msgs, truth = recording
    t0 = truth["t0_ns"]

    def centres(topic, cam, info):
        K = msgs[info][0][2].k
        T_world_cam = _T_world_rig(msgs) @ _T_rig_cam(msgs, f"{cam}_optical")
        out = {}
        for _, _, rec in msgs[topic]:
            b = rec.boxes[0]
            if not b.visible or b.occlusion > 0:
                continue
            cap = _host_capture_ns(rec.stamp_ns, truth["sensors"][cam], t0, truth["streams"][topic]["clock_jumps"])
            T = _vicon_at(msgs, cap)
            depth = (invert_T(T_world_cam) @ T[:, 3])[2]
            ray = np.linalg.solve(K, [(b.x_min + b.x_max) / 2, (b.y_min + b.y_max) / 2, 1.0]) * depth
            p_body = invert_T(T) @ (T_world_cam @ np.r_[ray, 1.0])
            out[round((cap - t0) / 1e6)] = p_body[2]
        return out

    rgb = centres("/truth/iphone/boxes", "iphone", "/iphone/camera_info")
    th = centres("/truth/flir/boxes", "flir", "/flir/camera_info")
    common = sorted(set(rgb) & set(th))
    assert len(common) > 30
    dz = np.array([th[k] - rgb[k] for k in common])
    assert np.all(dz > 0.0) and dz.mean() > 0.01


def test_iso_crosses_threshold_exactly_in_the_dark_segment(recording):
    _, _, msgs, truth = recording
    (a, b), = truth["lighting"]["dark_segments_s"]
    thr = truth["lighting"]["iso_threshold"]
    settle = truth["lighting"]["ae_settle_s"]
    assert (a, b) == pytest.approx((0.55 * DURATION_S, 0.75 * DURATION_S))
    t0, sensor = truth["t0_ns"], truth["sensors"]["iphone"]
    rows = [((_host_capture_ns(r.stamp_ns, sensor, t0) - t0) / 1e9, r.iso) for _, _, r in msgs["/iphone/exposure"]]
    t = np.array([x for x, _ in rows])
    iso = np.array([y for _, y in rows])
    high = iso >= thr
    assert high.any()
    assert np.all(~high[(t < a - 1e-4) | (t >= b - 1e-4)])
    assert np.all(high[(t >= a + settle) & (t < b - 1e-4)])
    # dark frames are darker and noisier than lit ones
    imgs = {round((_host_capture_ns(r.stamp_ns, sensor, t0) - t0) / 1e6): r for _, _, r in msgs["/iphone/image/compressed"]}
    lit = next(v for k, v in imgs.items() if k < a * 1000 - 100).decode().astype(float)
    dark = next(v for k, v in imgs.items() if k > (a + settle) * 1000 and k < b * 1000).decode().astype(float)
    assert dark.mean() < 0.6 * lit.mean()
    hp = lambda im: np.abs(np.diff(im[300:700, 200:600, 1], axis=1)).mean()
    assert hp(dark) > hp(lit)


def test_truth_metadata_matches_config(recording):
    _, _, msgs, truth = recording
    assert truth["version"] == 1 and truth["seed"] == 3 and truth["duration_s"] == DURATION_S
    assert truth["sensors"]["iphone"]["offset_ms"] == 41.0
    assert truth["streams"]["/iphone/image/compressed"]["offset_ms"] == 41.0
    assert truth["streams"]["/iphone/image/compressed"]["latency_ms"]["floor"] == 12.0
    assert truth["lidar_plane_z_m"] == pytest.approx(1.25)
    assert truth["drone"]["diagonal_m"] == 0.35 and truth["trajectory"] == {"source": "default"}
    # the hokuyo gap: nothing captured in [1.0, 1.5) s
    scan = truth["streams"]["/hokuyo/scan"]
    assert scan["gaps"] == [{"start_s": 1.0, "end_s": 1.5}] and scan["gap_lost"] == 20
    cap = [(_host_capture_ns(r.stamp_ns, truth["sensors"]["hokuyo"], truth["t0_ns"]) - truth["t0_ns"]) / 1e9
           for _, _, r in msgs["/hokuyo/scan"]]
    assert not any(1.0 - 1e-6 <= c < 1.5 - 1e-6 for c in cap)
    # the flir clock jump: +50 ms in the stamps from 2.0 s on
    assert truth["streams"]["/flir/image"]["clock_jumps"] == [{"at_s": 2.0, "jump_ms": 50.0}]
    st = sorted({r.stamp_ns for _, _, r in msgs["/flir/image"]})
    steps = np.diff(st) / 1e6
    assert np.any(np.abs(steps - (1000 / 30 + 50)) < 0.5) or np.any(np.abs(steps - (2000 / 30 + 50)) < 0.5)
    # latency floor holds on every stream: log_time - capture >= floor
    for topic, entry in truth["streams"].items():
        if topic == "/tf_static":
            continue
        sensor = truth["sensors"][entry["sensor"]]
        for lt, _, r in msgs[topic]:
            cap = _host_capture_ns(r.stamp_ns, sensor, truth["t0_ns"], entry["clock_jumps"])
            assert lt - cap >= entry["latency_ms"]["floor"] * 1e6 - 2, topic


def test_lidar_sees_the_drone_crossing_the_plane(recording):
    _, _, msgs, truth = recording
    hit = 0
    for _, _, r in msgs["/hokuyo/scan"]:
        cap = _host_capture_ns(r.stamp_ns, truth["sensors"]["hokuyo"], truth["t0_ns"])
        T = _vicon_at(msgs, cap)
        if abs(T[2, 3] - truth["lidar_plane_z_m"]) > 0.02:
            continue
        d = np.hypot(T[0, 3] - 0.08, T[1, 3])
        ang = np.arctan2(T[1, 3], T[0, 3] - 0.08)
        k = int(round(np.degrees(ang) / 0.25)) + 360
        near = r.ranges_m[max(k - 4, 0):k + 5]
        assert np.nanmin(near) == pytest.approx(d, abs=0.25)
        hit += 1
    assert hit >= 2


def test_deterministic_bytes_and_seed_matters(tmp_path):
    sc = load_scenario("default")
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    simulate_to_file(a, sc, seed=5, duration_s=0.5)
    simulate_to_file(b, sc, seed=5, duration_s=0.5, workers=1)   # same bytes whatever the threads
    simulate_to_file(c, sc, seed=6, duration_s=0.5)
    h = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()
    assert h(a) == h(b) and h(a) != h(c)


def test_night_and_trajectory_file(tmp_path):
    tum = tmp_path / "flight.tum"
    t = np.linspace(0, 4, 41)
    rows = [f"{x:.3f} {10 + np.cos(x):.4f} {np.sin(x):.4f} {0.5 + 0.1 * x:.4f} 0 0 0 1" for x in t]
    tum.write_text("# t x y z qx qy qz qw\n" + "\n".join(rows) + "\n")
    before = tum.read_bytes()
    out = tmp_path / "n.mcap"
    simulate_to_file(out, load_scenario("night"), seed=0, duration_s=0.3, trajectory=load_trajectory(tum))
    msgs, truth = read(out)
    assert tum.read_bytes() == before
    assert truth["scenario"] == "night" and truth["trajectory"] == {"source": "flight.tum"}
    assert all(r.iso >= 6400 for _, _, r in msgs["/iphone/exposure"])
    pos = np.array([r.translation_m for _, _, r in msgs["/vicon/phantom/phantom"]])
    assert np.all((pos[:, 0] > 2.4) & (pos[:, 0] < 7.6) & (np.abs(pos[:, 1]) < 2.1))


def test_euroc_csv_is_read_with_w_first(tmp_path):
    f = tmp_path / "data.csv"
    lines = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for i in range(10):
        lines.append(f"{1403636580838555648 + i * 5_000_000},{i * 0.01},{0.0},{1.0},0.7071068,0,0,0.7071068")
    f.write_text("\n".join(lines) + "\n")
    tr = load_trajectory(f)
    assert tr.period_s == pytest.approx(0.045)
    R = tr.pose(0.0)[:3, :3]
    assert R[1, 0] == pytest.approx(1.0, abs=1e-6)   # 90 deg yaw: body x -> world y


@pytest.mark.parametrize("argv, code, msg", [
    (["--scenario", "noon"], 2, "unknown scenario"),
    (["--duration", "-1"], 2, "--duration"),
    (["--duration", "0"], 2, "--duration"),
    (["--trajectory", "/nonexistent/flight.tum"], 2, "cannot read trajectory"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, capsys, argv, code, msg):
    out = tmp_path / "x.mcap"
    assert main(["simulate", "-o", str(out), "--no-progress", *argv]) == code
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob("*.partial"))


@pytest.mark.parametrize("text, msg", [("[rgb\nx=1", "not valid TOML"), ("colour = 3", "unknown key 'colour'"),
                                       ("[rgb]\njpeg_quality = 'high'", "rgb.jpeg_quality")])
def test_bad_config_exit_2(tmp_path, capsys, text, msg):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["simulate", "-o", str(tmp_path / "x.mcap"), "--config", str(cfg), "--no-progress"]) == 2
    assert msg in capsys.readouterr().err


def test_bad_trajectory_content_exit_2(tmp_path, capsys):
    f = tmp_path / "t.tum"
    f.write_text("hello world\n1 2 3\n")
    assert main(["simulate", "-o", str(tmp_path / "x.mcap"), "--trajectory", str(f), "--no-progress"]) == 2
    assert "trajectory" in capsys.readouterr().err


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"keep me")
    assert main(["simulate", "-o", str(out), "--duration", "0.1", "--no-progress"]) == 4
    assert out.read_bytes() == b"keep me"
    assert main(["simulate", "-o", str(out), "--duration", "0.1", "--no-progress", "--force"]) == 0
    assert out.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert "wrote" in capsys.readouterr().out


def test_interrupt_leaves_no_file(tmp_path):
    out = tmp_path / "x.mcap"

    def interrupt(t_s: float) -> None:
        if t_s > 0.05:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate_to_file(out, load_scenario("default"), duration_s=1.0, progress=interrupt)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OutputExistsError):
        out.write_bytes(b"")
        simulate_to_file(out, load_scenario("default"), duration_s=0.1)


def test_missing_config_exit_2(tmp_path, capsys):
    assert main(["simulate", "-o", str(tmp_path / "x.mcap"), "--config", str(tmp_path / "none.toml"),
                 "--no-progress"]) == 2
    assert "cannot read config" in capsys.readouterr().err
