"""The public reader: one MCAP file, a list of files, or a rosbag2 bag folder as one stream.

``open_source(paths)`` indexes every file (summary when present, else a scan of record headers),
and :meth:`Source.iter_raw` yields messages in log-time order, equal log times in file order and
then by file index, so a replay is deterministic. Damaged files (cut off, CRC mismatch, bad
chunk) are read as far as they go: :attr:`Source.warnings` says what was lost,
:attr:`Source.bytes_dropped` how much, :attr:`Source.recovered` that a fallback was needed.
"""

from __future__ import annotations

import heapq
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, NamedTuple, Sequence

from uav_replay.errors import ReplayError, SchemaError
from uav_replay.replay.decode import Decoders, DecodeUnavailable, has_record_type
from uav_replay.replay.mcap_io import McapDamage, McapFile, RawMessage
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Contract, Role
from uav_replay.schemas.records import Record

__all__ = ["open_source", "Source", "RawMessage", "DecodedMessage", "ChannelInfo", "bag_files"]

log = logging.getLogger("uav_replay")


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """One channel of a source.

    :param id: the MCAP channel id (of the first file that has the channel).
    :param message_count: messages on it per the summary statistics (summed over files), or
        None when a file has no statistics.
    """

    id: int
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    message_count: int | None


class DecodedMessage(NamedTuple):
    """A message decoded into one of our records; ``role`` from the contract by topic."""

    raw: RawMessage
    role: Role | None
    record: Record


_SPLIT_RE = re.compile(r"_(\d+)\.mcap$")


def _metadata_yaml_files(path: Path) -> list[str] | None:
    """``rosbag2_bagfile_information.relative_file_paths`` of a bag's ``metadata.yaml``.

    A small reader for the one list we need (no YAML library): block (``- a.mcap``) or flow
    (``[a.mcap, b.mcap]``) style.
    """
    lines = path.read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"^(\s*)relative_file_paths:\s*(.*)$", line)
        if not m:
            continue
        indent, rest = len(m.group(1)), m.group(2).strip()
        if rest.startswith("["):
            return [s.strip().strip("'\"") for s in rest.strip("[]").split(",") if s.strip()]
        out = []
        for nxt in lines[i + 1:]:
            item = re.match(r"^(\s*)-\s*(.+?)\s*$", nxt)
            if item and len(item.group(1)) >= indent:
                out.append(item.group(2).strip("'\""))
            elif nxt.strip():
                break
        return out
    return None


def bag_files(folder: Path) -> list[Path]:
    """The files of a rosbag2 folder in order: ``metadata.yaml``'s list, else ``*_N.mcap`` by N.

    :raises ReplayError: a folder without ``.mcap`` files.
    """
    meta = folder / "metadata.yaml"
    if meta.is_file():
        names = _metadata_yaml_files(meta)
        if names:
            return [folder / n for n in names]
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise ReplayError(f"expected .mcap files in the bag folder {folder}, found none")

    def key(p: Path) -> tuple[int, str]:
        m = _SPLIT_RE.search(p.name)
        return (int(m.group(1)) if m else -1, p.name)

    return sorted(files, key=key)


def _missing_splits(files: list[Path]) -> list[str]:
    """Names of ``*_N.mcap`` files absent from a bag's numbering (``_0, _2`` lacks ``_1``)."""
    by_stem: dict[str, set[int]] = {}
    for f in files:
        m = _SPLIT_RE.search(f.name)
        if m:
            by_stem.setdefault(f.name[:m.start()], set()).add(int(m.group(1)))
    out = []
    for stem, nums in by_stem.items():
        out.extend(f"{stem}_{i}.mcap" for i in range(min(nums), max(nums)) if i not in nums)
    return out


