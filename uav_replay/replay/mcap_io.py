"""Low-level MCAP record reading of our own, where the ``mcap`` package (1.6.0) falls short.

What ``mcap`` gets wrong and this module replaces (its record classes are reused for parsing
everything but messages):

* ``SeekingReader.iter_messages`` looks schemas and channels up in the summary only, so a
  chunk-indexed file whose schemas/channels live only inside chunks raises ``KeyError``
  (112 valid conformance files).
* ``breakup_chunk`` does not skip the padding a record may carry after its known fields, so a
  padded Schema or Channel inside a chunk desynchronises the rest of the chunk.
* on a truncated or corrupt file the seeking reader fails at once, and the streaming reader in
  log-time order loads the whole file into memory.

The unit of loading is a :class:`Block`: one Chunk record, or a run of top-level records (for
unchunked files). :class:`McapFile` finds the blocks from the summary's chunk indexes when the
file has them, else by one sequential scan of record headers (seeking over payloads). Reading
in log-time order heap-merges blocks, loading a block only when its start time is reached, so
memory is bounded by the blocks whose time ranges overlap (one, for a normally written file).
"""

from __future__ import annotations

import heapq
import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Iterator, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, ChunkIndex, Footer, Metadata, MetadataIndex, Schema,
                          Statistics)

MAGIC = b"\x89MCAP0\r\n"
MAGIC_SIZE = 8
RECORD_HEADER_SIZE = 9  # opcode u8 + length u64
FOOTER_RECORD_SIZE = RECORD_HEADER_SIZE + 20
MESSAGE_HEADER_SIZE = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64
# A run of top-level (unchunked) records is cut into blocks of about this many bytes.
TOP_LEVEL_BLOCK_BYTES = 4 * 1024 * 1024

_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed_size, crc, compression length
_U64 = struct.Struct("<Q")
_DECOMPRESSIONS = ("", "zstd", "lz4")
# Chunks up to this size (compressed and uncompressed) are read and decompressed into reused
# buffers; bigger ones get buffers of their own.
_MAX_REUSED_BYTES = 256 * 1024 * 1024


def _trusted_size(compressed_bytes: int) -> int:
    """The largest declared uncompressed size allocated up front for ``compressed_bytes`` of
    input; beyond it, output grows with what the data really holds (a corrupt or hostile
    length field must not allocate gigabytes)."""
    return max(64 * 1024 * 1024, 1024 * compressed_bytes)


def _same(b: bytes) -> bytes:
    return b


class _Buffers:
    """Reusable read (``src``) and decompress (``dst``) buffers of one fetching thread."""

    __slots__ = ("src", "dst")

    def __init__(self) -> None:
        self.src = bytearray()
        self.dst = bytearray()

    def read_src(self, fd: int, n: int, offset: int) -> memoryview:
        if len(self.src) < n:
            self.src = bytearray(n)
        view = memoryview(self.src)[:n]
        got = 0
        while got < n:
            k = os.preadv(fd, [view[got:]], offset + got)
            if k <= 0:
                break
            got += k
        return view[:got]


def _zstd_into(data: memoryview | bytes, usize: int, bufs: _Buffers) -> memoryview:
    """Decompress one zstd frame into ``bufs.dst``; returns the view of what it produced.

    Declared sizes beyond :func:`_trusted_size` are decompressed in steps, the buffer grown as
    data really arrives, so a corrupt size never allocates more than the frame holds.
    """
    import zstandard

    target = min(usize, _trusted_size(len(data)))
    if len(bufs.dst) < target:
        bufs.dst = bytearray(target)
    reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=False)
    got = 0
    with reader:
        while True:
            if got == len(bufs.dst):
                if got >= usize:
                    if reader.read(1):
                        raise McapDamage(f"chunk decompresses to more than the {usize} bytes its header says")
                    break
                grown = bytearray(min(usize, 2 * got + (1 << 20)))
                grown[:got] = bufs.dst[:got]
                bufs.dst = grown
            k = reader.readinto(memoryview(bufs.dst)[got:usize])
            if k == 0:
                break
            got += k
    return memoryview(bufs.dst)[:got]


class McapDamage(Exception):
    """Internal: a block could not be read; carries the reason for the warning."""


