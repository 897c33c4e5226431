import tomllib
from pathlib import Path

import pytest

from uav_replay.errors import UsageError
from uav_replay.sim.scenario import Scenario, from_dict, scenario_preset, to_dict

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"


def test_presets_differ_only_in_lighting():
    d, n = scenario_preset("default"), scenario_preset("night")
    assert d.lighting.dark_segments == ((0.55, 0.75),) and not d.lighting.always_dark
    assert n.lighting.always_dark and n.name == "night"
    assert d.clock == n.clock and d.rgb == n.rgb


def test_unknown_preset_is_usage_error():
    with pytest.raises(UsageError, match="unknown scenario 'noon'"):
        scenario_preset("noon")


@pytest.mark.parametrize("name", ["default", "night"])
def test_committed_toml_loads_equal_to_preset(name):
    data = tomllib.loads((RECORDINGS / f"{name}.toml").read_text())
    assert from_dict(data) == scenario_preset(name)
    # and it is complete: every field of the preset appears in the file
    assert set(to_dict(scenario_preset(name))) == set(data)


def test_merge_overrides_nested_values_and_keeps_the_rest():
    sc = from_dict({"clock": {"iphone": {"offset_ms": 50, "gap_duration_s": 1.5}}, "thermal": {"agc": False}})
    assert sc.clock.iphone.offset_ms == 50.0 and isinstance(sc.clock.iphone.offset_ms, float)
    assert sc.clock.iphone.gap_duration_s == 1.5
    assert sc.clock.iphone.drift_ppm == Scenario().clock.iphone.drift_ppm
    assert sc.thermal.agc is False and sc.thermal.motor_c == Scenario().thermal.motor_c


@pytest.mark.parametrize("data, match", [
    ({"colour": 1}, "unknown key 'colour'"),
    ({"clock": {"gps": {}}}, "unknown key 'clock.gps'"),
    ({"rgb": {"jpeg_quality": 85.5}}, "rgb.jpeg_quality: expected an integer"),
    ({"thermal": {"agc": 1}}, "thermal.agc: expected true or false"),
    ({"lighting": {"dark_segments": [[0.8, 0.2]]}}, "dark_segments"),
    ({"lighting": {"dark_segments": [0.2]}}, "dark_segments"),
    ({"duration_s": -1.0}, "duration_s: expected > 0"),
    ({"clock": {"flir": {"drop_rate": 0.9}}}, "clock.flir.drop_rate"),
    ({"rgb": 3}, "expected a table"),
])
def test_bad_config_is_one_line_usage_error(data, match):
    with pytest.raises(UsageError, match=match) as e:
        from_dict(data)
    assert "\n" not in str(e.value)
