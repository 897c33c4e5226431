"""Decode ahead of the pipeline in worker threads, with a bounded queue.

OpenCV's JPEG decoder and zstd release the GIL, so decoding the next few frames in threads while
the detector works on the current one uses both cores. At most ``depth`` results are in flight,
so memory stays fixed however long the recording is.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def prefetch(items: Iterable[T], fn: Callable[[T], R], *, workers: int, depth: int | None = None) -> Iterator[tuple[T, R]]:
    """Yield ``(item, fn(item))`` in the order of ``items``, computing ``fn`` up to ``depth`` items ahead.

    :param workers: threads; 0 computes inline (no threads).
    :param depth: items in flight (default ``2 * workers``).
    """
    if workers <= 0:
        for it in items:
            yield it, fn(it)
        return
    depth = depth or 2 * workers
    pending: deque[tuple[T, Future]] = deque()
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="uav-replay-decode") as pool:
        try:
            for it in items:
                pending.append((it, pool.submit(fn, it)))
                if len(pending) >= depth:
                    item, fut = pending.popleft()
                    yield item, fut.result()
            while pending:
                item, fut = pending.popleft()
                yield item, fut.result()
        finally:
            for _, fut in pending:
                fut.cancel()
