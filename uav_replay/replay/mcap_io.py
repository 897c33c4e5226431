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
from mcap.records import Channel, ChunkIndex, Footer, Metadata, MetadataIndex, Schema, Statistics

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
            c = _parse(Channel, body)
            idx.channels[c.id] = c
        elif opcode == Opcode.CHUNK_INDEX:
            chunk_indexes.append(_parse(ChunkIndex, body))
        elif opcode == Opcode.STATISTICS:
            idx.statistics = _parse(Statistics, body)
        elif opcode == Opcode.METADATA_INDEX:
            idx.metadata_indexes.append(_parse(MetadataIndex, body))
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
            if opcode == Opcode.SCHEMA:
                s = _parse(Schema, data)
                idx.schemas[s.id] = s
            elif opcode == Opcode.CHANNEL:
                c = _parse(Channel, data)
                idx.channels[c.id] = c
            elif opcode == Opcode.METADATA:
                idx.metadata.append(_parse(Metadata, data))
            else:
                rs = ReadDataStream(io.BytesIO(data))
                idx.header_profile = rs.read_prefixed_string()
                idx.header_library = rs.read_prefixed_string()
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
        try:
            self.size = os.fstat(self._f.fileno()).st_size
            self.index = index_file(self._f, self.size)
        except BaseException:
            self._f.close()
            raise
        self._chan_cache: dict[int, tuple[str, str, str, str]] = {}
        self._channels_complete = bool(self.index.channels) and (
            self.index.statistics is None or self.index.statistics.channel_count <= len(self.index.channels)
        ) or not any(b.is_chunk for b in self.index.blocks)
        self._damaged_blocks: set[int] = set()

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
            self._f.seek(mi.offset)
            buf = self._f.read(mi.length)
            opcode, length = _REC.unpack_from(buf, 0)
            if opcode == Opcode.METADATA:
                out.append(_parse(Metadata, buf[RECORD_HEADER_SIZE:RECORD_HEADER_SIZE + length]))
        return out

    # -- blocks -----------------------------------------------------------------------------
    def _damage(self, block: Block, reason: str) -> None:
        if block.offset in self._damaged_blocks:
            return
        self._damaged_blocks.add(block.offset)
        self.index.recovered = True
        self.index.bytes_dropped += block.end - block.offset
        self.index.warnings.append(
            f"{os.path.basename(self.path)}: {reason} in the block at byte {block.offset}; "
            f"its {block.end - block.offset} bytes dropped")

    def _chunk_records(self, block: Block) -> bytes:
        """Read, decompress and check one chunk; returns its uncompressed records."""
        f = self._f
        f.seek(block.offset)
        head = f.read(RECORD_HEADER_SIZE + 64)
        opcode, _length = _REC.unpack_from(head, 0)
        if opcode != Opcode.CHUNK:
            raise McapDamage(f"expected a chunk record, found opcode {opcode:#04x}")
        _, _, usize, crc, clen = _CHUNK_HEAD.unpack_from(head, RECORD_HEADER_SIZE)
        if clen > 32:
            head += f.read(clen)
        ch = _read_chunk_head(head, 0)
        if ch is None:
            raise McapDamage("chunk header cut short")
        _, _, compression, p = ch
        (rlen,) = _U64.unpack_from(head, p - 8)
        f.seek(block.offset + p)
        data = f.read(min(rlen, block.end - block.offset - p))
        if not block.partial and len(data) != rlen:
            raise McapDamage(f"chunk records of {rlen} bytes expected, {len(data)} found")
        if compression == "":
            out = data
        elif compression == "zstd":
            import zstandard

            if block.partial:
                out = zstandard.ZstdDecompressor().decompressobj().decompress(data)
            else:
                out = zstandard.decompress(data, usize)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.LZ4FrameDecompressor().decompress(data) if block.partial else lz4.frame.decompress(data)
        else:
            raise McapDamage(f"unsupported chunk compression {compression!r}")
        if not block.partial:
            if len(out) != usize:
                raise McapDamage(f"chunk decompressed to {len(out)} bytes, header says {usize}")
            if self.validate_crcs and crc != 0 and zlib.crc32(out) != crc:
                raise McapDamage(f"chunk CRC mismatch (expected {crc:#010x}, found {zlib.crc32(out):#010x})")
        return out

    def _load(self, block: Block, topics: frozenset[str] | None, start_ns: int | None, end_ns: int | None,
              *, collect: bool = True) -> list[_Item]:
        """Read one block; returns its messages inside the window, in file order."""
        items: list[_Item] = []
        if block.offset in self._damaged_blocks and not block.partial:
            return items
        try:
            if block.is_chunk:
                buf = self._chunk_records(block)
            else:
                self._f.seek(block.offset)
                buf = self._f.read(block.end - block.offset)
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
                    items.append((lt, block.offset, n, RawMessage(
                        names[0], cid, seq, lt, pt, buf[b0 + MESSAGE_HEADER_SIZE:b1], names[1], names[2], names[3], fi)))
                elif opcode == Opcode.SCHEMA:
                    s = _parse(Schema, buf[b0:b1])
                    self.index.schemas[s.id] = s
                elif opcode == Opcode.CHANNEL:
                    c = _parse(Channel, buf[b0:b1])
                    self.index.channels[c.id] = c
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
                      end_ns: int | None = None, log_time_order: bool = True) -> Iterator[RawMessage]:
        """Messages with ``start_ns <= log_time < end_ns`` on ``topics`` (None = all).

        :param log_time_order: True: ascending log_time, equal times in file order, one block
            loaded at a time unless blocks overlap in time. False: file order.
        """
        blocks = self._blocks(topics, start_ns, end_ns)
        if not log_time_order:
            for b in blocks:
                for item in self._load(b, topics, start_ns, end_ns):
                    yield item[3]
            return
        heap: list[tuple] = [(b.start_ns, b.offset, -1, None, b) for b in blocks]
        heapq.heapify(heap)
        pop, push = heapq.heappop, heapq.heappush
        while heap:
            _, _, _, items, j = pop(heap)
            if items is None:
                items = self._load(j, topics, start_ns, end_ns)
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

    def close(self) -> None:
        self._f.close()
