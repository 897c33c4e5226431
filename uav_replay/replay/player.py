"""Replay control: time windows, real-time pacing, and frame-by-frame stepping / seeking.

* :class:`Player` iterates raw messages (paced by log time) or bundles (paced by ``t_ns``) in a
  window; ``rate`` 1.0 is real time, 2.0 twice as fast, 0 as fast as possible. Sleeping and the
  wall clock are injected (``sleep``, ``monotonic``) so tests need not wait.
* :class:`FrameCursor` steps through bundles: :meth:`~FrameCursor.next`,
  :meth:`~FrameCursor.previous`, :meth:`~FrameCursor.seek`. Seeking opens the source's time
  window near the target instead of re-reading from the start; stepping back uses a bounded
  history and, past it, re-reads a short window before the current frame.

Times: ``*_s`` are seconds from the recording's start (its first log time), ``*_ns`` absolute host
nanoseconds; windows are ``[start, end)`` on log time. Equal log times keep file order (source).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

from uav_replay.errors import UsageError
from uav_replay.replay.clock import ClockModel
from uav_replay.replay.sync import DEFAULT_HORIZON_NS, DEFAULT_SLOP_NS, iter_bundles
from uav_replay.schemas.bundle import Bundle

# Integers with at least this many digits are absolute nanoseconds, not seconds (1e12 ns ~ 17 min).
_ABS_NS_DIGITS = 13


def parse_time(text: str) -> tuple[str, float | int]:
    """``"12.5"`` -> ``("s", 12.5)`` (from the start); ``"1700000000000000000"`` or ``"42ns"`` -> ``("ns", int)``.

    :raises UsageError: not a number.
    """
    t = text.strip()
    try:
        if t.endswith("ns"):
            return "ns", int(t[:-2])
        if t.lstrip("-").isdigit() and len(t.lstrip("-")) >= _ABS_NS_DIGITS:
            return "ns", int(t)
        return "s", float(t.rstrip("s"))
    except ValueError:
        raise UsageError(f"expected a time in seconds from the start or absolute ns, found {text!r}") from None


def resolve_window(source, *, start_s: float | None = None, end_s: float | None = None,
                   start_ns: int | None = None, end_ns: int | None = None) -> tuple[int | None, int | None]:
    """Absolute ``[start_ns, end_ns)`` from seconds-from-start or absolute ns (ns wins if both given).

    :raises ValueError: a relative time on a source whose start is unknown. :raises UsageError: end <= start.
    """
    origin = source.start_ns
    if (start_s is not None or end_s is not None) and origin is None:
        raise ValueError("the source's start time is unknown; give absolute ns")
    s = start_ns if start_ns is not None else (None if start_s is None else origin + int(round(start_s * 1e9)))
    e = end_ns if end_ns is not None else (None if end_s is None else origin + int(round(end_s * 1e9)))
    if s is not None and e is not None and e <= s:
        raise UsageError(f"expected end after start, found start {s} ns, end {e} ns")
    return s, e


@dataclass(slots=True)
class Pacer:
    """Sleeps so items with times ``t_ns`` come out at ``rate`` x real time (0 = never sleeps)."""

    rate: float
    sleep: Callable[[float], None] = time.sleep
    monotonic: Callable[[], float] = time.monotonic
    _anchor: tuple[float, int] | None = None

    def wait_until(self, t_ns: int) -> None:
        if self.rate <= 0:
            return
        now = self.monotonic()
        if self._anchor is None:
            self._anchor = (now, t_ns)
            return
        wall0, t0 = self._anchor
        delay = wall0 + (t_ns - t0) * 1e-9 / self.rate - now
        if delay > 0:
            self.sleep(delay)


class Player:
    """Iterate a window of a source, optionally paced.

    :param source: a :class:`~uav_replay.replay.source.Source`.
    :param start_ns: / :param end_ns: absolute log-time window (see :func:`resolve_window`).
    :param topics: raw-message topics (None = all).
    :param rate: 1.0 real time, 0 as fast as possible. :raises ValueError: negative rate.
    """

    def __init__(self, source, *, clock: ClockModel | None = None, start_ns: int | None = None,
                 end_ns: int | None = None, topics: Iterable[str] | None = None, rate: float = 0.0,
                 sleep: Callable[[float], None] = time.sleep, monotonic: Callable[[], float] = time.monotonic) -> None:
        if rate < 0:
            raise ValueError(f"rate must be >= 0, got {rate}")
        self.source, self.clock = source, clock or ClockModel()
        self.start_ns, self.end_ns = start_ns, end_ns
        self.topics = None if topics is None else list(topics)
        self.rate, self._sleep, self._monotonic = rate, sleep, monotonic

    def messages(self) -> Iterator:
        """Raw messages in log-time order, paced by log time."""
        pacer = Pacer(self.rate, self._sleep, self._monotonic)
        for raw in self.source.iter_raw(self.topics, self.start_ns, self.end_ns):
            pacer.wait_until(raw.log_time_ns)
            yield raw

    def bundles(self, *, cameras: tuple[str, ...] = ("rgb", "thermal"), slop_ns: int = DEFAULT_SLOP_NS) -> Iterator[Bundle]:
        """Bundles of the window (see :func:`~uav_replay.replay.sync.iter_bundles`), paced by ``t_ns``."""
        pacer = Pacer(self.rate, self._sleep, self._monotonic)
        for b in iter_bundles(self.source, clock=self.clock, cameras=cameras, slop_ns=slop_ns,
                              start_ns=self.start_ns, end_ns=self.end_ns):
            pacer.wait_until(b.t_ns)
            yield b


class FrameCursor:
    """Frame-by-frame access to bundles: next / previous / seek, for review tools.

    ``Bundle.index`` counts from wherever the cursor last opened the source, so compare bundles by
    ``(log_time_ns, topic)``, not by index.

    :param history: bundles kept for :meth:`previous` without re-reading.
    :param backstep_ns: log time re-read before the oldest kept bundle when stepping back past it.
    :param seek_margin_ns: log time read before a seek target (transport latency + clock offset).
    """

    def __init__(self, source, *, clock: ClockModel, cameras: tuple[str, ...] = ("rgb", "thermal"),
                 slop_ns: int = DEFAULT_SLOP_NS, start_ns: int | None = None, end_ns: int | None = None,
                 history: int = 256, backstep_ns: int = 2_000_000_000, seek_margin_ns: int = 1_000_000_000,
                 horizon_ns: int = DEFAULT_HORIZON_NS) -> None:
        self.source, self.clock, self.cameras, self.slop_ns = source, clock, tuple(cameras), slop_ns
        self.start_ns, self.end_ns = start_ns, end_ns
        self.backstep_ns, self.seek_margin_ns, self.horizon_ns = backstep_ns, seek_margin_ns, horizon_ns
        self._buf: deque[Bundle] = deque(maxlen=history)
        self._pos = -1
        self._it: Iterator[Bundle] = self._open(start_ns, end_ns)

    def _open(self, start_ns: int | None, end_ns: int | None) -> Iterator[Bundle]:
        if self.start_ns is not None:
            start_ns = self.start_ns if start_ns is None else max(start_ns, self.start_ns)
        if self.end_ns is not None:
            end_ns = self.end_ns if end_ns is None else min(end_ns, self.end_ns)
        return iter_bundles(self.source, clock=self.clock, cameras=self.cameras, slop_ns=self.slop_ns,
                            start_ns=start_ns, end_ns=end_ns, horizon_ns=self.horizon_ns)

    @property
    def current(self) -> Bundle | None:
        return self._buf[self._pos] if self._pos >= 0 else None

    def next(self) -> Bundle | None:
        """Step forward one frame; None at the end (the cursor stays on the last frame)."""
        if self._pos + 1 < len(self._buf):
            self._pos += 1
            return self._buf[self._pos]
        b = next(self._it, None)
        if b is None:
            return None
        self._buf.append(b)  # at the end of the buffer; a full deque drops its oldest
        self._pos = len(self._buf) - 1
        return b

    def previous(self) -> Bundle | None:
        """Step back one frame; None before the first frame (the cursor stays)."""
        if self._pos > 0:
            self._pos -= 1
            return self._buf[self._pos]
        cur = self.current
        if cur is None:
            return None
        lo = cur.log_time_ns - self.backstep_ns
        if self.start_ns is not None and cur.log_time_ns <= self.start_ns:
            return None
        earlier = [b for b in self._open(lo, cur.log_time_ns)]
        if not earlier:
            return None
        n = min(len(earlier), max(self._buf.maxlen // 2, 1))
        items = earlier[-n:] + list(self._buf)
        if len(items) > self._buf.maxlen:  # drop the newest; the forward stream restarts after the last kept
            items = items[: self._buf.maxlen]
            self._it = self._after(items[-1])
        self._buf = deque(items, maxlen=self._buf.maxlen)
        self._pos = n - 1
        return self._buf[self._pos]

    def _after(self, last: Bundle) -> Iterator[Bundle]:
        key = (last.log_time_ns, last.topic, last.stamp_ns)
        it = self._open(last.log_time_ns, None)
        for b in it:
            if (b.log_time_ns, b.topic, b.stamp_ns) == key:
                break
        return it

    def seek(self, t_ns: int) -> Bundle | None:
        """Jump to the first frame with ``t_ns >= t_ns`` (common clock); None if there is none.

        Reads from ``t_ns - seek_margin_ns`` on (the source's time window), never from the start.
        """
        self._it = self._open(t_ns - self.seek_margin_ns, None)
        self._buf.clear()
        self._pos = -1
        for b in self._it:
            if b.t_ns >= t_ns:
                self._buf.append(b)
                self._pos = 0
                return b
        return None