@dataclass(frozen=True, slots=True)
class Block:
    """One unit of loading: a Chunk record or a run of top-level records.

    :param offset: file offset of the first record (the chunk's opcode byte), bytes.
    :param end: file offset just past the last record, bytes.
    :param start_ns: earliest message log_time inside (chunk header / index value), ns.
    :param end_ns: latest message log_time inside, ns.
    :param is_chunk: True for a Chunk record.
    :param channel_ids: channels known to have messages here (from message index offsets);
        None when unknown.
    :param partial: True for a chunk cut by the end of the file (decoded as far as it goes).
    """

    offset: int
    end: int
    start_ns: int
    end_ns: int
    is_chunk: bool
    channel_ids: frozenset[int] | None = None
    partial: bool = False


@dataclass(slots=True)
class FileIndex:
    """What :func:`index_file` learnt about one file before reading any message."""

    blocks: list[Block]
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    statistics: Statistics | None = None
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)  # scanned files: read in passing
    attachment_offsets: list[tuple[int, int]] = field(default_factory=list)  # (offset, record length)
    has_summary: bool = False
    compression: set[str] = field(default_factory=set)
    warnings: list[str] = field(default_factory=list)
    bytes_dropped: int = 0
    recovered: bool = False
    header_profile: str = ""
    header_library: str = ""


def _parse(cls: Any, body: bytes) -> Any:
    """Parse a record body with ``mcap``'s own reader for ``cls`` (trailing padding ignored)."""
    return cls.read(ReadDataStream(io.BytesIO(body)))


def _iter_records(buf: bytes | memoryview, pos: int, end: int) -> Iterator[tuple[int, int, int]]:
    """Yield ``(opcode, body_start, body_end)`` of each complete record in ``buf[pos:end]``.

    Stops silently at an incomplete record; the caller compares the last ``body_end`` with
    ``end`` to tell a clean end from a cut one.
    """
    unpack = _REC.unpack_from
    while pos + RECORD_HEADER_SIZE <= end:
        opcode, length = unpack(buf, pos)
        body = pos + RECORD_HEADER_SIZE
        if body + length > end:
            return
        yield opcode, body, body + length
        pos = body + length


def _add_channel(idx: FileIndex, c: Channel, *, warn: bool = True) -> None:
    """Record a channel; a second, different definition of the same id wins, with a warning
    (messages after it are attributed to it, as a streaming reader would)."""
    old = idx.channels.get(c.id)
    if warn and old is not None and (old.topic, old.schema_id, old.message_encoding) != (c.topic, c.schema_id,
                                                                              c.message_encoding):
        w = (f"channel id {c.id} defined twice: {old.topic!r} then {c.topic!r}; messages on id {c.id} after "
             f"the second definition are read as {c.topic!r}")
        if w not in idx.warnings:
            idx.warnings.append(w)
    idx.channels[c.id] = c


def read_footer(f: Any, size: int) -> Footer | None:
    """The Footer record, or None when the file does not end with footer + magic (cut off)."""
    if size < 2 * MAGIC_SIZE + FOOTER_RECORD_SIZE:
        return None
    f.seek(size - MAGIC_SIZE - FOOTER_RECORD_SIZE)
    tail = f.read(MAGIC_SIZE + FOOTER_RECORD_SIZE)
    if tail[-MAGIC_SIZE:] != MAGIC:
        return None
    opcode, length = _REC.unpack_from(tail, 0)
    if opcode != Opcode.FOOTER or length != 20:
        return None
    return _parse(Footer, tail[RECORD_HEADER_SIZE:RECORD_HEADER_SIZE + 20])


