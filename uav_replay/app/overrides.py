"""Keys that override :class:`~uav_replay.app.runner.RunParams`: what one ``batch --sweep`` set
and one ``run --compare`` file may change, checked key by key.

Flat keys (:data:`FLAT_KEYS`): ``lidar_length``, ``iso_threshold``, ``method``, ``weights``, ``thermal_verifier``, ``rgb_verifier``,
``every``, ``cameras``, ``start_s``, ``end_s``; tables (:data:`TABLE_KEYS`) override fields of a
nested params dataclass, e.g. ``[thermal] min_contrast = 8``. Every value is converted to the
type of the field it replaces; anything else is a one-line :class:`~uav_replay.errors.UsageError`.
"""

from __future__ import annotations

import re
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping

from uav_replay.app.runner import RunParams
from uav_replay.errors import UsageError

# A parameter set's name: a folder name and an entity path part.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


def _set_lidar_length(v: Any, p: RunParams, where: str) -> RunParams:
    if v not in ("geometric", "paper"):
        raise UsageError(f"{where}: lidar_length: expected 'geometric' or 'paper', found {v!r}")
    return replace(p, lidar=replace(p.lidar, length_formula=v))


def _set_iso_threshold(v: Any, p: RunParams, where: str) -> RunParams:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise UsageError(f"{where}: iso_threshold: expected a number > 0, found {v!r}")
    band = min(p.modality.band_iso, float(v) / 2)  # as ``run --iso-threshold`` does
    return replace(p, modality=replace(p.modality, iso_threshold=float(v), band_iso=band))


def _set_method(v: Any, p: RunParams, where: str) -> RunParams:
    if v not in ("geometric", "paper"):
        raise UsageError(f"{where}: method: expected 'geometric' or 'paper', found {v!r}")
    return replace(p, method=v)


def _set_weights(v: Any, p: RunParams, where: str) -> RunParams:
    if not isinstance(v, str) or not v:
        raise UsageError(f"{where}: weights: expected a file path, found {v!r}")
    return replace(p, weights=v)


def _verifier(key: str) -> Callable[[Any, RunParams, str], RunParams]:
    def conv(v: Any, p: RunParams, where: str) -> RunParams:
        if v is False or v == "none":
            return replace(p, **{key: None})
        if v is True:
            v = "shipped"
        if not isinstance(v, str) or not v:
            raise UsageError(f"{where}: {key}: expected true, false, 'shipped', 'none' or a file path, found {v!r}")
        return replace(p, **{key: v})
    return conv


FILE_KEYS = ("weights", "thermal_verifier", "rgb_verifier")  # values that name a file
_NOT_FILES = ("shipped", "none")


def resolve_files(overrides: dict[str, Any], base_dir: Path, where: str) -> dict[str, Any]:
    """``overrides`` with its file keys (:data:`FILE_KEYS`) relative to ``base_dir`` made absolute.

    :raises UsageError: a named file does not exist.
    """
    out = dict(overrides)
    for key in FILE_KEYS:
        v = out.get(key)
        if not isinstance(v, str) or v in _NOT_FILES:
            continue
        path = Path(v) if Path(v).is_absolute() else (base_dir / v).resolve()
        if not path.is_file():
            raise UsageError(f"{where}: {key}: expected an existing file, found {str(path)!r}")
        out[key] = str(path)
    return out


def _set_every(v: Any, p: RunParams, where: str) -> RunParams:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise UsageError(f"{where}: every: expected an integer >= 1, found {v!r}")
    return replace(p, every=v)


def _set_cameras(v: Any, p: RunParams, where: str) -> RunParams:
    cams = tuple(c.strip() for c in v.split(",")) if isinstance(v, str) else tuple(v) if isinstance(v, list) else ()
    if not cams or any(c not in ("rgb", "thermal") for c in cams):
        raise UsageError(f"{where}: cameras: expected rgb and/or thermal, found {v!r}")
    return replace(p, cameras=cams)


def _window(key: str) -> Callable[[Any, RunParams, str], RunParams]:
    def conv(v: Any, p: RunParams, where: str) -> RunParams:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise UsageError(f"{where}: {key}: expected seconds >= 0, found {v!r}")
        return replace(p, **{key: float(v)})
    return conv


FLAT_KEYS: dict[str, Callable[[Any, RunParams, str], RunParams]] = {
    "lidar_length": _set_lidar_length,
    "iso_threshold": _set_iso_threshold,
    "method": _set_method,
    "weights": _set_weights,
    "thermal_verifier": _verifier("thermal_verifier"),
    "rgb_verifier": _verifier("rgb_verifier"),
    "every": _set_every,
    "cameras": _set_cameras,
    "start_s": _window("start_s"),
    "end_s": _window("end_s"),
}
# Tables that override fields of a nested params dataclass, e.g. ``[set.thermal] min_contrast = 8``.
TABLE_KEYS = ("thermal", "thermal_static", "thermal_background", "lidar", "modality", "localize", "fusion",
              "tracker_rgb", "tracker_thermal", "drone", "verify")


def _convert_like(cur: Any, v: Any, where: str) -> Any:
    """``v`` (a TOML value) converted to the type of the current value ``cur``."""
    if isinstance(cur, bool):
        ok = isinstance(v, bool)
    elif isinstance(cur, int):
        ok = isinstance(v, int) and not isinstance(v, bool)
    elif isinstance(cur, float):
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        v = float(v) if ok else v
    elif isinstance(cur, str):
        ok = isinstance(v, str)
    elif isinstance(cur, tuple):
        ok = isinstance(v, list)

        def tup(x: Any) -> Any:
            return tuple(tup(e) for e in x) if isinstance(x, list) else x
        v = tup(v) if ok else v
    else:  # None or another type: take the TOML value as it is
        ok = not isinstance(v, dict)
    if not ok:
        raise UsageError(f"{where}: expected a {type(cur).__name__} like {cur!r}, found {v!r}")
    return v


def apply_overrides(base: RunParams, overrides: Mapping[str, Any], *, where: str = "sweep set") -> RunParams:
    """``base`` with the sweep keys ``overrides`` applied (flat keys first, then tables).

    :param where: what to name in error messages (file and set).
    :raises UsageError: an unknown key, a value of the wrong type or out of range.
    """
    p = base
    for key, v in overrides.items():
        if key in FLAT_KEYS:
            p = FLAT_KEYS[key](v, p, where)
        elif key not in TABLE_KEYS:
            known = ", ".join(sorted(FLAT_KEYS) + [f"[{t}]" for t in TABLE_KEYS])
            raise UsageError(f"{where}: unknown key {key!r}; expected one of: name, {known}")
    for key in TABLE_KEYS:
        if key not in overrides:
            continue
        table = overrides[key]
        cur = getattr(p, key)
        if not isinstance(table, dict) or not is_dataclass(cur):
            raise UsageError(f"{where}: {key}: expected a table of {key} fields, found {table!r}")
        names = {f.name for f in fields(cur)}
        kw = {}
        for k, v in table.items():
            if k not in names:
                raise UsageError(f"{where}: [{key}] has no key {k!r}; expected one of: {', '.join(sorted(names))}")
            kw[k] = _convert_like(getattr(cur, k), v, f"{where}: {key}.{k}")
        try:
            p = replace(p, **{key: replace(cur, **kw)})
        except (ValueError, TypeError) as e:
            raise UsageError(f"{where}: [{key}]: {e}") from None
    try:
        return replace(p)  # re-run RunParams' own checks
    except (ValueError, TypeError) as e:
        raise UsageError(f"{where}: {e}") from None
