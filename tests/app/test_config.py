"""Config file: sections, validation, and CLI > file > defaults precedence."""

from __future__ import annotations

import pytest

from uav_replay.app.config import SyncConfig, check_params, load_config, parse_config
from uav_replay.errors import UsageError
from uav_replay.replay.check import CheckParams
from uav_replay.replay.clock import ClockOverride, TimeMode


def write(tmp_path, text):
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def test_full_config_loads(tmp_path):
    cfg = load_config(write(tmp_path, """
[topics]
rgb_image = "/cam/image/compressed"
[clock]
mode = "header"
jump_threshold_ms = 5
[clock.iphone]
offset_ms = 35
latency_floor_ms = 12.0
[check]
max_drop_fraction = 0.01
fail_on = ["gap"]
[sync]
slop_ms = 10.0
"""))
    assert cfg.contract.topic(__import__("uav_replay.schemas.contract", fromlist=["Role"]).Role.RGB_IMAGE) == \
        "/cam/image/compressed"
    assert cfg.mode is TimeMode.HEADER and cfg.clock_params.jump_threshold_ms == 5.0
    assert cfg.clock_overrides == {"iphone": ClockOverride(offset_ms=35.0, latency_floor_ms=12.0)}
    assert cfg.sync == SyncConfig(slop_ms=10.0)
    params = check_params(cfg)
    assert (params.max_drop_fraction, params.fail_on) == (0.01, ("gap",))
    assert params.clock.jump_threshold_ms == 5.0 and params.clock_overrides["iphone"].offset_ms == 35.0


def test_precedence_cli_over_file_over_defaults(tmp_path):
    cfg = load_config(write(tmp_path, "[check]\nfail_on = [\"gap\"]\nmax_gap_s = 1.0\n"))
    params = check_params(cfg, cli={"fail_on": ("duplicate",), "max_gap_s": None})
    assert params.fail_on == ("duplicate",)       # CLI wins
    assert params.max_gap_s == 1.0                # file wins over the default
    assert params.max_backwards == CheckParams().max_backwards  # default
    assert check_params(load_config(None)) == CheckParams()


@pytest.mark.parametrize("text, words", [
    ("[nope]\na = 1\n", "unknown section [nope]"),
    ("[check]\nmax_gap = 1\n", "unknown key 'max_gap' in [check]"),
    ("[check]\nmax_gap_s = \"long\"\n", "check.max_gap_s: expected float"),
    ("[check]\nfail_on = [\"bogus\"]\n", "unknown kind 'bogus'"),
    ("[clock.gopro]\noffset_ms = 1\n", "unknown sensor [clock.gopro]"),
    ("[clock.iphone]\noffset = 1\n", "unknown key 'offset' in [clock.iphone]"),
    ("[clock]\nmode = \"fast\"\n", "clock.mode: expected one of"),
    ("[topics]\ncamera = \"/x\"\n", "unknown role 'camera'"),
    ("[sync]\nslop_ms = true\n", "sync.slop_ms: expected float"),
    ("[check\n", "is not valid TOML"),
    ("[fields.camera]\niso = \"iso\"\n", "unknown role 'camera' in [fields.camera]"),
    ("[fields.rgb_exposure]\nisoo = \"iso\"\n", "fields.rgb_exposure: unknown field 'isoo'"),
    ("[fields.rgb_exposure]\nexposure_time_s = { path = \"t\", unit = \"fortnights\" }\n",
     "fields.rgb_exposure.exposure_time_s: cannot read unit 'fortnights'; expected s, ms, us, ns"),
    ("[fields.rgb_exposure]\niso = { path = \"iso\", unit = \"ms\" }\n", "fields.rgb_exposure.iso: cannot read unit 'ms'"),
    ("[fields.rgb_exposure]\niso = 3\n", "fields.rgb_exposure.iso: expected a field path string, found 3"),
    ("[fields.rgb_exposure]\niso = { where = \"iso\" }\n", "fields.rgb_exposure.iso: expected { path"),
    ("[fields.rgb_exposure]\niso = \"a..b\"\n", "expected a dotted field path, found 'a..b'"),
    ("[fields]\nrgb_exposure = \"iso\"\n", "fields.rgb_exposure: expected a table"),
])
def test_bad_config_is_a_usage_error(tmp_path, text, words):
    with pytest.raises(UsageError, match=__import__("re").escape(words)):
        load_config(write(tmp_path, text))


def test_fields_map_record_fields_to_paths_with_units(tmp_path):
    from uav_replay.schemas.contract import FieldPath, Role

    cfg = load_config(write(tmp_path, """
[fields.rgb_exposure]
iso = "gain.iso"
exposure_time_s = { path = "exposure.duration", unit = "ms" }
[fields.vicon_drone]
translation_m = { path = "pose.position", unit = "mm" }
"""))
    spec = cfg.contract.spec(Role.RGB_EXPOSURE)
    assert spec.field("iso") == FieldPath("gain.iso")
    assert spec.field("exposure_time_s") == FieldPath("exposure.duration", "ms")
    assert spec.field("stamp") is None  # found by name
    assert cfg.contract.spec(Role.VICON_DRONE).field("translation_m") == FieldPath("pose.position", "mm")
    assert cfg.contract.spec(Role.VICON_RIG).fields == ()


def test_missing_file_and_ignored_sections(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        load_config(tmp_path / "none.toml")
    assert parse_config({"sim": {"x": 1}}, ignore_sections=("sim",)).check == {}
