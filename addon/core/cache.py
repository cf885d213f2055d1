"""A built cache, loaded: locating the eye, projecting and morphing points."""

from __future__ import annotations

import os
import stat
import threading
from collections import OrderedDict
from concurrent.futures import Future
from dataclasses import fields
from pathlib import Path

import numpy as np

from . import cachefile, charts, morph
from .cacheschema import Identity, known_sizes
from .errors import CacheError, CorruptCacheError, MemoryBudgetError, StaleCacheError
from .grid import CellLocation, Grid
from .location import LocationRays
from .lru import Lru
from .octree import RayOctree
from .projection import LocationProjector, Projection
from .resources import available_memory
from .settings import BuildSettings
from .workers import WORKERS

# Bytes of projection tables per ray-map texel and layer when a location is loaded (patches.py).
_LOADED_PER_TEXEL = 160


class Cache:
    """Sampling locations are loaded on demand and kept in a small LRU (``resident``)."""

    def __init__(self, folder: Path, manifest: dict, resident: int = 32):
        self.folder = Path(folder)
        self.manifest = manifest
        self.grid = Grid.from_json(manifest["grid"])
        self.settings = BuildSettings.from_json(manifest["settings"])
        self.box = tuple(np.asarray(b, np.float64) for b in manifest["box"])
        self.inputs_hash = manifest["inputs"]
        self.objects = list(dict.fromkeys(r["object"] for r in manifest["reflectors"]))
        self.sizes = known_sizes(self.settings, len(manifest["reflectors"]), len(self.objects))
        self.resident = resident
        self._loaded = Lru(resident)  # location index -> LocationProjector

    @property
    def stats(self) -> dict:
        return self.manifest["stats"]

    @property
    def reflector_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of all reflectors."""
        b = np.array([r["bounds"] for r in self.manifest["reflectors"]], np.float64)
        return b[:, 0].min(axis=0), b[:, 1].max(axis=0)

    @property
    def layers(self) -> list[tuple[int, ...]]:
        """Every layer that occurs at some location."""
        seen = {tuple(l) for loc in self.manifest["locations"] for l in loc["layers"]}
        return sorted(seen, key=lambda l: (len(l), l))

    @property
    def portals(self) -> list[int]:
        """The reflectors (charts) seen in some reflection from some location: no other is."""
        return sorted({k for loc in self.manifest["locations"] for k in loc["portals"]})

    def is_stale(self, inputs_hash: str) -> bool:
        return inputs_hash != self.inputs_hash

    def differences(self, reflectors=None, grid: Grid | None = None, settings: BuildSettings | None = None) -> list[str]:
        """What of the given reflectors, grid and settings differs from the cache's, in words
        (empty: the same). The scene box is the cache's own: diffuse objects may move freely."""
        out = []
        if reflectors is not None:
            names = [m.name for m in reflectors]
            if names != self.objects:
                out.append(f"reflectors are now {names or 'none'}, the cache has {self.objects}")
            else:
                digests = {}
                for c in charts.split(reflectors):
                    digests.setdefault(reflectors[c.reflector].name, []).append(c.traced.digest())
                built = {}
                for r in self.manifest["reflectors"]:
                    built.setdefault(r["object"], []).append(r["digest"])
                out += [f"reflector '{n}' moved or changed" for n in names if digests[n] != built[n]]
        if grid is not None and grid.to_json() != self.grid.to_json():
            out.append(f"sampling grid {grid.shape} from {np.round(grid.lo, 3).tolist()} to {np.round(grid.hi, 3).tolist()}, "
                       f"the cache's is {self.grid.shape} from {np.round(self.grid.lo, 3).tolist()} to "
                       f"{np.round(self.grid.hi, 3).tolist()}")
        if settings is not None and settings != self.settings:
            changed = [f"{k.replace('_', ' ')} {v} (the cache's {getattr(self.settings, k)})"
                       for k, v in settings.to_json().items() if getattr(self.settings, k) != v]
            out.append(", ".join(changed))
        return out

    def locate(self, eye) -> CellLocation:
        return self.grid.locate(eye)

    def location(self, index: int) -> LocationProjector:
        """The projector of one sampling location (loaded from disk on first use)."""
        return self._loaded.get(int(index), self._read)

    def _read(self, index: int) -> LocationProjector:
        if not 0 <= index < self.grid.count:
            raise IndexError(f"location {index} is not in this cache (0..{self.grid.count - 1})")
        entry = self.manifest["locations"][index]
        path = self.folder / entry["file"]
        identity = Identity(index, self.inputs_hash, self.grid.node(self.grid.ijk(index)), self.box, self.sizes)
        arrays, meta, _ = cachefile.read_location(path, identity, (entry["file_bytes"], entry["sha256"]))
        if meta["stats"]["layers"] != entry["layers"] or meta["stats"]["portals"] != entry["portals"]:
            raise CorruptCacheError(f"cache file {path} holds other layers or portals than the manifest lists; "
                                    "rebuild the cache")
        need = len(entry["layers"]) * self.sizes["W"] ** 2 * _LOADED_PER_TEXEL
        mem = available_memory()
        if mem is not None and need > mem:
            raise MemoryBudgetError(f"location {index} needs ~{need / 1e9:.1f} GB of memory to load, "
                                    f"{mem / 1e9:.1f} GB is available")
        return LocationProjector(LocationRays.from_arrays(arrays, str(path)), RayOctree.from_arrays(arrays))

    def prefetch(self, indices, then=None):
        """Load locations in a background thread (and run ``then(projector)`` on each), so
        that the next cell the eye enters is ready; returns the future of the whole batch."""

        def work():
            for i in indices:
                projector = self.location(i)
                if then is not None:
                    then(projector)

        return WORKERS.background(work)

    def background(self, fn, *args) -> Future:
        """Run ``fn(*args)`` on the background thread, after what was queued there before."""
        return WORKERS.background(fn, *args)

    def wait_background(self, timeout: float | None = None):
        """Return once the background thread has done everything queued so far."""
        WORKERS.background(lambda: None).result(timeout)

    def neighbours(self, cell: CellLocation) -> list[int]:
        """Locations of the cells around ``cell`` that are not its own corners."""
        n = np.asarray(self.grid.shape)
        # The neighbouring cells' corners: nodes from one below the cell to two above it.
        offsets = np.stack(np.meshgrid(*(np.arange(-1, 3),) * 3, indexing="ij"), axis=-1).reshape(-1, 3)
        around = np.unique(self.grid.index(np.clip(np.asarray(cell.cell) + offsets, 0, n - 1)))
        return sorted(set(around.tolist()) - set(cell.corners.tolist()))

    def project(self, points, location_index: int) -> list[Projection]:
        """Every layer's projection of points at one sampling location: each layer's first image,
        and its others where they show a point."""
        return _shown(self.location(location_index).project(np.asarray(points, np.float64)))

    def project_at(self, points, indices, owner=None) -> list[list[Projection]]:
        """Projections at several locations (per location, per layer), each location starting
        from the answers at the ones before it: near ones are a Newton step or two apart."""
        projectors = [self.location(i) for i in indices]
        points = np.asarray(points, np.float64)

        def chunk(sel):
            known: dict[tuple, np.ndarray] = {}
            out = []
            for projector in projectors:
                guesses = morph.guesses_from(known, projector) if known else None
                projections = projector.project(points[sel], guesses, None if owner is None else np.asarray(owner)[sel])
                morph.remember(known, projections)
                out.append(projections)
            return out

        return _joined(WORKERS.split(chunk, np.arange(len(points))))

    def morph(self, points, eye, min_weight: float = morph.MIN_WEIGHT) -> list[Projection]:
        """The reflections of (moving) points seen from ``eye``: projected at the eye's cell's
        corners (heaviest first), blended and polished at the eye (morph.py). An eye outside
        the grid uses the nearest cell, its corners' eye derivatives carrying the parallax on
        (Grid.locate)."""
        corners = _corners(self.locate(eye))
        per_location = self.project_at(points, [i for i, _ in corners])
        per_corner = [(w, self.location(i), p) for (i, w), p in zip(corners, per_location)]
        return _shown(morph.combine(per_corner, eye, points, min_weight=min_weight))

    def static(self, points, owner=None) -> "StaticPoints":
        """Points that do not move; ``owner``: the reflector each lies on, -1 for none (see
        LocationProjector.project)."""
        return StaticPoints(self, points, owner)


