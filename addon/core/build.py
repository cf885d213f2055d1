"""Building a cache: every sampling location traced, its octree built, written to disk.

Locations are independent, so a build is a pool of threads (Embree and numpy release the GIL)
over the locations that have no valid file yet: a killed build resumes where it stopped, and
a farm can split the work with ``shard=(i, n)`` and join it with ``merge_shards``.
"""

from __future__ import annotations

import os
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from . import cachefile, charts
from .buildlock import BuildLock
from .cacheschema import Identity, known_sizes
from .errors import BuildCancelled, CorruptCacheError, InputError, MemoryBudgetError
from .grid import Grid
from .mesh import Mesh
from .octree import RayOctree
from .paths import trace_location
from .resources import available_memory, free_disk
from .settings import BuildSettings, check_box, scene_box, whole_number
from .tracing import Tracer

# Bytes per ray-map pixel and plane on disk (t0 or start, direction, length, layer) and, when
# loaded, in the projection tables (bilinear coefficients of one layer).
_DISK_PER_PIXEL = 20
_RAM_PER_PIXEL = 140
# At most this many locations are ever estimated to be loaded at once (two cells and spare).
_RESIDENT_LOCATIONS = 16


@dataclass(frozen=True)
class Estimate:
    locations: int
    disk_bytes: int  # whole cache
    ram_bytes: int  # working memory at run time (and per worker during the build)
    seconds: float  # on one core, from measured throughput

    def describe(self) -> str:
        return (f"{self.locations} locations, ~{self.disk_bytes / 1e6:.0f} MB on disk, "
                f"~{self.ram_bytes / 1e6:.0f} MB of memory, ~{self.seconds:.0f} s on one core")


def estimate(grid: Grid, settings: BuildSettings, n_reflectors: int) -> Estimate:
    """Size and time of a cache, before building it (the panel shows this)."""
    planes = n_reflectors * settings.bounces
    pixels = settings.ray_map ** 2
    per_location_disk = planes * pixels * _DISK_PER_PIXEL + 400_000 * n_reflectors
    per_location_ram = planes * pixels * _RAM_PER_PIXEL
    seconds = grid.count * n_reflectors * (0.05 + 0.15 * settings.bounces) * (pixels / 65536)
    return Estimate(grid.count, grid.count * per_location_disk, _RESIDENT_LOCATIONS * per_location_ram, seconds)


def inputs_hash(reflectors: list[Mesh], grid: Grid, settings: BuildSettings, box) -> str:
    """What a cache depends on: the reflectors' charts (as traced), grid, settings and box.
    Diffuse objects are not part of it: they may move freely."""
    return _inputs_digest(charts.split(reflectors), grid, settings, box)


def _inputs_digest(pieces: list[charts.Chart], grid: Grid, settings: BuildSettings, box) -> str:
    return cachefile.inputs_digest(grid.to_json(), settings.to_json(), box, [c.traced.digest() for c in pieces])


def check_inputs(reflectors, grid: Grid, settings: BuildSettings, box) -> Estimate:
    """Reject what cannot be built, with a message a user can act on."""
    if not reflectors:
        raise InputError("no reflector: tag at least one mesh as a reflector")
    est = estimate(grid, settings, len(reflectors))
    mem = available_memory()
    if mem is not None and est.ram_bytes > mem:
        raise MemoryBudgetError(f"ray maps of {settings.ray_map}^2 for {len(reflectors)} reflectors with {settings.bounces} "
                                f"bounces need ~{_amount(est.ram_bytes)} of memory, {_amount(mem)} is available: "
                                "use a smaller ray map or fewer bounces")
    lo, hi = box
    locations = grid.locations()
    outside = ~np.all((locations >= lo) & (locations <= hi), axis=1)
    if outside.any():
        raise InputError(f"{int(outside.sum())} sampling locations lie outside the scene box, e.g. "
                         f"{np.round(locations[np.argmax(outside)], 4).tolist()}")
    for m in reflectors:
        inside = _inside_closed(m, locations)
        if inside.any():
            raise InputError(f"sampling location {np.round(locations[np.argmax(inside)], 4).tolist()} is inside "
                             f"reflector '{m.name}'; shrink or move the sampling volume")
    return est


