"""``replay.source``: ordering, windows, multi-file bags, damaged files, errors."""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk

from uav_replay.errors import ReplayError
from uav_replay.replay.source import ChannelInfo, bag_files, open_source
from uav_replay.replay.writer import RecordingWriter
from uav_replay.schemas.contract import Role
from uav_replay.schemas.records import CompressedImageRecord, ScanRecord, TransformRecord

T0_NS = 1_700_000_000_000_000_000
Q_IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _write(path: Path, *, roles: tuple[Role, ...] = (Role.VICON_DRONE, Role.LIDAR, Role.RGB_IMAGE),
           duration_s: float = 3.0, chunk_size: int = 8192, seed: int = 0, image_bytes: int = 1000) -> Path:
    """VICON 100 Hz, lidar 40 Hz, 1 kB random 'images' 20 Hz; log times with latency jitter."""
    rng = np.random.default_rng(seed)
    events = []
    for role, hz in ((Role.VICON_DRONE, 100), (Role.LIDAR, 40), (Role.RGB_IMAGE, 20)):
        if role in roles:
            for k in range(int(duration_s * hz)):
                events.append((T0_NS + k * 1_000_000_000 // hz, role, k))
    events.sort(key=lambda e: (e[0], e[1].value))
    with RecordingWriter(path, chunk_size=chunk_size, force=True) as w:
        for stamp, role, k in events:
            if role == Role.VICON_DRONE:
                rec = TransformRecord(stamp, "world", "phantom", np.array([k * 0.01, 0.0, 1.0]), Q_IDENTITY)
            elif role == Role.LIDAR:
                rec = ScanRecord(stamp, "hokuyo", -1.0, 1.0, 0.5, 0.0, 0.025, 0.02, 30.0, np.full(5, k, np.float32))
            else:
                rec = CompressedImageRecord(stamp, "iphone_optical", "jpeg", rng.bytes(image_bytes))
            w.write(role, rec, log_time_ns=stamp + int(rng.integers(0, 3_000_000)))
        w.add_json_metadata("uav_replay.truth", {"seed": seed})
    return path


@pytest.fixture(scope="session")
def recording(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("src") / "rec.mcap")


def _key(m) -> tuple:
    return (m.topic, m.channel_id, m.sequence, m.log_time_ns, m.publish_time_ns, m.data)


def _mcap_messages(path: Path, *, log_time_order: bool) -> list[tuple]:
    with open(path, "rb") as f:
        return [(c.topic, m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                for _, c, m in make_reader(f).iter_messages(log_time_order=log_time_order)]


def _top_level_records(path: Path) -> list[tuple[int, int, int, int]]:
    """(opcode, start, end, messages inside) of each top-level record, by walking lengths."""
    buf = path.read_bytes()
    pos, out = 8, []
    while pos + 9 <= len(buf) - 8:
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        end = pos + 9 + length
        n = 0
        if opcode == 0x06:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(buf[pos + 9:end])))
            n = sum(1 for r in breakup_chunk(chunk) if type(r).__name__ == "Message")
        out.append((opcode, pos, end, n))
        pos = end
    return out


def test_matches_mcap_in_both_orders(recording) -> None:
    with open_source(recording) as src:
        assert [_key(m) for m in src.iter_raw()] == _mcap_messages(recording, log_time_order=True)
        assert [_key(m) for m in src.iter_raw(log_time_order=False)] == _mcap_messages(recording, log_time_order=False)
        assert not src.recovered and src.warnings == []


def test_description(recording) -> None:
    with open_source(recording) as src:
        by_topic = {c.topic: c for c in src.channels}
        assert by_topic["/vicon/phantom/phantom"] == ChannelInfo(
            by_topic["/vicon/phantom/phantom"].id, "/vicon/phantom/phantom", "geometry_msgs/msg/TransformStamped",
            "ros2msg", "cdr", 300)
        assert by_topic["/hokuyo/scan"].message_count == 120
        assert by_topic["/iphone/image/compressed"].message_count == 60
        times = [m.log_time_ns for m in src.iter_raw()]
        assert (src.start_ns, src.end_ns) == (min(times), max(times))
        assert src.size_bytes == recording.stat().st_size
        assert src.metadata("uav_replay.truth") == {"json": '{"seed": 0}'}


def test_window_is_half_open_and_topics_filter(recording) -> None:
    with open_source(recording) as src:
        everything = list(src.iter_raw())
        t_lo, t_hi = everything[100].log_time_ns, everything[250].log_time_ns
        window = list(src.iter_raw(start_ns=t_lo, end_ns=t_hi))
        assert window == [m for m in everything if t_lo <= m.log_time_ns < t_hi]
        assert window[0].log_time_ns == t_lo and all(m.log_time_ns < t_hi for m in window)
        scans = list(src.iter_raw(topics=["/hokuyo/scan"]))
        assert len(scans) == 120 and {m.topic for m in scans} == {"/hokuyo/scan"}
        assert list(src.iter_raw(topics="/hokuyo/scan")) == scans
        assert list(src.iter_raw(topics=["/nope"])) == []


def test_options_are_keyword_only(recording) -> None:
    with open_source(recording) as src:
        with pytest.raises(TypeError):
            src.iter_raw(None, None, None, False)  # type: ignore[misc]
    with pytest.raises(TypeError):
        open_source(recording, None)  # type: ignore[misc]


def test_overlapping_chunks_are_merged_in_time_order(tmp_path) -> None:
    """Log times that jump back across chunk boundaries: chunks overlap in time."""
    path = tmp_path / "overlap.mcap"
    with RecordingWriter(path, chunk_size=600) as w:
        for i in range(200):
            t = T0_NS + (i % 50) * 1_000_000 + (i // 50) * 250_000  # four interleaved passes
            w.write(Role.VICON_DRONE, TransformRecord(t, "world", "phantom", np.zeros(3), Q_IDENTITY), log_time_ns=t)
    with open_source(path) as src:
        assert len([b for b in src.files[0].index.blocks if b.is_chunk]) > 10
        got = [_key(m) for m in src.iter_raw()]
    assert got == _mcap_messages(path, log_time_order=True)
    assert [g[3] for g in got] == sorted(g[3] for g in got)


def test_equal_log_times_keep_file_order(tmp_path) -> None:
    path = tmp_path / "ties.mcap"
    with RecordingWriter(path, chunk_size=200) as w:
        for i in range(30):
            role = (Role.VICON_DRONE, Role.VICON_RIG)[i % 2]
            w.write(role, TransformRecord(i, "world", "x", np.zeros(3), Q_IDENTITY), log_time_ns=T0_NS + i // 10)
    with open_source(path) as src:
        got = [(m.log_time_ns, m.topic, m.sequence) for m in src.iter_raw()]
        file_order = [(m.log_time_ns, m.topic, m.sequence) for m in src.iter_raw(log_time_order=False)]
    assert got == sorted(file_order, key=lambda g: g[0])  # stable: file order within a time
    assert got[:2] == [(T0_NS, "/vicon/phantom/phantom", 0), (T0_NS, "/vicon/rig/rig", 0)]


def test_multi_file_heap_merge(tmp_path) -> None:
    a = _write(tmp_path / "a.mcap", roles=(Role.VICON_DRONE,), seed=1)
    b = _write(tmp_path / "b.mcap", roles=(Role.LIDAR, Role.RGB_IMAGE), seed=2)
    with open_source([a, b]) as src:
        got = list(src.iter_raw())
        assert len(src.channels) == 3
    expected = sorted([(m, 0) for m in _mcap_messages(a, log_time_order=True)]
                      + [(m, 1) for m in _mcap_messages(b, log_time_order=True)], key=lambda e: (e[0][3], e[1]))
    assert [(_key(m), m.file_index) for m in got] == expected


def test_rosbag2_folder_order(tmp_path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    # Split by time: file N holds seconds [N, N+1) of VICON.
    for n, name in ((0, "bag_0.mcap"), (1, "bag_2.mcap"), (2, "bag_10.mcap")):
        with RecordingWriter(bag / name, chunk_size=2000) as w:
            for k in range(10):
                t = T0_NS + n * 1_000_000_000 + k * 100_000_000
                w.write(Role.VICON_DRONE, TransformRecord(t, "world", "phantom", np.full(3, n), Q_IDENTITY),
                        log_time_ns=t)
    assert [p.name for p in bag_files(bag)] == ["bag_0.mcap", "bag_2.mcap", "bag_10.mcap"]
    with open_source(bag) as src:
        got = list(src.iter_raw())
        assert [m.file_index for m in got] == [0] * 10 + [1] * 10 + [2] * 10
        assert src.channels[0].message_count == 30
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
        "  relative_file_paths:\n    - bag_10.mcap\n    - bag_0.mcap\n    - bag_2.mcap\n  duration:\n"
        "    nanoseconds: 3000000000\n")
    assert [p.name for p in bag_files(bag)] == ["bag_10.mcap", "bag_0.mcap", "bag_2.mcap"]
    with open_source(bag) as src:
        merged = list(src.iter_raw())
    assert [m.log_time_ns for m in merged] == [m.log_time_ns for m in got]
    assert [m.file_index for m in merged] == [1] * 10 + [2] * 10 + [0] * 10


@pytest.mark.parametrize("fraction", [0.3, 0.6, 0.9])
def test_truncated_file_yields_every_complete_message(recording, tmp_path, fraction) -> None:
    data = recording.read_bytes()
    cut = int(len(data) * fraction)
    path = tmp_path / f"cut{int(fraction * 100)}.mcap"
    path.write_bytes(data[:cut])
    intact = _mcap_messages(recording, log_time_order=False)
    records = _top_level_records(recording)
    complete = sum(n for _, s, e, n in records if e <= cut)
    started = sum(n for _, s, e, n in records if s < cut)
    last_end = max(e for _, s, e, n in records if e <= cut)
    with open_source(path) as src:
        got = [_key(m) for m in src.iter_raw(log_time_order=False)]
        in_time = [_key(m) for m in src.iter_raw()]
        assert src.recovered
        assert src.bytes_dropped == cut - last_end
        assert any("dropped" in w for w in src.warnings)
    assert complete <= len(got) <= started and complete > 0
    assert got == intact[:len(got)]
    assert in_time == sorted(got, key=lambda g: g[3])


def test_chunk_cut_by_the_end_is_decoded_as_far_as_it_goes(tmp_path) -> None:
    """One 4 MB zstd chunk cut at 60 %: the messages in its complete zstd blocks come back."""
    path = _write(tmp_path / "big_chunk.mcap", image_bytes=20_000, chunk_size=4 * 1024 * 1024)
    chunks = [r for r in _top_level_records(path) if r[0] == 0x06]
    assert len(chunks) == 1
    data = path.read_bytes()
    cut_path = tmp_path / "big_chunk_cut.mcap"
    cut_path.write_bytes(data[:int(len(data) * 0.6)])
    intact = _mcap_messages(path, log_time_order=False)
    with open_source(cut_path) as src:
        got = [_key(m) for m in src.iter_raw(log_time_order=False)]
        assert src.bytes_dropped == int(len(data) * 0.6) - chunks[0][1]
        assert any("messages recovered" in w for w in src.warnings)
    assert 0.4 * len(intact) < len(got) < 0.7 * len(intact)
    assert got == intact[:len(got)]


def test_corrupt_chunk_is_dropped_with_a_warning(recording, tmp_path) -> None:
    data = bytearray(recording.read_bytes())
    chunks = [(s, e, n) for op, s, e, n in _top_level_records(recording) if op == 0x06]
    s, e, n = chunks[3]
    data[(s + e) // 2] ^= 0xFF  # inside the chunk's (incompressible, stored) payload
    path = tmp_path / "crc.mcap"
    path.write_bytes(bytes(data))
    intact = _mcap_messages(recording, log_time_order=False)
    before = sum(c[2] for c in chunks[:3])
    with open_source(path) as src:
        got = [_key(m) for m in src.iter_raw(log_time_order=False)]
        assert src.recovered and src.bytes_dropped == e - s
        assert len(src.warnings) == 1 and f"byte {s}" in src.warnings[0]
        # A second pass reports nothing new.
        assert len(list(src.iter_raw())) == len(got) and len(src.warnings) == 1
    assert got == intact[:before] + intact[before + n:]


def test_errors(tmp_path) -> None:
    with pytest.raises(ReplayError, match="expected an MCAP file"):
        open_source(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file at all\n")
    with pytest.raises(ReplayError, match="not an MCAP file") as e:
        open_source(text)
    assert e.value.exit_code == 2 and "\n" not in str(e.value)
    cut = tmp_path / "magic_only.mcap"
    cut.write_bytes(b"\x89MCAP0\r\n\x01\x02")
    with pytest.raises(ReplayError, match="nothing readable"):
        open_source(cut)
    (tmp_path / "empty_bag").mkdir()
    with pytest.raises(ReplayError, match="bag folder"):
        open_source(tmp_path / "empty_bag")