class StaticPoints:
    """Points that do not move: their projections are computed once per location and kept, so
    a frame costs only the blend (or, on the GPU, nothing but uploading a cell's corners)."""

    def __init__(self, cache: Cache, points, owner=None, capacity: int = 64):
        self.cache = cache
        self.points = np.asarray(points, np.float64)
        self.owner = None if owner is None else np.asarray(owner)
        self.capacity = capacity
        self._done: OrderedDict[int, list[Projection]] = OrderedDict()
        self._known: dict[tuple, np.ndarray] = {}
        self._pending: dict[int, Future] = {}
        self._lock = threading.Lock()

    def at(self, index: int) -> list[Projection]:
        """Compact projections at one location (Projection.dense() expands one), computed on
        first use (or waited for, when the background is already computing them)."""
        index = int(index)
        with self._lock:
            hit = self._done.get(index)
            if hit is not None:
                self._done.move_to_end(index)
                return hit
            pending = self._pending.get(index)
            # A prefetch still queued (behind loads of other cells) is done here and now instead.
            if pending is not None and pending.cancel():
                del self._pending[index]
                pending = None
        return pending.result() if pending is not None else self._compute(index, parallel=True)

    def prefetch(self, indices) -> list[Future]:
        """Compute projections at ``indices`` in the background (the corners of the cell the
        eye is heading into), so that entering it costs no projection."""
        futures = []
        with self._lock:
            for i in dict.fromkeys(int(i) for i in indices):
                if i not in self._done and i not in self._pending:
                    self._pending[i] = WORKERS.background(self._compute, i, False)
                futures.append(self._pending.get(i))
        return [f for f in futures if f is not None]

    def _compute(self, index: int, parallel: bool) -> list[Projection]:
        """``parallel``: over the worker threads (on demand) or from the background thread,
        over its helpers (leaving the workers to the frame)."""
        try:
            projector = self.cache.location(index)
            with self._lock:
                known = {key: A.copy() for key, A in self._known.items()}

            def chunk(sel):
                guesses = {k: g[sel] for k, g in morph.guesses_from(known, projector).items()} if known else None
                return projector.project(self.points[sel], guesses, None if self.owner is None else self.owner[sel])

            everything = np.arange(len(self.points))
            projections = _joined(WORKERS.split(chunk, everything) if parallel else WORKERS.beside(chunk, everything))
            with self._lock:
                morph.remember(self._known, projections)
                projections = [p.compact() for p in projections]  # a layer shows a few of the points
                self._done[index] = projections
                while len(self._done) > self.capacity:
                    self._done.popitem(last=False)
            return projections
        finally:
            with self._lock:  # a failure is not kept: the next use tries again and reports it
                self._pending.pop(index, None)

    def corners(self, eye) -> list[tuple[float, int, list[Projection]]]:
        """(weight, location index, dense projections) of the eye's cell corners."""
        return [(w, i, [p.dense() for p in self.at(i)]) for i, w in _corners(self.cache.locate(eye))]

    def morph(self, eye, min_weight: float = morph.MIN_WEIGHT) -> list[Projection]:
        per_corner = [(w, self.cache.location(i), self.at(i)) for i, w in _corners(self.cache.locate(eye))]
        return _shown(morph.combine(per_corner, eye, self.points, self.owner, min_weight))