def _check_disk(folder, needed: int):
    """Refuse a build whose remaining locations do not fit on the disk."""
    disk = free_disk(folder)
    if disk is not None and needed > disk:
        raise MemoryBudgetError(f"the locations left to build need ~{_amount(needed)} on disk, {_amount(disk)} is free "
                                f"in {folder}: free some space, use fewer sampling locations or a smaller ray map")


def _amount(n: float) -> str:
    return f"{n / 1e9:.1f} GB" if n >= 1e9 else f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.0f} kB"


def _inside_closed(mesh: Mesh, points: np.ndarray) -> np.ndarray:
    """Points inside a watertight mesh (crossing parity along +x); none for an open mesh."""
    if not mesh.is_closed():
        return np.zeros(len(points), bool)
    tracer = Tracer([mesh])
    # An oblique direction, so that rays do not run along the edges of axis-aligned meshes.
    direction = np.broadcast_to(np.array([0.5701, 0.5803, 0.5816]) / np.linalg.norm([0.5701, 0.5803, 0.5816]), points.shape)
    origin = points.astype(np.float64).copy()
    crossings = np.zeros(len(points), np.int64)
    active = np.arange(len(points))
    step = 1e-6 * float(np.ptp(mesh.vertices, axis=0).max())
    for _ in range(64):
        if len(active) == 0:
            break
        hits = tracer.intersect(origin[active], direction[active], offset=step)
        active = active[hits.hit]
        crossings[active] += 1
        origin[active] = origin[active] + hits.t[hits.hit][:, None] * direction[active]
    return crossings % 2 == 1


class _Scene:
    """Embree scenes shared by every worker of one build."""

    def __init__(self, pieces: list[charts.Chart], box, settings, ray_map: int):
        self.reflectors = [c.traced for c in pieces]
        self.box = box
        self.settings = settings
        self.ray_map = ray_map
        # A chart's map sees its margin too; the bounces hit each chart's own triangles once.
        self.primary = [Tracer([m]) for m in self.reflectors]
        self.secondary = Tracer([c.core for c in pieces])
        self.onto = charts.portal_ids(pieces)
        self.own = [len(c.own) for c in pieces]

    def build_location(self, eye) -> tuple[dict[str, np.ndarray], dict, float]:
        """Arrays and stats of one location (a pure function of the inputs) and seconds taken."""
        t0 = time.perf_counter()
        s = self.settings
        rays = trace_location(eye, self.reflectors, self.primary, self.secondary, self.box, self.ray_map, s.bounces,
                              self.onto, self.own)
        octree = RayOctree.build(rays, self.box, s.seed_stride, s.octree_depth, s.max_extra_depth, s.max_leaf_rays)
        seconds = time.perf_counter() - t0
        arrays = {**rays.to_arrays(), **octree.to_arrays()}
        stats = {**octree.stats(), "layers": [list(l) for l in rays.layers], "portals": rays.portals,
                 "bytes": int(sum(a.nbytes for a in arrays.values()))}
        return arrays, stats, seconds


ProgressFn = Callable[[int, int, float], None]


