"""Working ahead: an ordered map over a small thread pool with a bounded window, and imports on a
background thread.

`concurrent.futures.Executor.map` submits every item at once, so a loop that decodes frames with
it would hold the whole scene in memory (a 1080p AVD scene is gigabytes of decoded depth and
colour). `prefetched` keeps at most `ahead` results in flight and yields them in input order, so
the consumer (the TSDF integration, the fragment builder) sees the same sequence as a plain loop
and its result is the same bit for bit. Decoding (OpenCV) and array work (numpy) release the GIL,
so the reads overlap the consumer's own work (Open3D's integration, which releases it too).
"""

from __future__ import annotations

import importlib
import threading
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
R = TypeVar("R")

#: Threads reading ahead: measured on the easy preset's 640x360 frames (2-core machine), two
#: reader threads take the TSDF loop from 24.5 s to 18.3 s and one reader gives 23.7 s.
READ_THREADS = 2
#: Results held ahead of the consumer: 8 decoded 1080p RGB-D frames are ~80 MB.
READ_AHEAD = 8


def prefetched(fn: Callable[[T], R], items: Iterable[T], threads: int = READ_THREADS, ahead: int = READ_AHEAD) -> Iterator[R]:
    """``fn(item)`` for each of `items`, in order, computed up to `ahead` items early on `threads`
    threads. An exception in `fn` is raised when its item's turn comes; the items after it are
    not waited for beyond the ones already started. ``threads <= 0`` computes in the caller's thread."""
    if threads <= 0:
        yield from map(fn, items)
        return
    window: deque[Future[R]] = deque()
    with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="prefetch") as pool:
        try:
            for item in items:
                window.append(pool.submit(fn, item))
                if len(window) >= max(1, ahead):
                    yield window.popleft().result()
            while window:
                yield window.popleft().result()
        finally:
            for future in window:  # the consumer stopped early or an item failed
                future.cancel()


def import_ahead(modules: Iterable[str]) -> threading.Thread:
    """Import `modules` on a background thread and return it (join it before the process ends).

    For a long stage that runs in C++ with the GIL released (Open3D's TSDF integration): the
    libraries the later stages need (torch takes ~4 s to import on these machines, trimesh ~1.4 s)
    load meanwhile instead of after it. A module that fails to import is left for its user to
    import, and fail, as usual."""

    def load() -> None:
        for name in modules:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - reported by the real import, in its own place
                continue

    thread = threading.Thread(target=load, name="import-ahead", daemon=True)
    thread.start()
    return thread