def index_file(f: Any, size: int) -> FileIndex:
    """Index one open MCAP file: from its summary when it has chunk indexes, else by a scan.

    :raises McapDamage: when the file does not start with the MCAP magic.
    """
    f.seek(0)
    head = f.read(MAGIC_SIZE + RECORD_HEADER_SIZE)
    if head[:MAGIC_SIZE] != MAGIC:
        raise McapDamage(f"expected MCAP magic {MAGIC!r}, found {head[:MAGIC_SIZE]!r}")
    footer = read_footer(f, size)
    idx = FileIndex(blocks=[])
    chunk_indexes: list[ChunkIndex] = []
    if footer is not None and footer.summary_start:
        try:
            chunk_indexes = _read_summary(f, size, footer, idx)
        except (struct.error, McapDamage, UnicodeDecodeError, ValueError) as e:
            idx.warnings.append(f"summary unreadable ({e}); scanned the data section instead")
            idx.recovered = True
            idx.schemas.clear()
            idx.channels.clear()
            idx.statistics = None
            idx.metadata_indexes.clear()
            idx.attachment_offsets.clear()
            idx.has_summary = False
            chunk_indexes = []
    if idx.has_summary and chunk_indexes:
        for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
            ids = frozenset(ci.message_index_offsets) if ci.message_index_offsets else None
            idx.blocks.append(Block(ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                                    ci.message_start_time, ci.message_end_time, True, ids))
            idx.compression.add(ci.compression or "none")
        _read_header(f, idx)
        return idx
    idx.channels.clear()  # the scan meets every definition in file order
    _scan(f, size, footer, idx)
    return idx


def _read_header(f: Any, idx: FileIndex) -> None:
    f.seek(MAGIC_SIZE)
    head = f.read(RECORD_HEADER_SIZE)
    if len(head) == RECORD_HEADER_SIZE:
        opcode, length = _REC.unpack(head)
        if opcode == Opcode.HEADER and length < 1 << 20:
            body = f.read(length)
            rs = ReadDataStream(io.BytesIO(body))
            try:
                idx.header_profile = rs.read_prefixed_string()
                idx.header_library = rs.read_prefixed_string()
            except Exception:  # noqa: BLE001 - header strings are informative only
                pass


def _read_summary(f: Any, size: int, footer: Footer, idx: FileIndex) -> list[ChunkIndex]:
    """Fill ``idx`` from the summary section; returns its chunk indexes."""
    end = size - MAGIC_SIZE - FOOTER_RECORD_SIZE
    if not (MAGIC_SIZE <= footer.summary_start <= end):
        raise McapDamage(f"summary start {footer.summary_start} outside the file (size {size})")
    f.seek(footer.summary_start)
    buf = f.read(end - footer.summary_start)
    chunk_indexes: list[ChunkIndex] = []
    for opcode, b0, b1 in _iter_records(buf, 0, len(buf)):
        body = buf[b0:b1]
        if opcode == Opcode.SCHEMA:
            s = _parse(Schema, body)
            idx.schemas[s.id] = s
        elif opcode == Opcode.CHANNEL:
            _add_channel(idx, _parse(Channel, body), warn=False)  # the data section says it first
        elif opcode == Opcode.CHUNK_INDEX:
            chunk_indexes.append(_parse(ChunkIndex, body))
        elif opcode == Opcode.STATISTICS:
            idx.statistics = _parse(Statistics, body)
        elif opcode == Opcode.METADATA_INDEX:
            idx.metadata_indexes.append(_parse(MetadataIndex, body))
        elif opcode == Opcode.ATTACHMENT_INDEX:
            ai = _parse(AttachmentIndex, body)
            idx.attachment_offsets.append((ai.offset, ai.length))
    for ci in chunk_indexes:
        if ci.chunk_start_offset + ci.chunk_length > size:
            raise McapDamage(f"chunk index points past the end of the file ({ci.chunk_start_offset})")
    idx.has_summary = True
    return chunk_indexes


def _read_chunk_head(buf: bytes, pos: int) -> tuple[int, int, str, int] | None:
    """``(start_ns, end_ns, compression, records_offset)`` of a chunk record at ``buf[pos]``,
    None when ``buf`` is too short to hold the chunk's header fields."""
    p = pos + RECORD_HEADER_SIZE
    if len(buf) < p + _CHUNK_HEAD.size:
        return None
    start, end, _usize, _crc, clen = _CHUNK_HEAD.unpack_from(buf, p)
    p += _CHUNK_HEAD.size
    if len(buf) < p + clen + 8:
        return None
    compression = bytes(buf[p:p + clen]).decode("utf-8", "replace")
    return start, end, compression, p + clen + 8