def build_cache(reflectors: list[Mesh], occluders: list[Mesh] | None = None, grid: Grid | None = None,
                settings: BuildSettings | None = None, path=None, workers: int | None = None,
                progress: ProgressFn | None = None, shard: tuple[int, int] | None = None,
                cancel: threading.Event | None = None, box=None, notice: Callable[[str], None] | None = None):
    """Build (or resume) the cache at ``path`` and return it loaded.

    ``occluders`` (the diffuse meshes) only widen the default scene box: the cache does not
    depend on them. ``progress(done, total, eta_seconds)`` is called from this thread.
    ``shard=(i, n)`` builds locations i, i+n, i+2n, ...; join the shards with merge_shards.
    Setting ``cancel`` stops after the locations in flight; they are kept for a later resume.
    One build at a time writes into a folder (buildlock.py); ``notice(text)`` hears that this
    one waits for another.
    """
    from .cache import load_cache

    if grid is None or path is None:
        raise InputError("build_cache needs a grid and a path")
    settings = settings or BuildSettings()
    workers = (os.cpu_count() or 1) if workers is None else whole_number(workers, "workers", 1, 1024, "threads")
    if shard is not None:
        i, n = shard
        if not (isinstance(i, int) and isinstance(n, int) and 0 <= i < n):
            raise InputError(f"shard must be (i, n) with 0 <= i < n, got {shard}")
    reflectors = list(reflectors)
    if not reflectors:
        raise InputError("no reflector: tag at least one mesh as a reflector")
    if box is None:
        box = scene_box(reflectors + list(occluders or []), [grid.lo, grid.hi])
    box = check_box(*box)
    est = check_inputs(reflectors, grid, settings, box)
    pieces = charts.split(reflectors)
    sizes = known_sizes(settings, len(pieces), len(reflectors))
    folder = cachefile.make_folder(path)
    digest = _inputs_digest(pieces, grid, settings, box)
    describe = f"{grid.count} locations {grid.shape}, {settings.describe()}, reflectors {[m.name for m in reflectors]}"
    with BuildLock(folder, digest, describe, cancel, notice):
        cachefile.remove_temporaries(folder)
        todo = [k for k in range(grid.count) if shard is None or k % shard[1] == shard[0]]
        stats = _kept(folder, todo, digest, box, sizes, grid)
        pending = [k for k in todo if k not in stats]
        _check_disk(folder, est.disk_bytes // grid.count * len(pending))
        cancelled = _build(_Scene(pieces, box, settings, sizes["W"]), folder, grid, digest, pending, stats, len(todo),
                           workers, progress, cancel)
        record = _manifest(grid, settings, box, reflectors, pieces, digest, stats)
        # A cancelled build still records what it has, so a reader can say how far it got.
        cachefile.write_json(folder / (cachefile.shard_name(*shard) if shard else cachefile.MANIFEST), record)
    if cancelled:
        raise BuildCancelled(f"build cancelled after {len(stats)} of {len(todo)} locations; they are kept and a new "
                             "build resumes")
    return None if shard else load_cache(folder)


def _kept(folder, todo, digest, box, sizes, grid: Grid) -> dict[int, dict]:
    """Stats of the locations a resumed build keeps: their files are whole, valid and of these
    inputs (checked as a load checks them). Anything else is rebuilt."""
    kept = {}
    nodes = grid.locations()
    for k in todo:
        path = folder / cachefile.location_name(k)
        if not os.path.lexists(path):
            continue
        try:
            _, meta, (size, sha) = cachefile.read_location(path, Identity(k, digest, nodes[k], box, sizes))
        except CorruptCacheError:
            continue
        kept[k] = {**meta["stats"], "file_bytes": size, "sha256": sha, "seconds": None}
    return kept


def _build(scene, folder, grid, digest, pending, stats, total, workers, progress, cancel) -> bool:
    """Build ``pending`` locations into ``stats``; True if cancelled. The first failure (a full
    disk) stops the build: queued locations are dropped, those in flight finish."""
    locations = grid.locations()
    done, start = total - len(pending), time.perf_counter()
    if progress:
        progress(done, total, float("nan"))

    def one(k):
        arrays, st, seconds = scene.build_location(locations[k])
        size, sha = cachefile.write_location(folder / cachefile.location_name(k), arrays,
                                             {"index": k, "inputs": digest, "stats": st})
        return k, {**st, "file_bytes": size, "sha256": sha, "seconds": seconds}

    cancelled = False
    with ThreadPoolExecutor(max_workers=workers) as pool:
        queue = iter(pending)
        running = set()
        while True:
            while not cancelled and len(running) < 2 * workers:
                k = next(queue, None)
                if k is None:
                    break
                running.add(pool.submit(one, k))
            if not running:
                break
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for f in finished:
                try:
                    k, st = f.result()
                except BaseException:
                    for g in running:
                        g.cancel()
                    raise
                stats[k] = st
                done += 1
            if cancel is not None and cancel.is_set():
                cancelled = True
            if progress:
                rate = (time.perf_counter() - start) / max(done - (total - len(pending)), 1)
                progress(done, total, rate * (total - done))
    return cancelled


def _manifest(grid, settings, box, reflectors, pieces, digest, stats: dict[int, dict]) -> dict:
    entries = [{"index": k, "file": cachefile.location_name(k), "bytes": stats[k]["bytes"], "layers": stats[k]["layers"],
                "portals": stats[k]["portals"], "file_bytes": stats[k]["file_bytes"], "sha256": stats[k]["sha256"],
                "rays_per_leaf_avg": stats[k]["rays_per_leaf_avg"], "rays_per_leaf_max": stats[k]["rays_per_leaf_max"],
                "seconds": stats[k].get("seconds")} for k in sorted(stats)]
    return {
        "format": cachefile.FORMAT,
        "version": cachefile.VERSION,
        "inputs": digest,
        "grid": grid.to_json(),
        "settings": settings.to_json(),
        "box": [np.asarray(box[0]).tolist(), np.asarray(box[1]).tolist()],
        # The engine's reflectors are the charts (charts.py), each naming the object it is of.
        "reflectors": [{"name": c.name, "object": reflectors[c.reflector].name, "digest": c.traced.digest(),
                        "triangles": int(len(c.own)), "bounds": [c.traced.bounds[0].tolist(), c.traced.bounds[1].tolist()]}
                       for c in pieces],
        "locations": entries,
        "stats": _summary(entries),
    }


def _summary(entries: list[dict]) -> dict:
    if not entries:
        return {"bytes_per_location": 0.0, "rays_per_leaf_avg": 0.0, "rays_per_leaf_max": 0, "seconds_per_location": None}
    return {
        "bytes_per_location": float(np.mean([e["bytes"] for e in entries])),
        "rays_per_leaf_avg": float(np.mean([e["rays_per_leaf_avg"] for e in entries])),
        "rays_per_leaf_max": int(max(e["rays_per_leaf_max"] for e in entries)),
        "seconds_per_location": _mean_time(entries),
    }


def _mean_time(entries) -> float | None:
    """Mean build time of the locations built by this run (kept ones have no time)."""
    timed = [e["seconds"] for e in entries if e["seconds"] is not None]
    return float(np.mean(timed)) if timed else None


def merge_shards(path):
    """Join the shard manifests of a farm build into the cache manifest (deterministic)."""
    from .cache import load_cache

    folder = Path(path)
    shards = sorted(folder.glob("shard_*_of_*.json"))
    if not shards:
        raise InputError(f"no shard manifests in {folder}")
    records = [cachefile.read_manifest(s, _shard_of(s)) for s in shards]
    first = records[0]
    for s, r in zip(shards, records):
        if r["inputs"] != first["inputs"]:
            raise InputError(f"{s.name} was built from other inputs than {shards[0].name}; rebuild that shard")
    by_index = {loc["index"]: loc for r in records for loc in r["locations"]}
    grid = Grid.from_json(first["grid"])
    missing = sorted(set(range(grid.count)) - set(by_index))
    if missing:
        raise InputError(f"{len(missing)} of {grid.count} locations are in no shard (e.g. #{missing[0]}); build the missing shards")
    merged = dict(first)
    merged["locations"] = [by_index[k] for k in sorted(by_index)]
    merged["stats"] = _summary(merged["locations"])
    with BuildLock(folder, first["inputs"], f"merging {len(shards)} shards"):
        cachefile.write_json(folder / cachefile.MANIFEST, merged)
    return load_cache(folder)


def _shard_of(path: Path) -> tuple[int, int]:
    """(i, n) from a shard manifest's name, shard_iii_of_nnn.json."""
    parts = path.stem.split("_")
    try:
        i, n = int(parts[1]), int(parts[3])
    except (IndexError, ValueError):
        raise InputError(f"{path.name} is not named like a shard manifest (shard_000_of_004.json)") from None
    if not 0 <= i < n:
        raise InputError(f"{path.name} names shard {i} of {n}, which does not exist")
    return i, n
