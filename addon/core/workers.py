"""The engine's threads, owned in one place: a pool that splits big numpy and Embree work over
the cores (both release the GIL, so threads scale), and one background thread that loads and
projects ahead of the eye, with helper threads of its own to split its work over the cores.
Created on first use; ``close()`` ends them (the add-on calls it on unregister), and a later
use starts them again."""

from __future__ import annotations

import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

# Work on fewer items than this stays on the calling thread; more is split over the cores.
PARALLEL_MIN = 20_000
_MAX_WORKERS = 8


class Workers:
    def __init__(self):
        self._pool: ThreadPoolExecutor | None = None
        self._background: ThreadPoolExecutor | None = None
        self._helpers: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def background(self, fn, *args) -> Future:
        """Run ``fn(*args)`` on the background thread, after what was queued there before."""
        with self._lock:
            if self._background is None:
                self._background = ThreadPoolExecutor(max_workers=1, thread_name_prefix="reflmorph-background")
            return self._background.submit(fn, *args)

    def split(self, fn, items: np.ndarray) -> list:
        """``fn`` of slices of ``items``, in threads when there are many: the list of results
        (one result, of all items, when there are few)."""
        workers = _workers()
        if len(items) < PARALLEL_MIN or workers == 1:
            return [fn(items)]
        return list(self._threads().map(fn, np.array_split(items, workers)))

    def beside(self, fn, items: np.ndarray) -> list:
        """As split, for the background thread: on it and helper threads of its own, so that
        the pool stays free for the frame (a frame's split does not queue behind it)."""
        helpers = _workers() - 1
        if len(items) < PARALLEL_MIN or helpers == 0:
            return [fn(items)]
        first, *rest = np.array_split(items, helpers + 1)
        with self._lock:
            if self._helpers is None:
                self._helpers = ThreadPoolExecutor(max_workers=helpers, thread_name_prefix="reflmorph-helper")
            futures = [self._helpers.submit(fn, part) for part in rest]
        return [fn(first)] + [f.result() for f in futures]

    def each(self, fn, items, at_once: int | None = None) -> list:
        """``fn`` of each of a few big ``items`` (each a task of its own), in threads, at most
        ``at_once`` at a time (what their working memory allows). ``fn`` must not use the pool
        itself (split or each): the pool is bounded and would deadlock."""
        items = list(items)
        if _workers() == 1 or len(items) < 2:
            return [fn(item) for item in items]
        step = at_once or len(items)
        return [out for k in range(0, len(items), step) for out in self._threads().map(fn, items[k:k + step])]

    def _threads(self) -> ThreadPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=_workers(), thread_name_prefix="reflmorph")
            return self._pool

    def close(self):
        """Cancel what is queued, let what runs finish, and end the threads."""
        with self._lock:
            pools = self._pool, self._background, self._helpers
            self._pool = self._background = self._helpers = None
        for pool in pools:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)


def _workers() -> int:
    return min(os.cpu_count() or 1, _MAX_WORKERS)


WORKERS = Workers()


def close():
    """End the engine's threads (see Workers.close)."""
    WORKERS.close()