def _scan(f: Any, size: int, footer: Footer | None, idx: FileIndex) -> None:
    """Find the blocks of a file without chunk indexes by walking its record headers.

    Payloads are skipped with a seek; top-level Schema, Channel, Header and Metadata records
    are parsed in passing. A record that runs past the end of the file ends the scan: the file
    was cut there (a chunk whose header survives becomes a ``partial`` block).
    """
    pos = MAGIC_SIZE
    run_start = -1
    run_lo = run_hi = 0
    clean = False

    def close_run(at: int) -> None:
        nonlocal run_start
        if run_start >= 0:
            idx.blocks.append(Block(run_start, at, run_lo, run_hi, False))
            run_start = -1

    while pos + RECORD_HEADER_SIZE <= size:
        f.seek(pos)
        head = f.read(RECORD_HEADER_SIZE + 64)
        opcode, length = _REC.unpack_from(head, 0)
        body = pos + RECORD_HEADER_SIZE
        rec_end = body + length
        if rec_end > size:
            if opcode == Opcode.CHUNK:
                ch = _read_chunk_head(head, 0)
                if ch is not None and ch[3] < size - pos:
                    close_run(pos)
                    idx.blocks.append(Block(pos, size, ch[0], ch[1], True, partial=True))
                    idx.compression.add(ch[2] or "none")
            break
        if opcode == Opcode.MESSAGE:
            if length < MESSAGE_HEADER_SIZE:
                break
            (log_time,) = _U64.unpack_from(head, RECORD_HEADER_SIZE + 6)
            if run_start < 0:
                run_start, run_lo, run_hi = pos, log_time, log_time
            else:
                run_lo, run_hi = min(run_lo, log_time), max(run_hi, log_time)
        elif opcode == Opcode.CHUNK:
            close_run(pos)
            ch = _read_chunk_head(head, 0)
            if ch is None:
                break
            idx.blocks.append(Block(pos, rec_end, ch[0], ch[1], True))
            idx.compression.add(ch[2] or "none")
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.HEADER):
            data = head[RECORD_HEADER_SIZE:] if length <= 64 else head[RECORD_HEADER_SIZE:] + f.read(length - 64)
            data = data[:length]
            try:
                if opcode == Opcode.SCHEMA:
                    s = _parse(Schema, data)
                    idx.schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    _add_channel(idx, _parse(Channel, data))
                elif opcode == Opcode.METADATA:
                    idx.metadata.append(_parse(Metadata, data))
                else:
                    rs = ReadDataStream(io.BytesIO(data))
                    idx.header_profile = rs.read_prefixed_string()
                    idx.header_library = rs.read_prefixed_string()
            except Exception as e:  # noqa: BLE001 - a damaged record is skipped, the scan goes on
                idx.recovered = True
                idx.bytes_dropped += RECORD_HEADER_SIZE + length
                idx.warnings.append(f"unreadable {Opcode(opcode).name.lower()} record at byte {pos} "
                                    f"({type(e).__name__}: {e}); skipped")
        elif opcode == Opcode.ATTACHMENT:
            idx.attachment_offsets.append((pos, RECORD_HEADER_SIZE + length))
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            close_run(pos)
            clean = True
            pos = rec_end
            break
        if run_start >= 0 and rec_end - run_start >= TOP_LEVEL_BLOCK_BYTES:
            close_run(rec_end)
        pos = rec_end
    close_run(pos)
    if not clean:
        idx.recovered = True
        idx.bytes_dropped += size - pos
        idx.warnings.append(
            f"file ends without a data-end record (cut off?): read up to byte {pos} of {size}, "
            f"{size - pos} bytes dropped")
    if not idx.compression and not any(b.is_chunk for b in idx.blocks):
        idx.compression.add("unchunked")


class RawMessage(NamedTuple):
    """One message as stored: MCAP fields plus its channel's names, without decoding.

    :param log_time_ns: MCAP log_time (host receive time), ns.
    :param publish_time_ns: MCAP publish_time, ns.
    :param file_index: which file of a multi-file source (0 for a single file).
    """

    topic: str
    channel_id: int
    sequence: int
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    schema_name: str
    schema_encoding: str
    message_encoding: str
    file_index: int


# (log_time_ns, block_offset, index_in_block, RawMessage): sorts into log-time, then file order.
_Item = tuple[int, int, int, RawMessage]


