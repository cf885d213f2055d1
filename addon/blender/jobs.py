"""A cache build running in a worker thread. bpy is touched only on the main thread: the job
gets plain engine inputs, and the operator's timer reads its progress."""

from __future__ import annotations

import math
import threading
import time

from ..core import BuildCancelled, build_cache
from ..core.refinement import make_grids

# The cache's grids (what rays reach, how far apart they are) are part of its preprocess: made
# by the build, so that the first start of Live Reflections with a big scene need not.
GRIDS = "making the cache's reach and ray spacing grids..."


class BuildJob:
    def __init__(self, inputs, path, workers=None):
        self.inputs = inputs
        self.path = path
        self.workers = workers
        self.cancel = threading.Event()
        self.done = self.total = 0
        self.eta = math.nan
        self.stage = ""  # said instead of the count: waiting for another build, making the grids
        self.cache = None
        self.error: Exception | None = None
        self.cancelled = False
        self.grids_skipped: str | None = None  # why the build did not make the cache's grids
        self.started = time.perf_counter()
        self.seconds = 0.0
        self._thread = threading.Thread(target=self._run, name="reflmorph-build", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _progress(self, done, total, eta):
        self.done, self.total, self.eta, self.stage = done, total, eta, ""

    def _notice(self, text):
        self.stage = text

    def _run(self):
        i = self.inputs
        try:
            self.cache = build_cache(i.reflectors, [], i.grid, i.settings, self.path, workers=self.workers,
                                     progress=self._progress, cancel=self.cancel, box=i.box, notice=self._notice)
            self.stage = GRIDS
            self.grids_skipped = make_grids(self.path, self.cancel)
        except BuildCancelled:
            self.cancelled = True
        except Exception as e:  # reported by the operator on the main thread
            self.error = e
        finally:
            self.seconds = time.perf_counter() - self.started

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    @property
    def fraction(self) -> float:
        return self.done / self.total if self.total else 0.0

    def wait(self, timeout=None):
        self._thread.join(timeout)

    def summary(self) -> str:
        if self.cache is None:
            return ""
        st = self.cache.stats
        mb = st["bytes_per_location"] * self.cache.grid.count / 1e6
        done = f"cache built: {self.cache.grid.count} locations in {self.seconds:.1f} s, {mb:.1f} MB ({self.path})"
        return done if self.grids_skipped is None else f"{done}; {self.grids_skipped}"
