"""Builders shared by the end-to-end tests (fake data comes from sim/, files from the real writers)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Iterable

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

REPO = Path(__file__).resolve().parents[1]


def _shared_data() -> Path:
    """The real reference data (``../shared/data``), read in place.

    ``UAV_REPLAY_SHARED_DATA`` names it explicitly; else the folder beside this checkout; else,
    for a clone of a local checkout (``git clone . "$(mktemp -d)"``, as CI does), the folder beside
    the checkout it was cloned from. Without this a clone under /tmp skipped the 8 tests on real data.
    """
    if os.environ.get("UAV_REPLAY_SHARED_DATA"):
        return Path(os.environ["UAV_REPLAY_SHARED_DATA"])
    beside = REPO.parent / "shared" / "data"
    if beside.is_dir():
        return beside
    try:
        origin = subprocess.run(["git", "-C", str(REPO), "config", "--get", "remote.origin.url"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        origin = ""
    if origin and Path(origin).is_dir():
        return Path(origin).resolve().parent / "shared" / "data"
    return beside


SHARED_DATA = _shared_data()

# CI (``.ci/run``) sets this: there a missing data set is a failure, never a quiet skip.
STRICT_ENV = "UAV_REPLAY_REQUIRE_DATA"


def require_data(path: Path, what: str) -> Path:
    """``path`` when it exists. Otherwise the test is skipped (a checkout without ``../shared/data``)
    or, with ``$UAV_REPLAY_REQUIRE_DATA=1`` (CI), fails: a suite that silently skipped its tests on
    real data would pass without ever reading it."""
    import pytest

    if path.exists():
        return path
    msg = f"{what} not found at {path}"
    if os.environ.get(STRICT_ENV) == "1":
        pytest.fail(f"{msg} ({STRICT_ENV}=1: the real reference data must be there)")
    pytest.skip(msg)


def copy_without(src: Path, dst: Path, *, drop_topics: Iterable[str] = (), rename: dict[str, str] | None = None,
                 metadata: bool = True) -> Path:
    """Copy an MCAP recording leaving out ``drop_topics`` (and renaming topics; without its metadata
    records when ``metadata`` is False: another rig's recording, no simulator truth), via the mcap library."""
    drop = set(drop_topics)
    rename = rename or {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        header = reader.get_header()
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(profile=header.profile, library="uav-replay tests")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            if channel.topic in drop:
                continue
            if channel.id not in channel_ids:
                if schema is not None and schema.id not in schema_ids:
                    schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                channel_ids[channel.id] = w.register_channel(rename.get(channel.topic, channel.topic),
                                                             channel.message_encoding,
                                                             schema_ids.get(schema.id, 0) if schema else 0,
                                                             dict(channel.metadata))
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        for md in reader.iter_metadata() if metadata else ():
            w.add_metadata(md.name, md.metadata)
        w.finish()
    return dst


def constant_verifier(logit: float, modality: str = "thermal", *, width: int = 4):
    """A real :class:`CropVerifier` whose network answers ``sigmoid(logit)`` for any patch (its
    last layer's weights zero, its bias ``logit``): for tests of what is done with the verdict."""
    import torch

    from uav_replay.pipeline.verify import CropVerifier, PatchGeometry, build_net

    net = build_net(width)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.Linear):
                m.weight.zero_()
                m.bias.fill_(logit)
    return CropVerifier(net, modality=modality, geometry=PatchGeometry(), info={"constant_logit": logit})
