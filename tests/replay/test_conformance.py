"""Conformance: every file of the MCAP conformance suite gives exactly its oracle's messages.

The suite lives outside the repository (``../shared/data/mcap-conformance``, read in place);
the test is skipped with a reason when it is absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from tests.helpers import SHARED_DATA
from uav_replay.replay.source import open_source

DATA = SHARED_DATA / "mcap-conformance"
FILES = sorted(DATA.rglob("*.mcap")) if DATA.is_dir() else []

pytestmark = pytest.mark.skipif(not FILES, reason=f"MCAP conformance suite not found at {DATA}")


def _oracle(path: Path) -> list[tuple]:
    """(topic, channel_id, sequence, log_time, publish_time, data) in the oracle's file order."""
    records = json.loads(path.with_suffix(".json").read_text())["records"]
    topics: dict[int, str] = {}
    out = []
    for r in records:
        f = dict(r["fields"])
        if r["type"] == "Channel":
            topics[int(f["id"])] = f["topic"]
        elif r["type"] == "Message":
            cid = int(f["channel_id"])
            out.append((topics[cid], cid, int(f["sequence"]), int(f["log_time"]), int(f["publish_time"]),
                        bytes(int(b) for b in f["data"])))
    return out


def _key(m) -> tuple:
    return (m.topic, m.channel_id, m.sequence, m.log_time_ns, m.publish_time_ns, m.data)


def test_suite_is_complete() -> None:
    assert len(FILES) == 416


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_file_gives_oracle_messages(path: Path) -> None:
    expected = _oracle(path)
    with open_source(path) as src:
        in_file_order = [_key(m) for m in src.iter_raw(log_time_order=False)]
        in_time_order = [_key(m) for m in src.iter_raw()]
        assert src.warnings == [] and not src.recovered and src.bytes_dropped == 0
    assert in_file_order == expected
    # Stable sort: equal log times (TenMessages has 3, 3) keep file order.
    assert in_time_order == sorted(expected, key=lambda e: e[3])


def test_suite_includes_the_files_mcap_cannot_read() -> None:
    """mcap 1.6.0 raises KeyError on 112 of the files (schemas only inside chunks)."""
    failing = []
    for path in FILES:
        with open(path, "rb") as f:
            try:
                list(make_reader(f).iter_messages())
            except KeyError:
                failing.append(path)
    assert len(failing) == 112
    for path in failing[:: 8]:
        with open_source(path) as src:
            assert [_key(m) for m in src.iter_raw(log_time_order=False)] == _oracle(path)


def test_metadata_record_is_read() -> None:
    path = next(p for p in FILES if p.parent.name == "OneMetadata")
    oracle = json.loads(path.with_suffix(".json").read_text())["records"]
    meta = next(dict(r["fields"]) for r in oracle if r["type"] == "Metadata")
    with open_source(path) as src:
        assert src.metadata(meta["name"]) == meta["metadata"]
        assert src.metadata("no such name") is None
