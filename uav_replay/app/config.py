"""The replay config file (TOML): clock overrides, topic remaps, check thresholds, sync slop.

Precedence, highest first: a CLI flag, then the config file, then the dataclass defaults
(:class:`~uav_replay.replay.check.CheckParams`, :class:`~uav_replay.replay.clock.ClockParams`,
:class:`SyncConfig`). Every key is checked: an unknown section or key, or a value of the wrong
type, is a one-line :class:`~uav_replay.errors.UsageError`. Example::

    [topics]                 # role -> topic (roles: schemas.contract.Role values)
    rgb_image = "/camera/image/compressed"

    [fields.rgb_exposure]    # record field -> path in the message (types that are not ours)
    iso = "iso"              # a path, or { path = "...", unit = "..." } (s/ms/us/ns, m/cm/mm)
    exposure_time_s = { path = "exposure.duration_ms", unit = "ms" }

    [clock]                  # estimator settings (ClockParams); mode = "log" | "header" | "corrected"
    mode = "corrected"
    jump_threshold_ms = 3.0

    [clock.iphone]           # per sensor: any of offset_ms, drift_ppm, latency_floor_ms
    offset_ms = 35.0         # given values are used instead of estimated ones
    latency_floor_ms = 12.0  # removes the "same latency floor as VICON" assumption

    [check]                  # CheckParams fields, e.g.
    max_drop_fraction = 0.01
    fail_on = ["gap", "duplicate"]

    [sync]
    slop_ms = 12.5
    horizon_ms = 500.0

Sections other commands own (``ignore_sections``) are skipped, so one file can serve several.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

from uav_replay.errors import UsageError
from uav_replay.replay.clock import ClockOverride, ClockParams, TimeMode
from uav_replay.schemas.contract import (DEFAULT_CONTRACT, SENSOR_FLIR, SENSOR_HOKUYO, SENSOR_IPHONE, SENSOR_VICON,
                                         Contract, FieldPath, with_fields, with_topics)

KNOWN_SECTIONS = ("topics", "fields", "clock", "check", "sync")
CLOCK_SENSORS = (SENSOR_IPHONE, SENSOR_FLIR, SENSOR_HOKUYO, SENSOR_VICON)


@dataclass(frozen=True, slots=True)
class SyncConfig:
    """Bundle matching settings.

    :param slop_ms: largest |lidar - frame| time accepted as a partner, ms (half a 40 Hz scan period).
    :param horizon_ms: how long after a frame's arrival partners may still arrive, ms.
    """

    slop_ms: float = 12.5
    horizon_ms: float = 500.0


@dataclass(frozen=True, slots=True)
class ReplayConfig:
    """A loaded config file, merged over the defaults (no CLI flags applied yet).

    :param check: ``[check]`` keys exactly as written (validated against CheckParams' fields).
    """

    contract: Contract = DEFAULT_CONTRACT
    mode: TimeMode = TimeMode.CORRECTED
    clock_params: ClockParams = ClockParams()
    clock_overrides: Mapping[str, ClockOverride] = field(default_factory=dict)
    check: Mapping[str, Any] = field(default_factory=dict)
    sync: SyncConfig = SyncConfig()
    path: str | None = None


def _typed(where: str, key: str, value: Any, default: Any) -> Any:
    """Validate ``value`` against the type of ``default``; ints are accepted for floats."""
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, float):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, tuple):
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
        value = tuple(value) if ok else value
    elif isinstance(default, str):
        ok = isinstance(value, str)
    else:
        ok = True
    if not ok:
        raise UsageError(f"{where}.{key}: expected {type(default).__name__}, found {value!r}")
    return value


def merge_dataclass(obj: Any, values: Mapping[str, Any], *, where: str, skip: Iterable[str] = ()) -> Any:
    """``dataclasses.replace(obj, **values)`` with every key and type checked (UsageError)."""
    names = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.name not in set(skip)}
    out = {}
    for key, value in values.items():
        if key not in names:
            raise UsageError(f"unknown key {key!r} in [{where}]; expected one of {', '.join(sorted(names))}")
        out[key] = _typed(where, key, value, names[key])
    return dataclasses.replace(obj, **out)


def parse_config(data: Mapping[str, Any], *, contract: Contract = DEFAULT_CONTRACT,
                 ignore_sections: Iterable[str] = (), path: str | None = None) -> ReplayConfig:
    """Validate a TOML document (already parsed) into a :class:`ReplayConfig`.

    :param ignore_sections: top-level sections owned by other commands, skipped unread.
    :raises UsageError: unknown section / key, wrong value type, unknown role or sensor.
    """
    ignore = set(ignore_sections)
    for key in data:
        if key not in KNOWN_SECTIONS and key not in ignore:
            raise UsageError(f"unknown section [{key}] in config; expected one of {', '.join(KNOWN_SECTIONS)}")
    topics = _section(data, "topics")
    for role, topic in topics.items():
        if not isinstance(topic, str):
            raise UsageError(f"topics.{role}: expected a topic string, found {topic!r}")
    contract = with_fields(with_topics(contract, topics), _fields(_section(data, "fields")))
    clock = dict(_section(data, "clock"))
    mode = TimeMode.CORRECTED
    if "mode" in clock:
        value = clock.pop("mode")
        try:
            mode = TimeMode(value)
        except ValueError:
            raise UsageError(f"clock.mode: expected one of {', '.join(m.value for m in TimeMode)}, "
                             f"found {value!r}") from None
    overrides: dict[str, ClockOverride] = {}
    params_values = {}
    for key, value in clock.items():
        if isinstance(value, dict):
            if key not in CLOCK_SENSORS:
                raise UsageError(f"unknown sensor [clock.{key}]; expected one of {', '.join(CLOCK_SENSORS)}")
            overrides[key] = _override(key, value)
        else:
            params_values[key] = value
    clock_params = merge_dataclass(ClockParams(), params_values, where="clock")
    check = dict(_section(data, "check"))
    from uav_replay.replay.check import PROBLEM_KINDS, CheckParams

    merge_dataclass(CheckParams(), check, where="check", skip=("clock", "clock_overrides"))  # validate now
    for kind in check.get("fail_on", ()):
        if kind not in PROBLEM_KINDS:
            raise UsageError(f"check.fail_on: unknown kind {kind!r}; expected any of {', '.join(PROBLEM_KINDS)}")
    sync = merge_dataclass(SyncConfig(), _section(data, "sync"), where="sync")
    return ReplayConfig(contract, mode, clock_params, overrides, check, sync, path)


def _fields(section: Mapping[str, Any]) -> dict[str, dict[str, FieldPath]]:
    """``[fields.<role>]`` tables: ``name = "path"`` or ``name = { path = "...", unit = "..." }``."""
    out: dict[str, dict[str, FieldPath]] = {}
    for role, table in section.items():
        if not isinstance(table, dict):
            raise UsageError(f"fields.{role}: expected a table of field = \"path\", found {table!r}")
        out[role] = {}
        for name, value in table.items():
            where = f"fields.{role}.{name}"
            if isinstance(value, str):
                fp = FieldPath(value)
            elif isinstance(value, dict):
                extra = set(value) - {"path", "unit"}
                if extra or not isinstance(value.get("path"), str):
                    raise UsageError(f"{where}: expected {{ path = \"...\", unit = \"...\" }}, found {value!r}")
                unit = value.get("unit")
                if unit is not None and not isinstance(unit, str):
                    raise UsageError(f"{where}: cannot read unit {unit!r}; expected a unit name such as \"ms\"")
                fp = FieldPath(value["path"], unit)
            else:
                raise UsageError(f"{where}: expected a field path string, found {value!r}")
            if not fp.path or any(not part for part in fp.path.split(".")):
                raise UsageError(f"{where}: expected a dotted field path, found {fp.path!r}")
            out[role][name] = fp
    return out


def _section(data: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise UsageError(f"[{name}] must be a table, found {value!r}")
    return value


def _override(sensor: str, values: Mapping[str, Any]) -> ClockOverride:
    allowed = {f.name for f in dataclasses.fields(ClockOverride)}
    out = {}
    for key, value in values.items():
        if key not in allowed:
            raise UsageError(f"unknown key {key!r} in [clock.{sensor}]; expected one of {', '.join(sorted(allowed))}")
        out[key] = _typed(f"clock.{sensor}", key, value, 0.0)
    return ClockOverride(**out)


def read_toml(path: str | os.PathLike, *, what: str) -> dict[str, Any]:
    """The TOML file at ``path`` as a dict (``what`` names it in errors: "config", "sweep").

    :raises UsageError: one line for a missing or unreadable file, or a TOML syntax error.
    """
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise UsageError(f"cannot read {what} {path}: not found") from None
    except OSError as e:
        raise UsageError(f"cannot read {what} {path}: {e.strerror or e}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{what} {path} is not valid TOML: {e}") from None


def load_config(path: str | os.PathLike | None, *, contract: Contract = DEFAULT_CONTRACT,
                ignore_sections: Iterable[str] = ()) -> ReplayConfig:
    """Read a TOML config file; None gives the defaults.

    :raises UsageError: missing / unreadable file, TOML syntax error, or any :func:`parse_config` error.
    """
    if path is None:
        return ReplayConfig(contract=contract)
    data = read_toml(path, what="config file")
    return parse_config(data, contract=contract, ignore_sections=ignore_sections, path=str(path))


def check_params(config: ReplayConfig, *, cli: Mapping[str, Any] | None = None):
    """:class:`CheckParams` = defaults < ``config.check`` < ``cli`` (keys whose value is None are unset)."""
    from uav_replay.replay.check import CheckParams

    params = merge_dataclass(CheckParams(), config.check, where="check", skip=("clock", "clock_overrides"))
    given = {k: v for k, v in (cli or {}).items() if v is not None}
    params = dataclasses.replace(params, **given) if given else params
    return dataclasses.replace(params, clock=config.clock_params, clock_overrides=dict(config.clock_overrides))
