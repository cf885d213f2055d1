"""Static objects made ready for reflection, once per object and cache: culled to what a mirror
may show (reach.py), refined where a mirror bends them (subdivision.py; points among sparse
rays are not projected at all, spacing.py), and kept in the cache folder (derived.py), keyed by
the object's world-space triangles (or a digest of what they are made from) and the cache.

Refinement judges an edge from the sampling grid's middle and its corners (what any eye in the
volume may see). An item of kind "refined" holds the refined positions (float64: they are
projected), normals and UVs (float32: they are only drawn), triangles and their surface groups;
its meta record says how many of the object's triangles were culled.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import cacheschema as schema
from .cacheschema import Int
from .derived import Derived, key_of
from .errors import ReflMorphError, stop_if_cancelled
from .projection import IMAGES, image_keys
from .reach import RESOLUTION, Reach
from .spacing import RESOLUTION as SPACING_RESOLUTION
from .spacing import BIN_RATIO, FIRST_BIN, SAFETY, SPECIAL, Spacing
from .subdivision import BOUNDARY_PIXELS, EDGE_PIXELS, MAX_SLOTS, ReflectedMesh, chunked, map_views, subdivide

# Refinement stops at this share of the scene box diagonal: footprints vanish at caustics.
MIN_EDGE_SHARE = 5e-4
# An edge no mirror shows is split down to this share of the diagonal (subdivide's max_edge).
MAX_EDGE_SHARE = 1 / 48
# Refinement projects every new vertex at each probe in every layer: with more layers than this
# (a mirror cut into many charts) the probes are the grid's middle and two opposite corners,
# not the middle and all eight.
MANY_LAYERS = 8
# What an item's key covers besides its inputs: change it when refinement changes its answer.
_RECIPE = ("refined", 1, MIN_EDGE_SHARE, MAX_EDGE_SHARE, MANY_LAYERS, MAX_SLOTS, IMAGES, EDGE_PIXELS, BOUNDARY_PIXELS)
_SPACING_RECIPE = (5, SPACING_RESOLUTION, SAFETY, FIRST_BIN, BIN_RATIO, SPECIAL, MANY_LAYERS, MAX_EDGE_SHARE,
                   BOUNDARY_PIXELS)
# Objects with more points than this are refined with the spacing bound (spacing.py): made once
# per cache, it costs about what projecting this many points at the probes does.
BOUNDED_POINTS = 50_000
_META = {"triangles": Int(), "culled": Int()}


@dataclass
class Refined:
    """An object's refined triangles and how many of its own were culled."""

    mesh: ReflectedMesh
    triangles: int  # the object's, before culling and refinement
    culled: int
    reused: bool  # from the derived store


def refine(cache, mesh: ReflectedMesh, owner: np.ndarray | None = None, least=None) -> ReflectedMesh:
    """Split triangles until every edge spans a few rays where a mirror shows it, judged from
    the sampling grid's middle and its corners. ``owner``: per vertex, the reflector it lies on
    (-1 for none; a mirror's own points are no reflection of it). ``least``: a lower bound on
    the rays' spacing at points (Spacing.at), which spares projecting the ends of short edges."""
    if len(mesh.triangles) == 0:
        return mesh
    attributes = dict(mesh.attributes)
    attributes["owner"] = np.full((len(mesh.positions), 1), -1.0) if owner is None else \
        np.asarray(owner, np.float64).reshape(-1, 1)
    diagonal = float(np.linalg.norm(cache.box[1] - cache.box[0]))
    fine = subdivide(ReflectedMesh(mesh.positions, mesh.triangles, attributes, mesh.labels), chunked(_views(cache)),
                     max_edge=_max_edge(cache), min_edge=diagonal * MIN_EDGE_SHARE, least=least)
    del fine.attributes["owner"]
    return fine


def _max_edge(cache) -> float:
    """subdivide's max_edge: MAX_EDGE_SHARE of the scene box diagonal."""
    return float(np.linalg.norm(cache.box[1] - cache.box[0])) * MAX_EDGE_SHARE