class McapFile:
    """One open MCAP file: its index, and message iteration by blocks.

    :param path: the file.
    :param file_index: position in a multi-file source, copied into every :class:`RawMessage`.
    :param validate_crcs: check each chunk's CRC of its uncompressed records (a mismatch drops
        the chunk with a warning).
    :raises McapDamage: the file does not start with the MCAP magic.
    """

    def __init__(self, path: str | os.PathLike, *, file_index: int = 0, validate_crcs: bool = True) -> None:
        self.path = os.fspath(path)
        self.file_index = file_index
        self.validate_crcs = validate_crcs
        self._f = open(self.path, "rb")
        self._fd = self._f.fileno()
        try:
            self.size = os.fstat(self._f.fileno()).st_size
            try:
                self.index = index_file(self._f, self.size)
            except (McapDamage, OSError):
                raise
            except Exception as e:  # noqa: BLE001 - whatever else a hostile file provokes
                raise McapDamage(f"unreadable structure ({type(e).__name__}: {e})") from None
        except BaseException:
            self._f.close()
            raise
        self._chan_cache: dict[int, tuple[str, str, str, str]] = {}
        self._channels_complete = bool(self.index.channels) and (
            self.index.statistics is None or self.index.statistics.channel_count <= len(self.index.channels)
        ) or not any(b.is_chunk for b in self.index.blocks)
        self._damaged_blocks: set[int] = set()
        # Chunks whose CRC already matched in this process (offsets): ``run`` reads the file twice
        # (the check's pass, then the replay), and a second CRC costs ~0.3 s per GB for nothing.
        self._verified_blocks: set[int] = set()

    # -- channels ---------------------------------------------------------------------------
    def channels(self) -> dict[int, Channel]:
        """Every channel of the file (loads all chunks once if the summary does not list them)."""
        if not self._channels_complete:
            for b in self.index.blocks:
                if b.is_chunk:
                    self._load(b, None, None, None, collect=False)
            self._channels_complete = True
        return self.index.channels

    def _channel_names(self, channel_id: int) -> tuple[str, str, str, str] | None:
        names = self._chan_cache.get(channel_id)
        if names is None:
            ch = self.index.channels.get(channel_id)
            if ch is None:
                return None
            schema = self.index.schemas.get(ch.schema_id) if ch.schema_id else None
            names = (ch.topic, schema.name if schema else "", schema.encoding if schema else "",
                     ch.message_encoding)
            self._chan_cache[channel_id] = names
        return names

    # -- metadata ---------------------------------------------------------------------------
    def metadata(self) -> list[Metadata]:
        """All Metadata records (through the summary's metadata index when there is one)."""
        if not self.index.metadata_indexes:
            return list(self.index.metadata)
        out = []
        for mi in self.index.metadata_indexes:
            buf = self._read_at(mi.offset, min(mi.length, max(0, self.size - mi.offset)))
            try:
                opcode, length = _REC.unpack_from(buf, 0)
                if opcode == Opcode.METADATA and RECORD_HEADER_SIZE + length <= len(buf):
                    out.append(_parse(Metadata, buf[RECORD_HEADER_SIZE:RECORD_HEADER_SIZE + length]))
                else:
                    raise McapDamage(f"expected a metadata record of {mi.length} bytes")
            except Exception as e:  # noqa: BLE001 - a damaged metadata record must not stop a read
                w = (f"{os.path.basename(self.path)}: metadata {mi.name!r} at byte {mi.offset} unreadable "
                     f"({type(e).__name__}: {e}); skipped")
                if w not in self.index.warnings:
                    self.index.warnings.append(w)
        return out

    def attachments(self) -> list[Attachment]:
        """Every readable Attachment record (a damaged one is skipped with a warning)."""
        out = []
        for offset, length in self.index.attachment_offsets:
            buf = self._read_at(offset, length)
            try:
                opcode, n = _REC.unpack_from(buf, 0)
                if opcode != Opcode.ATTACHMENT or RECORD_HEADER_SIZE + n > len(buf):
                    raise McapDamage(f"expected an attachment record of {length} bytes")
                out.append(_parse(Attachment, buf[RECORD_HEADER_SIZE:RECORD_HEADER_SIZE + n]))
            except Exception as e:  # noqa: BLE001 - a damaged attachment must not stop a read
                self.index.warnings.append(f"{os.path.basename(self.path)}: attachment at byte {offset} "
                                           f"unreadable ({type(e).__name__}: {e}); skipped")
        return out

    # -- blocks -----------------------------------------------------------------------------
    def _damage(self, block: Block, reason: str) -> None:
        if block.offset in self._damaged_blocks:
            return
        self._damaged_blocks.add(block.offset)
        self.index.recovered = True
        if not block.partial:  # a partial block's bytes were counted by the scan that found the cut
            self.index.bytes_dropped += block.end - block.offset
        self.index.warnings.append(
            f"{os.path.basename(self.path)}: {reason} in the block at byte {block.offset}; "
            f"its {block.end - block.offset} bytes dropped")

    def _read_at(self, offset: int, n: int) -> bytes:
        """``n`` bytes at ``offset`` (fewer at the end of the file); no shared seek position, so
        the prefetch thread and the caller's thread can both read."""
        return os.pread(self._fd, n, offset)

    def _chunk_records(self, block: Block, bufs: _Buffers | None = None) -> bytes | memoryview:
        """Read, decompress and check one chunk; returns its uncompressed records.

        Reads only the chunk's header fields and its compressed records; decompression (known
        size) and the CRC both release the GIL, so this runs well in the prefetch thread.

        :param bufs: reusable buffers to read and decompress into (zstd chunks): the result is
            then a view of ``bufs.dst``, valid until ``bufs`` is used again. Fresh buffers per
            chunk cost a page fault per 4 KiB in a thread's malloc arena (2x slower here).
        """
        head = self._read_at(block.offset, RECORD_HEADER_SIZE + 64)
        if len(head) < RECORD_HEADER_SIZE + _CHUNK_HEAD.size:
            raise McapDamage("chunk header cut short")
        opcode, _length = _REC.unpack_from(head, 0)
        if opcode != Opcode.CHUNK:
            raise McapDamage(f"expected a chunk record, found opcode {opcode:#04x}")
        _, _, usize, crc, clen = _CHUNK_HEAD.unpack_from(head, RECORD_HEADER_SIZE)
        if clen > 32:
            if clen > block.end - block.offset:
                raise McapDamage(f"chunk compression name of {clen} bytes in a {block.end - block.offset}-byte chunk")
            head += self._read_at(block.offset + len(head), clen)
        ch = _read_chunk_head(head, 0)
        if ch is None:
            raise McapDamage("chunk header cut short")
        _, _, compression, p = ch
        (rlen,) = _U64.unpack_from(head, p - 8)
        avail = block.end - block.offset - p
        if rlen > avail and not block.partial:
            raise McapDamage(f"chunk records of {rlen} bytes expected, {max(avail, 0)} found")
        want = max(0, min(rlen, avail))
        if bufs is not None and compression == "zstd" and not block.partial and want <= _MAX_REUSED_BYTES:
            data = bufs.read_src(self._fd, want, block.offset + p)
        else:
            data = self._read_at(block.offset + p, want)
        if not block.partial and len(data) != rlen:
            raise McapDamage(f"chunk records of {rlen} bytes expected, {len(data)} found")
        if compression not in _DECOMPRESSIONS:
            raise McapDamage(f"unsupported chunk compression {compression!r}")
        if compression == "zstd" and not block.partial and bufs is not None and usize <= _MAX_REUSED_BYTES:
            out = _zstd_into(data, usize, bufs)
        elif compression == "":
            out = data
        elif compression == "zstd":
            import zstandard

            if block.partial or usize > _trusted_size(len(data)):
                # Do not allocate what a (possibly corrupt) header declares: grow with the data.
                out = zstandard.ZstdDecompressor().decompressobj().decompress(data)
            else:
                out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        else:
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data) if block.partial else lz4.frame.decompress(data)
        if not block.partial:
            if len(out) != usize:
                raise McapDamage(f"chunk decompressed to {len(out)} bytes, header says {usize}")
            if self.validate_crcs and crc != 0 and block.offset not in self._verified_blocks:
                found = zlib.crc32(out)
                if found != crc:
                    raise McapDamage(f"chunk CRC mismatch (expected {crc:#010x}, found {found:#010x})")
                self._verified_blocks.add(block.offset)
        return out

    def _fetch(self, block: Block, bufs: _Buffers | None = None) -> bytes | memoryview | BaseException:
        """The records buffer of ``block``, or the exception that reading it raised (thread-safe:
        touches no shared state but ``bufs``, so it can run in the prefetch thread)."""
        try:
            if block.is_chunk:
                return self._chunk_records(block, bufs)
            return self._read_at(block.offset, block.end - block.offset)
        except Exception as e:  # noqa: BLE001 - handed to _load, which reports the damage
            return e

    def _load(self, block: Block, topics: frozenset[str] | None, start_ns: int | None, end_ns: int | None,
              *, collect: bool = True, fetched: bytes | memoryview | BaseException | None = None,
              payload_head: int | None = None) -> list[_Item]:
        """Read one block; returns its messages inside the window, in file order.

        :param fetched: the block's records as :meth:`_fetch` returned them (prefetched), or
            None to read them now.
        :param payload_head: keep only the first ``payload_head`` bytes of each payload (None: all).
        """
        items: list[_Item] = []
        if block.offset in self._damaged_blocks and not block.partial:
            return items
        try:
            buf = self._fetch(block) if fetched is None else fetched
            if isinstance(buf, BaseException):
                raise buf
            as_bytes = bytes if isinstance(buf, memoryview) else _same
            end = len(buf)
            last = 0
            fi = self.file_index
            unpack = _MSG.unpack_from
            names_of = self._channel_names
            cache = self._chan_cache
            n = 0
            for opcode, b0, b1 in _iter_records(buf, 0, end):
                last = b1
                if opcode == Opcode.MESSAGE:
                    if not collect:
                        continue
                    if b1 - b0 < MESSAGE_HEADER_SIZE:
                        raise McapDamage(f"message record of {b1 - b0} bytes")
                    cid, seq, lt, pt = unpack(buf, b0)
                    n += 1
                    if (start_ns is not None and lt < start_ns) or (end_ns is not None and lt >= end_ns):
                        continue
                    names = cache.get(cid) or names_of(cid)
                    if names is None:
                        self.channels()
                        names = names_of(cid)
                        if names is None:
                            raise McapDamage(f"message on channel {cid}, which no channel record defines")
                    if topics is not None and names[0] not in topics:
                        continue
                    d1 = b1 if payload_head is None else min(b1, b0 + MESSAGE_HEADER_SIZE + payload_head)
                    items.append((lt, block.offset, n, RawMessage(
                        names[0], cid, seq, lt, pt, as_bytes(buf[b0 + MESSAGE_HEADER_SIZE:d1]), names[1], names[2], names[3], fi)))
                elif opcode == Opcode.SCHEMA:
                    s = _parse(Schema, bytes(buf[b0:b1]))
                    self.index.schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    c = _parse(Channel, bytes(buf[b0:b1]))
                    _add_channel(self.index, c)
                    self._chan_cache.pop(c.id, None)
            if last != end and not block.partial:
                raise McapDamage(f"record cut at byte {last} of {end}")
            if block.partial and block.offset not in self._damaged_blocks:
                self._damaged_blocks.add(block.offset)  # report once; its bytes count as dropped
                self.index.warnings.append(
                    f"{os.path.basename(self.path)}: chunk at byte {block.offset} cut off by the end of the "
                    f"file: {n} complete messages recovered from its first {len(buf)} uncompressed bytes")
        except McapDamage as e:
            self._damage(block, str(e))
        except Exception as e:  # zstd/lz4 errors, bad strings: the block is damaged
            self._damage(block, f"{type(e).__name__}: {e}")
        return items

    def _blocks(self, topics: frozenset[str] | None, start_ns: int | None, end_ns: int | None) -> list[Block]:
        out = []
        for b in self.index.blocks:
            if start_ns is not None and b.end_ns < start_ns and not b.partial:
                continue
            if end_ns is not None and b.start_ns >= end_ns and not b.partial:
                continue
            if topics is not None and b.channel_ids is not None and self._channels_complete:
                chans = self.index.channels
                if not any(c in chans and chans[c].topic in topics for c in b.channel_ids):
                    continue
            out.append(b)
        return out

    def iter_messages(self, *, topics: frozenset[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None, log_time_order: bool = True,
                      prefetch: bool = True, payload_head: int | None = None) -> Iterator[RawMessage]:
        """Messages with ``start_ns <= log_time < end_ns`` on ``topics`` (None = all).

        :param log_time_order: True: ascending log_time, equal times in file order, one block
            loaded at a time unless blocks overlap in time. False: file order.
        :param prefetch: read, decompress and CRC-check the next block in a background thread
            while this one is parsed (one block ahead: memory grows by one block's records).
        :param payload_head: each message's ``data`` is only the first ``payload_head`` bytes of its
            payload (None: all of it). Reading header stamps needs a dozen bytes, and copying a GB
            of images out of the chunks only to drop them cost ~0.4 s per GB of the check's pass.
        """
        blocks = self._blocks(topics, start_ns, end_ns)
        # Blocks are loaded in (start_ns, offset) order in both modes' heaps; file order otherwise.
        order = blocks if not log_time_order else sorted(blocks, key=lambda b: (b.start_ns, b.offset))
        fetcher = _Prefetcher(self, order) if prefetch and len(order) > 1 else None
        load = self._load
        try:
            if not log_time_order:
                for b in order:
                    fetched = fetcher.take(b) if fetcher is not None else None
                    for item in load(b, topics, start_ns, end_ns, fetched=fetched, payload_head=payload_head):
                        yield item[3]
                return
            heap: list[tuple] = [(b.start_ns, b.offset, -1, None, b) for b in blocks]
            heapq.heapify(heap)
            pop, push = heapq.heappop, heapq.heappush
            while heap:
                _, _, _, items, j = pop(heap)
                if items is None:
                    fetched = fetcher.take(j) if fetcher is not None else None
                    items = load(j, topics, start_ns, end_ns, fetched=fetched, payload_head=payload_head)
                    fetched = None
                    if not items:
                        continue
                    items.sort()
                    j = 0
                n = len(items)
                while True:
                    yield items[j][3]
                    j += 1
                    if j == n:
                        break
                    nxt = items[j]
                    if heap and heap[0] < nxt:
                        push(heap, (nxt[0], nxt[1], nxt[2], items, j))
                        break
                items = nxt = None  # free this run's messages before the next block is loaded
        finally:
            if fetcher is not None:
                fetcher.close()

    def close(self) -> None:
        self._f.close()


class _Prefetcher:
    """Fetches blocks ahead, in a given order, on ``depth`` background threads.

    :meth:`take` returns the fetched buffer (or exception) of the block asked for and starts
    fetching the block ``depth`` after it; asked for a block out of order, it returns None (the
    caller reads it itself). At most ``depth`` fetches are in flight, so at most ``depth`` blocks'
    records wait. Two threads: decompression and CRC release the GIL, and one thread alone
    could not keep up with the parser on a zstd file (~3 s per GB against ~1 s of parsing).
    """

    def __init__(self, mcap_file: McapFile, order: list[Block], *, depth: int = 2) -> None:
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        self._file = mcap_file
        self._order = order
        self._next = 0  # index in order of the next block take() expects
        self._pool = ThreadPoolExecutor(max_workers=depth, thread_name_prefix="mcap-prefetch")
        # fetch i fills bufs[i % (depth + 1)]: the depth in flight and the one being parsed
        self._bufs = tuple(_Buffers() for _ in range(depth + 1))
        self._futures = deque(self._submit(i) for i in range(depth))
        self._submitted = depth

    def _submit(self, i: int):
        if i >= len(self._order):
            return None
        b = self._order[i]
        if b.offset in self._file._damaged_blocks and not b.partial:
            return None
        return self._pool.submit(self._file._fetch, b, self._bufs[i % len(self._bufs)])

    def take(self, block: Block) -> bytes | BaseException | None:
        i = self._next
        if i >= len(self._order) or self._order[i] is not block or not self._futures:
            return None
        fut = self._futures.popleft()
        self._next = i + 1
        # block i - 1 is parsed by now (its messages are copied out), so its buffers are free
        self._futures.append(self._submit(self._submitted))
        self._submitted += 1
        return fut.result() if fut is not None else None

    def close(self) -> None:
        for fut in self._futures:
            if fut is not None:
                fut.cancel()
        self._futures.clear()
        self._pool.shutdown(wait=True)
