"""``replay.decode`` fast path: fixed-layout CDR read with numpy equals mcap_ros2's dynamic decoder."""

from __future__ import annotations

from io import BytesIO

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2._cdr import CdrWriter, EncapsulationKind
from mcap_ros2._dynamic import _for_each_msgdef, _write_complex_type
from mcap_ros2.decoder import DecoderFactory

from uav_replay.replay.decode import Decoders, fast_cdr_decoder, schema_layout
from uav_replay.replay.source import open_source
from uav_replay.schemas import ros2
from uav_replay.schemas.records import (ROS_RECORDS, CompressedImageRecord, ExposureRecord, RawImageRecord, ScanRecord,
                                        TransformRecord, TruthBox, TruthBoxesRecord)

from tests.replay.test_decode import _same

FAST_TYPES = ("sensor_msgs/msg/LaserScan", "geometry_msgs/msg/TransformStamped", "sensor_msgs/msg/Image",
              "sensor_msgs/msg/CompressedImage", "uav_replay_msgs/msg/CameraExposure",
              "uav_replay_msgs/msg/TruthBoxArray")


def _schema(name: str, text: str | None = None, sid: int = 1) -> Schema:
    return Schema(id=sid, name=name, encoding="ros2msg", data=(text or ros2.schema_text(name)).encode())


def _encode(name: str, msg: dict, *, little: bool) -> bytes:
    """CDR bytes written by mcap_ros2's own serializer, in either byte order."""
    defs: dict = {}
    _for_each_msgdef(name, ros2.schema_text(name), lambda full, short, d: defs.update({full: d, short: d}))
    out = BytesIO()
    kind = EncapsulationKind.CDR_LE if little else EncapsulationKind.CDR_BE
    d = defs[name]
    _write_complex_type(d.msg_name, d.fields, defs, msg, CdrWriter(out, kind=kind))
    return out.getvalue()


def _records():
    rng = np.random.default_rng(5)
    ranges = rng.uniform(0.1, 30.0, 721).astype(np.float32)
    ranges[[3, 40]] = np.nan
    ranges[100] = np.inf
    img = rng.integers(0, 256, (5, 7), dtype=np.uint8)
    return [
        ScanRecord(1_700_000_000_123_456_789, "hokuyo", -np.pi / 2, np.pi / 2, np.pi / 720, 1e-5, 0.025, 0.02, 30.0,
                   ranges, rng.uniform(0, 1000, 721).astype(np.float32)),
        ScanRecord(5, "", -1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, np.zeros(0, np.float32)),
        TransformRecord(-2_000_000_001, "world", "phantom", np.array([1.5, -2.25, 3.0]),
                        np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])),
        TransformRecord(7, "w", "abcdefg", np.array([1e-9, 0.0, -7.0]), np.array([0.5, 0.5, 0.5, 0.5])),
        RawImageRecord.from_array(9, "flir_optical", img),
        CompressedImageRecord(10, "iphone_optical", "jpeg", b"\xff\xd8" + bytes(range(37))),
        ExposureRecord(11, "iphone_optical", 6400.0, 1 / 32),
        TruthBoxesRecord(12, "flir_optical", (TruthBox(1.5, 2.0, 30.0, 40.25, True, 0.25),
                                              TruthBox(-3.0, 0.0, 1.0, 2.0, False, 1.0))),
        TruthBoxesRecord(13, "x", ()),
    ]


def _name(rec) -> str:
    return next(k for k, v in ROS_RECORDS.items() if v is type(rec))


@pytest.mark.parametrize("little", [True, False], ids=["le", "be"])
def test_fast_equals_dynamic_both_byte_orders(little: bool) -> None:
    factory = DecoderFactory()
    for i, rec in enumerate(_records()):
        name = _name(rec)
        schema = _schema(name, sid=i + 1)
        data = _encode(name, rec.to_ros(), little=little)
        assert data[1] == (1 if little else 0)
        fast = fast_cdr_decoder(schema)
        assert fast is not None, name
        dynamic = ROS_RECORDS[name].from_ros(factory.decoder_for("cdr", schema)(data))
        got = fast(data)
        assert type(got) is type(rec) and _same(got, dynamic) and _same(got, rec), (name, got)
        if isinstance(got, ScanRecord):
            assert got.ranges_m.dtype == np.float32 and got.ranges_m.dtype.isnative
            np.testing.assert_array_equal(got.ranges_m, dynamic.ranges_m)  # bit-exact, NaN / inf included
        # what the source uses: the Decoders wrapper gives the same record
        assert _same(Decoders().decoder_for(schema, "cdr")(data), rec)


def test_fast_equals_dynamic_on_simulated_recording(sim_recording) -> None:
    factory = DecoderFactory()
    counts: dict[str, int] = {}
    with open_source(sim_recording) as src:
        f = src.files[0]
        for m in src.iter_decoded():
            raw = m.raw
            if raw.schema_name not in FAST_TYPES:
                continue
            schema = f.index.schemas[f.index.channels[raw.channel_id].schema_id]  # the file's own schema
            assert fast_cdr_decoder(schema) is not None, raw.schema_name
            dyn = ROS_RECORDS[raw.schema_name].from_ros(factory.decoder_for("cdr", schema)(raw.data))
            assert _same(m.record, dyn), raw.topic
            counts[raw.schema_name] = counts.get(raw.schema_name, 0) + 1
    assert set(counts) == set(FAST_TYPES) and counts["sensor_msgs/msg/LaserScan"] > 90


def test_other_layouts_use_the_dynamic_decoder() -> None:
    name = "sensor_msgs/msg/LaserScan"
    std = ros2.schema_text(name)
    # an extra field, two fields swapped, a missing dependency: no fast path
    extra = std.replace("float32[] intensities", "float32[] intensities\nuint8 flags", 1)
    swapped = std.replace("float32[] ranges\nfloat32[] intensities", "float32[] intensities\nuint32 n\nfloat32[] ranges")
    assert fast_cdr_decoder(_schema(name, extra)) is None
    assert fast_cdr_decoder(_schema(name, swapped)) is None
    assert schema_layout(name, std.split("=" * 80)[0]) is None  # Header's definition is missing
    # comments, constants and default values do not change the layout
    commented = std.replace("float32 angle_min", "# a comment\nuint8 MODE_A=1\nfloat32 angle_min 0.5  # rad", 1)
    assert fast_cdr_decoder(_schema(name, commented)) is not None
    # a payload the fast path cannot place (CDR2 encapsulation, truncated) goes to the dynamic decoder
    rec = _records()[0]
    data = _encode(name, rec.to_ros(), little=True)
    dec = Decoders().decoder_for(_schema(name), "cdr")
    assert _same(dec(b"\x00\x07" + data[2:]), rec)  # XCDR2 LE: same bytes for this type, decoded dynamically
    with pytest.raises(Exception):
        dec(data[:200])  # truncated: the dynamic decoder's own error (the source warns and skips)
