"""Every message's log time and header stamp, per topic: what ``check`` and the clock fit read.

Reading it is a full pass over the recording: every chunk is decompressed to reach a dozen bytes
of each payload (~1.5 s per GB on this machine, a fifth of a 60 s recording's ``run
--passthrough``). The same recording is usually replayed again and again (``frame`` at one time
after another, ``run`` after ``check``, a setting changed and run again), so the index is kept:

- in memory, on the :class:`~uav_replay.replay.source.Source` (``run --motion`` fits the clock
  twice, ``check`` and the fit share one pass);
- on disk, in a cache folder (:class:`StampCache`), keyed by what identifies a file's bytes
  without reading them: resolved path, size, modification time (ns), inode and device. Writing
  to a recording or replacing it changes the key; an index read from damaged chunks is never
  stored (it would hide the damage from the next ``check``).

Where: ``$UAV_REPLAY_CACHE`` (a folder, or ``off``), else ``$XDG_CACHE_HOME/uav-replay``, else
``~/.cache/uav-replay``. Entries are ~0.5 MB per minute of a recording like the default one; the
least recently used go once the folder holds more than :attr:`StampCache.max_bytes`. Entries are
``.npz`` files of integer arrays plus a JSON header, read with ``allow_pickle=False``: a cache
file is data, never code.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

import uav_replay
from uav_replay.replay.decode import STAMP_HEAD_BYTES, stamp_ns_of

FORMAT = 2  # bump when what the arrays mean changes (2: protobuf, JSON and custom-type stamps read)
ENV = "UAV_REPLAY_CACHE"

Arrays = Mapping[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class StampIndex:
    """Per topic, ``(log_ns, stamp_ns)`` int64 arrays in arrival order (stamp -1: none readable).

    :param from_cache: whether it was loaded rather than read from the recording.
    """

    arrays: Arrays
    from_cache: bool = False

    def window(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
               end_ns: int | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The messages with ``start_ns <= log_ns < end_ns`` on ``topics`` (None: all), per topic."""
        wanted = None if topics is None else set(topics)
        out = {}
        for topic, (log, stamp) in self.arrays.items():
            if wanted is not None and topic not in wanted:
                continue
            if start_ns is not None or end_ns is not None:
                keep = np.ones(len(log), bool)
                if start_ns is not None:
                    keep &= log >= start_ns
                if end_ns is not None:
                    keep &= log < end_ns
                log, stamp = log[keep], stamp[keep]
            if len(log):
                out[topic] = (log, stamp)
        return out


def iter_stamps(source, topics: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[Any, int | None]]:
    """``(raw message, sensor stamp ns or None)`` in log-time order, reading only the first
    :data:`~uav_replay.replay.decode.STAMP_HEAD_BYTES` of each payload (no image is copied).

    The stamp is ``header.stamp`` of a ROS 2 type that leads with its header (custom types
    included), a Foxglove message's ``timestamp`` (protobuf or JSON), or the config's
    ``[fields.<role>] stamp`` path (``Source.stamp_reader``)."""
    per_channel = getattr(source, "stamp_reader", None)
    readers: dict[tuple[int, int], Any] = {}
    for raw in source.iter_raw(topics, start_ns, end_ns, payload_head=STAMP_HEAD_BYTES):
        if per_channel is None:
            yield raw, stamp_ns_of(raw)
            continue
        key = (raw.file_index, raw.channel_id)
        fn = readers.get(key, _UNSET)
        if fn is _UNSET:
            fn = readers[key] = per_channel(raw)
        yield raw, fn(raw.data) if fn is not None else None


_UNSET = object()


def read_stamp_index(source, start_ns: int | None = None, end_ns: int | None = None) -> StampIndex:
    """One pass over ``source`` (or its log-time window ``[start_ns, end_ns)``): every message's
    log time and header stamp (see :func:`iter_stamps`), nothing cached."""
    logs: dict[str, array] = {}
    stamps: dict[str, array] = {}
    for raw, s in iter_stamps(source, None, start_ns, end_ns):
        topic = raw.topic
        lg = logs.get(topic)
        if lg is None:
            lg = logs[topic] = array("q")
            stamps[topic] = array("q")
        lg.append(raw.log_time_ns)
        stamps[topic].append(-1 if s is None else s)
    return StampIndex({t: (np.frombuffer(logs[t], np.int64), np.frombuffer(stamps[t], np.int64)) for t in logs})


