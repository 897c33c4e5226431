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
])
def test_bad_config_is_a_usage_error(tmp_path, text, words):
    with pytest.raises(UsageError, match=__import__("re").escape(words)):
        load_config(write(tmp_path, text))


def test_missing_file_and_ignored_sections(tmp_path):
    with pytest.raises(UsageError, match="not found"):
        load_config(tmp_path / "none.toml")
    assert parse_config({"sim": {"x": 1}}, ignore_sections=("sim",)).check == {}
