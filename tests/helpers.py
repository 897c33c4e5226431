"""Builders shared by the end-to-end tests (fake data comes from sim/, files from the real writers)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def copy_without(src: Path, dst: Path, *, drop_topics: Iterable[str] = (), rename: dict[str, str] | None = None) -> Path:
    """Copy an MCAP recording leaving out ``drop_topics`` (and renaming topics), via the mcap library."""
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
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        w.finish()
    return dst