def stamp_index(source, cache: "StampCache | None | bool" = True, *, start_ns: int | None = None,
                end_ns: int | None = None) -> StampIndex:
    """The recording's :class:`StampIndex`: from this source's memory, the cache, or one pass.

    :param cache: True: the folder :meth:`StampCache.from_env` names (if any); False / None: no
        disk cache; or a :class:`StampCache`.
    :param start_ns: / :param end_ns: only this log-time window is needed. Served from memory or
        the cache when the whole index is there; otherwise only the window is read (a few seconds
        of a long flight must not cost a pass over all of it), and not kept.
    """
    held = getattr(source, "stamps", None)
    if held is not None:
        return held
    store = StampCache.from_env() if cache is True else (cache or None)
    key = store.key(getattr(source, "paths", None) or []) if store is not None else None
    index = store.load(key) if key is not None else None
    if index is None and (start_ns is not None or end_ns is not None):
        return read_stamp_index(source, start_ns, end_ns)
    if index is None:
        warnings_before = len(getattr(source, "warnings", []))
        index = read_stamp_index(source)
        if key is not None and len(getattr(source, "warnings", [])) == warnings_before:
            store.store(key, index)
    if hasattr(source, "stamps"):
        source.stamps = index
    return index


class StampCache:
    """A folder of :class:`StampIndex` files, least recently used dropped past ``max_bytes``."""

    def __init__(self, root: str | os.PathLike, *, max_bytes: int = 256 * 1024 * 1024) -> None:
        self.root = Path(root)
        self.max_bytes = max_bytes

    @classmethod
    def from_env(cls) -> "StampCache | None":
        """``$UAV_REPLAY_CACHE`` (``off``, ``0`` or empty: none), else the user's cache folder."""
        value = os.environ.get(ENV)
        if value is not None:
            return None if value.strip().lower() in ("", "off", "0", "no", "false") else cls(value)
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return cls(Path(base) / "uav-replay")

    def key(self, paths: Iterable[str | os.PathLike]) -> str | None:
        """The entry name for these files as they are now; None if one cannot be examined."""
        ident = []
        for p in paths:
            try:
                st = os.stat(p)
                ident.append([str(Path(p).resolve()), st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev])
            except OSError:
                return None
        if not ident:
            return None
        text = json.dumps([FORMAT, uav_replay.__version__, ident])
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def _path(self, key: str) -> Path:
        return self.root / "stamps" / f"{key}.npz"

    def load(self, key: str) -> StampIndex | None:
        """The stored index, or None (absent, unreadable or of another format: read again)."""
        path = self._path(key)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") != FORMAT or meta.get("key") != key:
                    return None
                arrays = {t: (np.asarray(z[f"log{i}"], np.int64), np.asarray(z[f"stamp{i}"], np.int64))
                          for i, t in enumerate(meta["topics"])}
            if any(len(a) != len(b) for a, b in arrays.values()):
                return None
            os.utime(path)  # recently used
        except Exception:  # noqa: BLE001 - absent, or a damaged zip (which can raise anything): read again
            return None
        return StampIndex(arrays, from_cache=True)

    def store(self, key: str, index: StampIndex) -> None:
        """Write the entry (temporary name, then renamed); a folder that cannot be written is skipped."""
        path = self._path(key)
        topics = list(index.arrays)
        payload = {"meta": np.array(json.dumps({"format": FORMAT, "key": key, "topics": topics}))}
        for i, t in enumerate(topics):
            payload[f"log{i}"], payload[f"stamp{i}"] = index.arrays[t]
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".partial", dir=path.parent)
            try:
                with os.fdopen(fd, "wb") as f:
                    np.savez(f, **payload)
                os.replace(tmp, path)
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
            self._evict(keep=path)
        except OSError:
            return

    def _evict(self, *, keep: Path) -> None:
        entries = []
        for p in (self.root / "stamps").glob("*.npz"):
            try:
                st = p.stat()
            except OSError:
                continue
            entries.append((st.st_mtime_ns, st.st_size, p))
        total = sum(e[1] for e in entries)
        for _, size, p in sorted(entries):
            if total <= self.max_bytes:
                break
            if p != keep:
                p.unlink(missing_ok=True)
                total -= size
