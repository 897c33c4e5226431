"""Rebuild a damaged recording: every readable record into a new, fully indexed MCAP file.

What ``mcap recover`` does, on our reader: the input is read as far as it goes (cut-off files,
chunks with bad CRCs or compression, broken summaries), and every readable message, schema,
channel, metadata and attachment record is written into a fresh file with chunk indexes, a
summary and statistics. The input is never modified; the output goes to ``OUT.partial`` and is
renamed into place only when complete.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from uav_replay.errors import OutputExistsError, OutputWriteError, UsageError
from uav_replay.outputs import PartialLock

__all__ = ["RecoverResult", "recover"]


@dataclass(frozen=True, slots=True)
class RecoverResult:
    """What :func:`recover` kept and dropped.

    :param output: the repaired file (None when nothing was readable and nothing was written).
    :param messages: messages written.
    :param bytes_dropped: input bytes that were not part of a complete, valid record.
    :param warnings: one line per damage found (what was dropped and where).
    """

    output: Path | None
    messages: int
    schemas: int
    channels: int
    metadata: int
    attachments: int
    bytes_dropped: int
    input_bytes: int
    warnings: tuple[str, ...]

    @property
    def lossy(self) -> bool:
        """True when some of the input could not be recovered."""
        return self.bytes_dropped > 0 or bool(self.warnings)

    @property
    def nothing(self) -> bool:
        """True when no message was recovered from a damaged input."""
        return self.messages == 0 and self.lossy

    def summary_lines(self) -> list[str]:
        """The lines ``uav-replay recover`` prints."""
        kept = (f"kept {self.messages} messages, {self.channels} channels, {self.schemas} schemas, "
                f"{self.metadata} metadata, {self.attachments} attachments")
        lines = [kept]
        if self.lossy:
            lines.append(f"dropped {self.bytes_dropped} of {self.input_bytes} input bytes")
        lines.extend(f"warning: {w}" for w in self.warnings)
        if self.output is not None:
            lines.append(f"wrote {self.output} ({'lossy' if self.lossy else 'complete'})")
        return lines


def recover(paths: str | os.PathLike | Iterable[str | os.PathLike], output: str | os.PathLike, *,
            force: bool = False, chunk_size: int = 4 * 1024 * 1024) -> RecoverResult:
    """Copy every readable record of ``paths`` into a new indexed, zstd-chunked MCAP ``output``.

    Messages keep their channel, sequence, log and publish times and bytes, in file order (a
    multi-file bag: files one after the other, channels merged by topic and schema).

    :param paths: a file, a list of files or a rosbag2 folder.
    :param output: the repaired file; written as ``output.partial`` and renamed when complete.
    :param force: overwrite an existing ``output``.
    :raises ReplayError: the input is missing or not MCAP at all.
    :raises OutputExistsError: ``output`` exists and ``force`` is False.
    :raises UsageError: ``output`` is one of the inputs.
    :raises OutputBusyError: another process is writing ``output``.
    :raises OutputWriteError: ``output`` cannot be written (full disk, folder removed, refused):
        its ``.partial`` is removed.
    """
    from mcap.writer import CompressionType, Writer

    from uav_replay.replay.source import open_source

    out = Path(output)
    if out.exists() and not force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    with open_source(paths) as src:
        if any(out.exists() and out.resolve() == p.resolve() for p in src.paths):
            raise UsageError(f"output {out} is the input; recover never modifies its input")
        lock = PartialLock(out)  # OUT.partial, locked: a second writer gets OutputBusyError
        fh = lock.open()  # its failing writes raise OutputWriteError naming the path and the cause
        n_messages = 0
        schema_ids: dict[tuple[int, int], int] = {}  # (file, schema id) -> new id
        channel_ids: dict[tuple[int, int], int] = {}
        by_def: dict[tuple, int] = {}  # (topic, schema name, encodings) -> new channel id
        n_meta = n_att = 0
        try:
            with fh:
                w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
                f0 = src.files[0].index
                w.start(profile=f0.header_profile, library=f0.header_library or "uav-replay recover")

                def schema_for(fi: int, sid: int) -> int:
                    if sid == 0:
                        return 0
                    key = (fi, sid)
                    if key not in schema_ids:
                        s = src.files[fi].index.schemas.get(sid)
                        schema_ids[key] = 0 if s is None else w.register_schema(s.name, s.encoding, s.data)
                    return schema_ids[key]

                def channel_for(fi: int, cid: int) -> int:
                    key = (fi, cid)
                    new = channel_ids.get(key)
                    if new is None:
                        mf = src.files[fi]
                        ch = mf.index.channels[cid]
                        s = mf.index.schemas.get(ch.schema_id)
                        d = (ch.topic, s.name if s else "", s.encoding if s else "", ch.message_encoding)
                        new = by_def.get(d)
                        if new is None:
                            new = by_def[d] = w.register_channel(ch.topic, ch.message_encoding,
                                                                 schema_for(fi, ch.schema_id), dict(ch.metadata))
                        channel_ids[key] = new
                    return new

                for m in src.iter_raw(log_time_order=False):
                    w.add_message(channel_for(m.file_index, m.channel_id), m.log_time_ns, m.data, m.publish_time_ns,
                                  m.sequence)
                    n_messages += 1
                    fh.check()  # a chunk is buffered: a removed folder must not wait for its flush
                for fi, mf in enumerate(src.files):  # channels without (readable) messages
                    for cid in sorted(mf.index.channels):
                        channel_for(fi, cid)
                    for md in mf.metadata():
                        w.add_metadata(md.name, dict(md.metadata))
                        n_meta += 1
                    for a in mf.attachments():
                        w.add_attachment(create_time=a.create_time, log_time=a.log_time, name=a.name,
                                         media_type=a.media_type, data=a.data)
                        n_att += 1
                src._flush_warnings()  # log what metadata / attachment reads found  # noqa: SLF001
                w.finish()
                fh.sync()
        except OutputWriteError as e:
            raise OutputWriteError(f"{e}; {lock.discard()}") from None
        except BaseException:
            lock.discard()
            raise
        result = RecoverResult(out, n_messages, len(set(v for v in schema_ids.values() if v)),
                               len(set(channel_ids.values())), n_meta, n_att, src.bytes_dropped, src.size_bytes,
                               tuple(src.warnings))
    if result.nothing:
        lock.discard()
        return RecoverResult(None, 0, result.schemas, result.channels, result.metadata, result.attachments,
                             result.bytes_dropped, result.input_bytes, result.warnings)
    lock.commit()
    return result
