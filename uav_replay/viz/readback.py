"""Read a ``.rrd`` back with the Rerun SDK (tests, ``frame`` consistency checks, reports).

Rerun 0.41: ``rr.chunk.RrdReader(path).stream().filter(content=...)`` yields chunks;
timestamp columns must be cast to int64 before ``to_pylist()`` (nanosecond timestamps overflow
Python datetimes).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import pyarrow as pa
import rerun as rr


def entity_paths(path: str | Path) -> set[str]:
    """Every entity path that holds data (recording store, not the blueprint)."""
    return {str(c.entity_path) for c in rr.chunk.RrdReader(path).stream()}


def column(path: str | Path, entity: str, component: str, *, timeline: str = "time") -> tuple[list[int], list[Any]]:
    """All rows of one component of one entity, sorted by ``timeline``.

    :param component: column name as stored, e.g. ``"Points3D:positions"``.
    :returns: ``(times, values)``; times are int64 (ns for timestamps, the index for sequences);
        static rows have time ``-1``.
    """
    rows: list[tuple[int, Any]] = []
    entity = entity if entity.startswith("/") else "/" + entity
    for chunk in rr.chunk.RrdReader(path).stream().filter(content=entity):
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        values = batch.column(component).to_pylist()
        if timeline in batch.schema.names:
            times = batch.column(timeline).cast(pa.int64()).to_pylist()
        else:
            times = [-1] * len(values)
        rows.extend(zip(times, values))
    rows.sort(key=lambda r: -1 if r[0] is None else r[0])
    return [r[0] for r in rows], [r[1] for r in rows]


def components(path: str | Path) -> dict[str, set[str]]:
    """Entity path -> set of component column names (for quick inspection)."""
    out: dict[str, set[str]] = defaultdict(set)
    for chunk in rr.chunk.RrdReader(path).stream():
        names = chunk.to_record_batch().schema.names
        out[str(chunk.entity_path)].update(n for n in names if ":" in n)
    return dict(out)


def has_blueprint(path: str | Path) -> bool:
    return len(rr.chunk.RrdReader(path).blueprints()) > 0