def _shown(projections: list[Projection]) -> list[Projection]:
    """Each layer's first image, and the other images that show some point (a convex mirror
    has none)."""
    return [p for p in projections if p.image == 0 or p.valid.any()]


def _joined(parts: list):
    """One computation's per-slice results (nested lists of Projections) joined back."""
    return parts[0] if len(parts) == 1 else _join(parts)


def _join(parts: list):
    """Concatenate the per-slice results of one computation, element by element."""
    first = parts[0]
    if isinstance(first, list):
        return [_join([p[k] for p in parts]) for k in range(len(first))]
    cat = {f.name: (None if getattr(first, f.name) is None else np.concatenate([getattr(p, f.name) for p in parts]))
           for f in fields(Projection) if f.name not in ("layer", "image")}
    return Projection(first.layer, **cat, image=first.image)


def _corners(cell: CellLocation) -> list[tuple[int, float]]:
    """Distinct corner locations with non-zero weight, heaviest first."""
    weights: dict[int, float] = {}
    for i, w in zip(cell.corners.tolist(), cell.weights.tolist()):
        weights[i] = weights.get(i, 0.0) + w
    return sorted(((i, w) for i, w in weights.items() if w > morph.NEGLIGIBLE_WEIGHT), key=lambda x: -x[1])


def load_cache(path, expect_inputs: str | None = None, resident: int = 32) -> Cache:
    """Open a built cache folder. ``expect_inputs`` (an inputs hash) makes a stale cache an error.
    The manifest is checked whole (cachefile.read_manifest); each location file when it is
    first used (cachefile.read_location)."""
    folder = Path(path)
    manifest_path = folder / cachefile.MANIFEST
    if not os.path.lexists(manifest_path):
        raise CacheError(f"no cache at {folder} ({cachefile.MANIFEST} is missing): build the cache first")
    manifest = cachefile.read_manifest(manifest_path)
    grid = Grid.from_json(manifest["grid"])
    entries = manifest["locations"]
    if len(entries) != grid.count:
        raise CacheError(f"the cache at {folder} holds {len(entries)} of {grid.count} locations; resume the build")
    for e in entries:
        f = folder / e["file"]
        try:
            st = os.stat(f)
        except OSError:
            raise CorruptCacheError(f"cache file {f} is missing; resume the build to recreate it") from None
        if not stat.S_ISREG(st.st_mode):
            raise CacheError(f"cache file {f} is not a file: remove it, then build again")
        if st.st_size != e["file_bytes"]:
            raise CorruptCacheError(f"cache file {f} has {st.st_size} bytes, the manifest says {e['file_bytes']}: "
                                    "it is truncated or was replaced; rebuild the cache")
    if expect_inputs is not None and expect_inputs != manifest["inputs"]:
        raise StaleCacheError(f"the cache at {folder} was built for other reflectors, sampling grid or settings; rebuild it")
    return Cache(folder, manifest, resident)