def _probes(cache) -> list[int]:
    """The locations refinement judges from: the grid's middle and its corners."""
    g = cache.grid
    n = np.asarray(g.shape) - 1
    corners = [(0, 0, 0), (1, 1, 1)] if len(cache.layers) > MANY_LAYERS else list(np.ndindex(2, 2, 2))
    return sorted({int(g.index(n // 2))} | {int(g.index(n * np.array(c))) for c in corners})


def _views(cache):
    """subdivide's views: points projected at the probes."""
    keys = image_keys(cache.layers)
    probes = _probes(cache)

    def views(points, attrs):
        # A midpoint's owner is its edge's: both ends on one reflector, or -1 with -1.
        who = np.rint(attrs["owner"][:, 0]).astype(np.int64)
        return map_views(cache.project_at(points, probes, who), keys, len(points))

    return views


class Refinements:
    """The static objects of one cache, refined and kept (see the module docstring)."""

    def __init__(self, cache, cancel=None):
        self.cache = cache
        self._cancel = cancel  # a threading.Event that stops making the grids (a build's Esc)
        self.store = Derived(cache.folder)
        self._reach: Reach | None = None
        self._spacing: Spacing | None = None
        # Objects are refined in parallel; each grid is made once.
        self._reach_lock, self._spacing_lock = threading.Lock(), threading.Lock()

    @property
    def reach(self) -> Reach:
        """The cache's reach grid: kept beside it, else made from every location's octree."""
        with self._reach_lock:
            if self._reach is None:
                key = key_of("reach", RESOLUTION, self.cache.inputs_hash)
                kept = self.store.load("reach", key, schema.REACH, {"R": RESOLUTION})
                if kept is not None:
                    self._reach = Reach(*self.cache.box, kept[0]["voxels"].astype(bool))
                else:
                    octrees = (stop_if_cancelled(self._cancel) or self.cache.location(i).octree
                               for i in range(self.cache.grid.count))
                    self._reach = Reach.of(self.cache.box, octrees)
                    self.store.save("reach", key, {"voxels": self._reach.voxels.astype(np.uint8)})
            return self._reach

    @property
    def spacing(self) -> Spacing:
        """The cache's ray spacing bound: kept beside it, else made from the probes' rays once."""
        with self._spacing_lock:
            if self._spacing is None:
                key = key_of("spacing", *_SPACING_RECIPE, self.cache.inputs_hash)
                kept = self.store.load("spacing", key, schema.SPACING, {"S": SPACING_RESOLUTION})
                if kept is not None:
                    self._spacing = Spacing(*self.cache.box, kept[0]["least"])
                else:
                    probes = [self.cache.location(i) for i in _probes(self.cache)]
                    self._spacing = Spacing.of(self.cache.box, probes, self.cache.settings.seed_stride,
                                               _max_edge(self.cache) / BOUNDARY_PIXELS, self._cancel)
                    self.store.save("spacing", key, {"least": self._spacing.least})
            return self._spacing

    def prepare(self, spacing: bool):
        """Make (or read) the cache's grids before the objects ask for them: the reach grid,
        and the spacing bound when ``spacing``."""
        _ = self.reach  # made or read, then kept
        if spacing:
            _ = self.spacing

    def refine(self, mesh: ReflectedMesh, owner: np.ndarray | None = None) -> ReflectedMesh:
        """refine() of one object, not kept, with the spacing bound where it pays off: on an
        object (not a mirror's own triangles) with more than BOUNDED_POINTS points."""
        least = self.spacing.at if owner is None and len(mesh.positions) > BOUNDED_POINTS else None
        return refine(self.cache, mesh, owner, least)

    def get(self, mesh: ReflectedMesh | Callable[[], ReflectedMesh], groups: int, owner: np.ndarray | None = None,
            source: str | None = None, cull: bool = True) -> Refined:
        """One object's triangles (world space, labels < ``groups``), culled and refined.
        ``owner``: per vertex, the reflector it lies on (the mirrors' own triangles, seen in
        reflections as portals: refined, not culled). ``source``: a digest of what the
        triangles are made from (the object's mesh as Blender holds it, and its matrix), which
        keys the kept refinement instead of the triangles themselves; ``mesh`` may then be a
        function that makes them, called only when nothing is kept (a warm start of a big
        scene skips preparing its triangles). ``cull``: else every triangle is kept (a moving
        object, refined where it is, may move to where rays pass)."""
        made_of = ("source", source) if source is not None else (
            mesh.positions, mesh.triangles, mesh.attributes["normal"], mesh.attributes["uv"], mesh.labels)
        key = key_of(*_RECIPE, self.cache.inputs_hash, groups, *made_of, "" if owner is None else owner, cull)
        kept = self.store.load("refined", key, schema.REFINED, {"G": max(groups, 1)}, _META)
        if kept is not None:
            a, meta = kept
            fine = ReflectedMesh(a["positions"], a["triangles"].astype(np.int64),
                                 {"normal": a["normal"], "uv": a["uv"]}, a["labels"].astype(np.int64))
            return Refined(fine, meta["triangles"], meta["culled"], True)
        mesh = mesh() if callable(mesh) else mesh
        if owner is not None or not cull or len(mesh.triangles) == 0:
            shown = np.ones(len(mesh.triangles), bool)
        else:
            shown = self.reach.shown(mesh.positions, mesh.triangles)
        fine = self.refine(_subset(mesh, shown), owner)
        # As kept: normals and UVs are only drawn (float32), positions are projected.
        fine = ReflectedMesh(np.asarray(fine.positions, np.float64), fine.triangles,
                             {k: np.asarray(fine.attributes[k], np.float32) for k in ("normal", "uv")}, fine.labels)
        culled = int((~shown).sum())
        self.store.save("refined", key, {
            "positions": fine.positions, "normal": fine.attributes["normal"], "uv": fine.attributes["uv"],
            "triangles": np.asarray(fine.triangles, np.int32), "labels": np.asarray(fine.labels, np.int32)},
            {"triangles": len(mesh.triangles), "culled": culled})
        return Refined(fine, len(mesh.triangles), culled, False)


def make_grids(path, cancel=None) -> str | None:
    """Make a built cache's grids (reach and spacing), the last step of a build, on a cache
    object of their own (the projectors they read are not kept): None, or why they were not
    made (a one-line reason; the first start of Live Reflections makes them then). ``cancel``
    (an Event: the build's Esc) stops them; the cache stays whole."""
    from .cache import load_cache

    try:
        Refinements(load_cache(path), cancel).prepare(spacing=True)
    except (ReflMorphError, MemoryError, OSError) as e:
        return f"the cache's grids were not made ({e}); the first start makes them"
    return None


def _subset(mesh: ReflectedMesh, keep: np.ndarray) -> ReflectedMesh:
    """The triangles ``keep`` and the vertices they use."""
    if keep.all():
        return mesh
    T = mesh.triangles[keep]
    used, inverse = np.unique(T, return_inverse=True)
    return ReflectedMesh(mesh.positions[used], inverse.reshape(-1, 3),
                         {k: v[used] for k, v in mesh.attributes.items()}, mesh.labels[keep])