def _expand(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> tuple[list[Path], list[str]]:
    """The files to open, and warnings about files of a bag folder that are missing (a bag
    listed in ``metadata.yaml`` or numbered ``*_N.mcap`` is read without them)."""
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out: list[Path] = []
    warnings: list[str] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files = bag_files(p)
            present = [f for f in files if f.is_file()]
            if not present:
                raise ReplayError(f"expected the bag files of {p} ({', '.join(f.name for f in files)}), found none")
            warnings.extend(f"bag {p}: file {f.name} is missing; read without it (a gap in the recording)"
                            for f in files if not f.is_file())
            warnings.extend(f"bag {p}: file {name} is missing from the numbering; read without it"
                            for name in _missing_splits(present) if not (p / name).exists()
                            and not any(f.name == name for f in files))
            out.extend(present)
        else:
            out.append(p)
    if not out:
        raise ReplayError("expected at least one MCAP file, got an empty list")
    return out, warnings


class Source:
    """An opened recording; build with :func:`open_source`. Use as a context manager."""

    def __init__(self, files: Sequence[McapFile], *, contract: Contract = DEFAULT_CONTRACT) -> None:
        self._files = list(files)
        self.contract = contract
        self.paths = [Path(f.path) for f in self._files]
        self._decoders: dict[int, Decoders] = {}
        self._decode_warned: set[tuple[int, int]] = set()
        self._own_warnings: list[str] = []
        self._logged = [0] * len(self._files)  # per file: how many of its warnings were logged
        # the whole recording's StampIndex once read (replay/stamp_index.py; None before)
        self.stamps = None
        self._flush_warnings()

    # -- description ------------------------------------------------------------------------
    @property
    def files(self) -> list[McapFile]:
        return list(self._files)

    @property
    def channels(self) -> list[ChannelInfo]:
        """Channels of all files, merged by (topic, schema, encodings), in first-seen order."""
        merged: dict[tuple[str, str, str, str], ChannelInfo] = {}
        for f in self._files:
            stats = f.index.statistics
            for cid, ch in sorted(f.channels().items()):
                schema = f.index.schemas.get(ch.schema_id) if ch.schema_id else None
                key = (ch.topic, schema.name if schema else "", schema.encoding if schema else "",
                       ch.message_encoding)
                count = stats.channel_message_counts.get(cid, 0) if stats is not None else None
                prev = merged.get(key)
                if prev is None:
                    merged[key] = ChannelInfo(cid, *key, count)
                else:
                    total = None if prev.message_count is None or count is None else prev.message_count + count
                    merged[key] = ChannelInfo(prev.id, *key, total)
        return list(merged.values())

    def _time_bound(self, lo: bool) -> int | None:
        values = []
        for f in self._files:
            s = f.index.statistics
            if s is not None and s.message_count > 0 and not f.index.recovered:
                values.append(s.message_start_time if lo else s.message_end_time)
            else:
                blocks = f.index.blocks
                if blocks:
                    values.append(min(b.start_ns for b in blocks) if lo else max(b.end_ns for b in blocks))
        if not values:
            return None
        return min(values) if lo else max(values)

    @property
    def start_ns(self) -> int | None:
        """Earliest log_time, ns (statistics, else block headers); None with no messages."""
        return self._time_bound(True)

    @property
    def end_ns(self) -> int | None:
        """Latest log_time, ns (inclusive); None with no messages."""
        return self._time_bound(False)

    @property
    def size_bytes(self) -> int:
        return sum(f.size for f in self._files)

    @property
    def warnings(self) -> list[str]:
        """One line per skipped channel or recovered damage, in the order they happened."""
        out: list[str] = []
        for f in self._files:
            out.extend(f.index.warnings)
        out.extend(self._own_warnings)
        return out

    @property
    def bytes_dropped(self) -> int:
        """Bytes of the files that were not part of a complete, valid record (after iterating)."""
        return sum(f.index.bytes_dropped for f in self._files)

    @property
    def recovered(self) -> bool:
        """True when a file needed a fallback read (cut off, bad summary, damaged block)."""
        return any(f.index.recovered for f in self._files)

    def metadata(self, name: str) -> dict[str, str] | None:
        """The first Metadata record called ``name`` (e.g. ``"uav_replay.truth"``), or None."""
        for f in self._files:
            for m in f.metadata():
                if m.name == name:
                    return dict(m.metadata)
        return None

    # -- iteration --------------------------------------------------------------------------
    def _flush_warnings(self) -> None:
        for i, f in enumerate(self._files):
            for w in f.index.warnings[self._logged[i]:]:
                log.warning(w)
            self._logged[i] = len(f.index.warnings)

    def iter_raw(self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None,
                 *, log_time_order: bool = True, payload_head: int | None = None) -> Iterator[RawMessage]:
        """Messages with ``start_ns <= log_time < end_ns`` on ``topics`` (None = all topics).

        :param start_ns: inclusive lower bound on log_time, ns; None = from the start.
        :param end_ns: exclusive upper bound on log_time, ns; None = to the end.
        :param log_time_order: True: ascending log_time, equal times in file order then file
            index (memory: the chunks whose time ranges overlap). False: each file in file
            order, files one after the other.
        :param payload_head: ``data`` holds only the first ``payload_head`` bytes of each payload
            (enough for a header stamp, see :data:`STAMP_HEAD_BYTES`); None = the whole payload.
        """
        if isinstance(topics, str):
            topics = [topics]
        tset = frozenset(topics) if topics is not None else None
        iters = [f.iter_messages(topics=tset, start_ns=start_ns, end_ns=end_ns, log_time_order=log_time_order,
                                 payload_head=payload_head)
                 for f in self._files]
        try:
            if len(iters) == 1:
                yield from iters[0]
            elif not log_time_order:
                for it in iters:
                    yield from it
            else:
                yield from heapq.merge(*iters, key=_log_time)
        finally:
            self._flush_warnings()

    def iter_decoded(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> Iterator[DecodedMessage]:
        """Messages decoded into records, in log-time order.

        A channel whose schema or encoding cannot be decoded is skipped with one warning naming
        it; channels of types without a record of ours are skipped quietly, unless their topic
        is in ``topics``. Messages that fail to decode are skipped (one warning per channel).
        """
        if isinstance(topics, str):
            topics = [topics]
        requested = frozenset(topics) if topics is not None else frozenset()
        fns: dict[tuple[int, int], object] = {}
        role_of = self.contract.role_of
        roles: dict[str, Role | None] = {}
        for raw in self.iter_raw(topics, start_ns, end_ns):
            key = (raw.file_index, raw.channel_id)
            fn = fns.get(key, _UNSET)
            if fn is _UNSET:
                fn = self._make_decoder(raw, requested)
                fns[key] = fn
            if fn is None:
                continue
            try:
                record = fn(raw.data)  # type: ignore[operator]
            except Exception as e:  # noqa: BLE001 - a corrupt payload must not stop a replay
                self._warn_once(key, f"channel {raw.channel_id} {raw.topic!r} ({raw.schema_name}): message at "
                                     f"log_time {raw.log_time_ns} ns cannot be decoded ({type(e).__name__}: {e}); "
                                     f"such messages are skipped")
                continue
            if record is None:
                continue
            role = roles.get(raw.topic, _UNSET)
            if role is _UNSET:
                role = roles[raw.topic] = role_of(raw.topic)
            yield DecodedMessage(raw, role, record)  # type: ignore[arg-type]

    def _make_decoder(self, raw: RawMessage, requested: frozenset[str]):
        f = self._files[raw.file_index]
        ch = f.index.channels.get(raw.channel_id)
        schema = f.index.schemas.get(ch.schema_id) if ch is not None and ch.schema_id else None
        decs = self._decoders.get(raw.file_index)
        if decs is None:
            decs = self._decoders[raw.file_index] = Decoders()
        try:
            fn = decs.decoder_for(schema, raw.message_encoding, spec=self.contract.by_topic().get(raw.topic),
                                  first_message=lambda: self._first_payload(raw.file_index, raw.topic))
        except (DecodeUnavailable, SchemaError) as e:
            self._warn_once((raw.file_index, raw.channel_id),
                            f"channel {raw.channel_id} {raw.topic!r} ({raw.schema_name or 'no schema'}) skipped: {e}")
            return None
        if fn is None and raw.topic in requested:
            self._warn_once((raw.file_index, raw.channel_id),
                            f"channel {raw.channel_id} {raw.topic!r} skipped: no record type for schema "
                            f"{raw.schema_name or '(none)'!r} with encoding {raw.message_encoding!r}")
        return fn

    def _first_payload(self, file_index: int, topic: str) -> bytes | None:
        """The first payload of ``topic`` in one file (a JSON channel without a schema is read by
        the fields of its first message)."""
        for raw in self._files[file_index].iter_messages(topics=frozenset([topic]), log_time_order=False):
            return bytes(raw.data)
        return None

    def schema_of(self, file_index: int, channel_id: int):
        """The MCAP Schema record of a channel (None: schemaless or unknown)."""
        f = self._files[file_index]
        ch = f.index.channels.get(channel_id)
        return f.index.schemas.get(ch.schema_id) if ch is not None and ch.schema_id else None

    def stamp_reader(self, raw: RawMessage):
        """``bytes -> stamp ns | None`` for this message's channel (see ``decode.stamp_reader``)."""
        from uav_replay.replay.decode import stamp_reader

        return stamp_reader(self.schema_of(raw.file_index, raw.channel_id), raw.message_encoding,
                            self.contract.by_topic().get(raw.topic), topic=raw.topic)

    def field_maps(self) -> dict[str, "dict[str, str] | str"]:
        """Per topic read by field path: ``{record field: "path [unit]"}``, or the one-line reason
        it cannot be read (what :meth:`check_fields` raises). Only the channels known without
        reading chunks (the summary's; a file without one gets its channels checked as they are
        met, a failure then being a warning naming them)."""
        from uav_replay.replay.decode import by_field_path, field_map

        specs = self.contract.by_topic()
        out: dict[str, dict[str, str] | str] = {}
        for f in self._files:
            for cid, ch in sorted(f.index.channels.items()):
                spec = specs.get(ch.topic)
                schema = f.index.schemas.get(ch.schema_id) if ch.schema_id else None
                if spec is None or ch.topic in out or not by_field_path(spec, schema.name if schema else "",
                                                                        ch.message_encoding):
                    continue
                try:
                    fmap = field_map(schema, ch.message_encoding, spec,
                                     lambda f=f, t=ch.topic: self._first_payload(f.file_index, t))
                except SchemaError as e:
                    out[ch.topic] = str(e)
                    continue
                out[ch.topic] = {k: p + (f" [{u}]" if u else "") for k, (p, u) in fmap.paths.items()}
        return out

    def check_fields(self) -> None:
        """Resolve the field paths of every channel read by field path, before any work starts.

        :raises SchemaError: a configured path the message does not have, a required field that no
            name fits, a type without a schema (one line: topic, field, what the message has).
        """
        for value in self.field_maps().values():
            if isinstance(value, str):
                raise SchemaError(value)

    def _warn_once(self, key: tuple[int, int], msg: str) -> None:
        if key in self._decode_warned:
            return
        self._decode_warned.add(key)
        self._own_warnings.append(msg)
        log.warning(msg)

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        for f in self._files:
            f.close()

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


_UNSET = object()


def _log_time(m: RawMessage) -> int:
    return m.log_time_ns


def open_source(paths: str | os.PathLike | Iterable[str | os.PathLike], *, contract: Contract = DEFAULT_CONTRACT,
                validate_crcs: bool = True, check_fields: bool = True) -> Source:
    """Open one MCAP file, a list of files, or a rosbag2 folder as one :class:`Source`.

    :param paths: a file, a folder (rosbag2: ``metadata.yaml`` order, else ``*_N.mcap`` by N),
        or a list of them (file index = position in the expanded list).
    :param validate_crcs: check chunk CRCs while reading (a mismatch drops that chunk).
    :param check_fields: resolve the field paths of channels read by field path now
        (:meth:`Source.check_fields`); ``info`` lists a recording without them.
    :raises ReplayError: a missing file, a file that is not MCAP, or nothing readable.
    :raises SchemaError: see :meth:`Source.check_fields`.
    """
    files: list[McapFile] = []
    try:
        expanded, missing = _expand(paths)
        for i, p in enumerate(expanded):
            if not p.is_file():
                raise ReplayError(f"expected an MCAP file at {p}, found nothing")
            try:
                mf = McapFile(p, file_index=i, validate_crcs=validate_crcs)
            except McapDamage as e:
                raise ReplayError(f"{p} is not an MCAP file: {e}") from None
            except OSError as e:
                raise ReplayError(f"cannot read {p}: {e.strerror or e}") from None
            if not mf.index.blocks and mf.index.recovered and not mf.index.channels:
                mf.close()
                raise ReplayError(f"nothing readable in {p}: no complete record after the magic "
                                  f"({mf.size} bytes)")
            files.append(mf)
    except BaseException:
        for f in files:
            f.close()
        raise
    src = Source(files, contract=contract)
    for w in missing:
        src._own_warnings.append(w)
        log.warning(w)
    if check_fields:
        try:
            src.check_fields()
        except BaseException:
            src.close()
            raise
    return src
