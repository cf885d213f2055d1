"""The CPU path: static geometry projected at each cell corner once, on the CPU (numpy, kept per
location), uploaded per cell and blended in the vertex shader each frame; moving objects morphed
in numpy every frame and drawn at their virtual points.

CpuScene holds what every viewport shares; each static object is a part of it (CpuPart: its
projections per location, its cells planned and uploaded), so that adding, removing or editing
one object re-does that object only. CpuPath is one viewport's: the cell its eye is in and where
the eye heads. A cell is planned on the background thread and uploaded by a viewport's frames,
in pieces within each frame's budget (textures.Budget): until every part of it is ready, a
viewport that was in another cell draws that one (weighted at its nearest point to the eye), so
no frame waits for a cell; a part added to the eye's own cell is drawn once it is ready.
"""

from __future__ import annotations

from collections import OrderedDict
from concurrent.futures import Future
from dataclasses import dataclass, field
from functools import partial

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core import projection
from ...core.gpu_data import (agree_angle, blank_segments, camera_values, cell_values, corner_maps,
                              corner_projections)
from ...core.gpu_layout import BLEND_PARAMS
from ...core.subdivision import straddling
from . import shaders
from .draw_items import DrawItem, Geometry
from .textures import Budget, array_texture, row_texture
from .waiters import Waiters

_PLANS_KEPT = 4  # cells per part planned (or being planned) and kept: the eyes' and those ahead
_UPLOADS_KEPT = 2  # cells per part kept on the GPU: those viewports draw
# A part's cell is uploaded in pieces of this many triangles (~16k vertices, 9 MB of corner
# projections, ~10 ms on llvmpipe): a frame makes pieces within its textures.Budget.
PIECE_TRIANGLES = 32768


def _bind_blend(corners, maps, params, sh):
    sh.uniform_sampler("corners", corners)
    sh.uniform_sampler("maps", maps)
    sh.uniform_block("blend", params)


class _Futures:
    """Work per cell, made in the background (or here), the ``kept`` latest kept."""

    def __init__(self, submit, kept: int):
        self._submit = submit  # cache.background
        self._kept = kept
        self._items: OrderedDict[tuple, Future] = OrderedDict()

    def get(self, key, work, now: bool = False) -> Future:
        """The future of ``work()`` for ``key`` (queued unless ``now``: made here unless it is
        already being made)."""
        future = self._items.get(key)
        if future is None or (now and future.cancel()):
            if now:
                future = Future()
                future.set_result(work())
            else:
                future = self._submit(work)
            self._items[key] = future
            while len(self._items) > self._kept:
                self._items.popitem(last=False)[1].cancel()
        self._items.move_to_end(key)
        return future

    def __contains__(self, key) -> bool:
        return key in self._items

    def __iter__(self):
        return iter(list(self._items))

    def pop(self, key):
        self._items.pop(key, None)

    def busy(self) -> bool:
        return any(not f.done() for f in self._items.values())

    def clear(self):
        for future in self._items.values():
            future.cancel()
        self._items.clear()


class _Made:
    """Per cell, what is made one step at a time within frames' budgets (a part's pieces, the
    maps' textures): whole cells, the ``kept`` latest kept; half-made ones until forgotten (a
    viewport's progress is never evicted for another's)."""

    def __init__(self, kept: int):
        self._kept = kept
        self._items: OrderedDict[tuple, list] = OrderedDict()
        self._partial: set = set()  # cells not all made yet
        self.finished = 0  # cells made whole

    def get(self, key, todo: list, make, budget: Budget) -> list | None:
        """``make`` of each of ``todo`` for the cell, those not made yet made one after another
        while the budget lasts: all of them, or None (later frames make the rest)."""
        done = self._items.get(key)
        if done is None:
            done = self._items[key] = []
            self._partial.add(key)
            whole = [k for k in self._items if k not in self._partial]
            for old in whole[:max(len(whole) - self._kept, 0)]:
                del self._items[old]
        self._items.move_to_end(key)
        while len(done) < len(todo) and budget.more():
            done.append(make(todo[len(done)]))
        if len(done) < len(todo):
            return None
        if key in self._partial:
            self._partial.discard(key)
            self.finished += 1
        return done

    def whole(self, key) -> list | None:
        return None if key in self._partial else self._items.get(key)

    def forget(self, key):
        """Give up the cell if it is half made (no viewport waits for it)."""
        if key in self._partial:
            self._partial.discard(key)
            del self._items[key]

    @property
    def busy(self) -> bool:
        return bool(self._partial)

    def clear(self):
        self._items.clear()
        self._partial.clear()


@dataclass
class CpuCell:
    """One cell's static draw data on the GPU: per piece of a part (a (layer, image)'s kept
    triangles, PIECE_TRIANGLES at most) the corner projections and the triangles' batches; per
    key one blend uniform buffer, what it holds for the whole cell, and the corners' ray maps
    of the layer (the polish's)."""

    key: tuple
    generation: int  # of the scene's parts it was made from
    pieces: list  # ((layer, image), corner texture, [(batch, surface)]) of every ready part
    parts: frozenset  # the keys of the parts it draws
    complete: bool  # every part of the scene is in it
    params: dict = field(default_factory=dict)  # (layer, image) -> uniform buffer
    fixed: dict = field(default_factory=dict)  # (layer, image) -> BLEND_PARAMS values of the cell
    maps: dict = field(default_factory=dict)  # layer -> array texture of its corners' ray maps

    def items(self, cache, cell, eye) -> list[DrawItem]:
        values = cell_values(cache.grid.locations()[cell.corners], cell.weights, eye)
        for key, params in self.params.items():
            params.update(gpu.types.Buffer("FLOAT", BLEND_PARAMS.floats, BLEND_PARAMS.pack(
                cell=values, agree_angle=agree_angle(cache, cell, key[0]), **self.fixed[key])))
        sh = shaders.reflected_blend()
        return [DrawItem(batch, key[0], surface, sh, partial(_bind_blend, corners, self.maps[key[0]], self.params[key]))
                for key, corners, batches in self.pieces for batch, surface in batches]


class CpuPart:
    """One static object of the CPU path: its geometry, its projections per location, and per
    cell its plan (a future, numpy only: made in the background) and its upload."""

    def __init__(self, cache, geometry: Geometry, vertex_format):
        self.cache = cache
        self.geometry = geometry
        self.owner = geometry.vertex_owner()  # per vertex: projected with it, and drawn with it (the polish)
        self.points = cache.static(geometry.mesh.positions, self.owner)
        self._format = vertex_format
        self.plans = _Futures(cache.background, _PLANS_KEPT)
        self.uploads = _Made(_UPLOADS_KEPT)  # per cell, its pieces on the GPU

    def plan(self, key, corners, now: bool = False) -> Future:
        """The future of the cell's plan (queued on the background thread; ``now``: made here
        unless it is already being made)."""
        if not now and key not in self.plans:
            self.points.prefetch(corners)  # the corners' projections, queued ahead of the plan
        return self.plans.get(key, partial(self._plan, corners), now)

    def upload(self, key, plan, budget: Budget) -> list | None:
        """The cell's pieces on the GPU: (key, corner texture, [(batch, surface)]) per piece of
        the plan, made one after another until all are (returned) or the frame's budget is
        spent (None: later frames make the rest)."""
        return self.uploads.get(key, plan, lambda piece: self._upload(*piece), budget)

    def close(self):
        self.plans.clear()
        self.uploads.clear()

    def _upload(self, key, texels, kept, used):
        m = self.geometry.mesh
        vbo = gpu.types.GPUVertBuf(self._format, len(used))  # row k of the corners texture is vertex used[k]
        for name, values in (("pos", m.positions), ("nor", m.attributes["normal"]), ("uv", m.attributes["uv"]),
                             ("owner", self.owner)):
            vbo.attr_fill(name, np.asarray(values[used], np.float32).reshape(len(used), -1))
        batches = []
        for g, sl in self.geometry.group_slices():
            a, b = np.searchsorted(kept, [sl.start, sl.stop])
            tris = np.searchsorted(used, m.triangles[kept[a:b]])  # used is sorted: the rows of the vertices
            if len(tris):
                ibo = gpu.types.GPUIndexBuf(type="TRIS", seq=tris.astype(np.int32))
                batches.append((gpu.types.GPUBatch(type="TRIS", buf=vbo, elem=ibo), self.geometry.surfaces[g]))
        return key, row_texture(texels), batches

    def _plan(self, corners) -> list[tuple]:
        """What a cell draws of this part, in pieces of at most PIECE_TRIANGLES triangles per
        (layer, image): (key, corner projections, triangles kept (ascending), the vertices
        they use)."""
        by_index = {i: self.points.at(i) for i in dict.fromkeys(corners.tolist())}
        locations = self.cache.grid.locations()
        keys = sorted({p.key for ps in by_index.values() for p in ps}, key=lambda k: (len(k[0]), k))
        T = self.geometry.mesh.triangles
        if not keys or len(T) == 0:
            return []
        # The blend at the cell's centre: a triangle whose vertices show different images of
        # themselves there is torn even where no single corner sees all three.
        centre = {p.key: p for p in self.points.morph(locations[corners].mean(axis=0))}
        plan = []
        for key in keys:
            per_corner = []
            seen = np.zeros(len(self.geometry.mesh.positions), bool)
            torn = straddling(T, centre[key].pixel) if key in centre else np.zeros(len(T), bool)
            for index in corners.tolist():
                p = next((q.dense() for q in by_index[index] if q.key == key), None)
                per_corner.append((locations[index], p))
                if p is not None:
                    seen |= p.valid
                    torn |= straddling(T, np.where(p.valid[:, None], p.pixel, np.nan))
            kept = np.nonzero(seen[T].all(axis=1) & ~torn)[0]
            for start in range(0, len(kept), PIECE_TRIANGLES):
                piece = kept[start:start + PIECE_TRIANGLES]
                used = np.unique(T[piece])  # the piece's own vertices only: a chart shows a few of the scene's
                plan.append((key, corner_projections([(e, None if p is None else p.take(used)) for e, p in per_corner]),
                             piece, used))
        return plan


class CpuScene:
    """What every viewport of the CPU path shares (see the module docstring)."""

    name = "CPU"
    description = "CPU: static once per cell, moving each frame"

    def __init__(self, cache, static: dict, moving: dict[str, Geometry]):
        self.cache = cache
        self.moving = dict(moving)
        self._format = gpu.types.GPUVertFormat()
        for name, width in (("pos", 3), ("nor", 3), ("uv", 2), ("owner", 1)):
            self._format.attr_add(id=name, comp_type="F32", len=width, fetch_mode="FLOAT")
        self.parts: dict = {}
        self.generation = 0  # changes whenever a part is added or removed
        for key, geometry in static.items():
            self.add_static(key, geometry)
        self.cells_prepared = 0  # cells made whole on the GPU (each a cell change's cost)
        # Per cell, its corners' first-bounce ray maps (the polish's): packed in the background,
        # then their textures, made within frames' budgets like the parts' pieces.
        self._maps = _Futures(cache.background, _PLANS_KEPT)
        self._map_textures = _Made(_UPLOADS_KEPT)  # per cell, (layer, texture) of each map
        self._blank = None  # the map later bounces bind: they are not polished
        self._waiters = Waiters()  # of the cells whose uploads are not all made

    def add_static(self, key, geometry: Geometry):
        """Add (or replace) a static part; its cells are planned when an eye needs them."""
        self.remove_static(key)
        self.parts[key] = CpuPart(self.cache, geometry, self._format)
        self.generation += 1

    def remove_static(self, key):
        part = self.parts.pop(key, None)
        if part is not None:
            part.close()
            self.generation += 1

    def set_moving(self, name, geometry: Geometry):
        self.moving[name] = geometry

    def remove_moving(self, name):
        self.moving.pop(name, None)

    def path(self) -> "CpuPath":
        return CpuPath(self)

    def planned(self, cell, wait: bool, who=None) -> frozenset:
        """The parts ready to draw the eye's cell: their plans made (the others' queued) and
        uploaded, as far as the frame's textures.Budget goes, for the viewport ``who``
        (``wait``: every part's, planned and uploaded now)."""
        key = cell.cell
        corners = self.cache.grid.corners(key)
        budget = Budget(wait)
        plans = {name: part.plan(key, corners, now=wait) for name, part in self.parts.items()}
        ready, made = frozenset(), sum(part.uploads.finished for part in self.parts.values())
        if self._maps_made(key, corners, wait, budget):
            ready = frozenset(name for name, f in plans.items() if (wait or f.done())
                              and self.parts[name].upload(key, f.result(), budget) is not None)
        if len(ready) < len(self.parts):
            self._waiters.add(key, who)
        else:
            self._waiters.served(key)
            self.cells_prepared += sum(part.uploads.finished for part in self.parts.values()) > made
        return ready

    def cell(self, cell, parts: frozenset) -> CpuCell:
        """The eye's cell drawing ``parts`` (ready: see planned())."""
        pieces = []
        for part in (part for key, part in self.parts.items() if key in parts):  # in the scene's order
            pieces += part.uploads.whole(cell.cell)
        params, fixed, maps = {}, {}, {}
        projectors = [self.cache.location(i) for i in self.cache.grid.corners(cell.cell).tolist()]
        box = self.cache.box
        first_bounces = dict(self._map_textures.whole(cell.cell) or ())
        for key, _, _ in pieces:
            if key in params:
                continue
            layer, image = key
            params[key] = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", BLEND_PARAMS.floats,
                                                                     np.zeros(BLEND_PARAMS.floats, np.float32)))
            fixed[key] = dict(camera=camera_values([q.rays.cameras[layer[0]] for q in projectors]),
                              has_map=np.array([float(layer in q.layers) for q in projectors]),
                              trivial_distance=projection.trivial_distance(*box), image=image, polish=int(len(layer) == 1))
            if len(layer) > 1 and self._blank is None:
                self._blank = array_texture(blank_segments(self.cache.sizes["W"]))
            maps[layer] = first_bounces[layer] if len(layer) == 1 else self._blank
        return CpuCell(cell.cell, self.generation, pieces, parts, len(parts) == len(self.parts), params, fixed, maps)

    def _pack_maps(self, corners) -> dict:
        """Per first-bounce layer of the cell, its corners' ray maps (gpu_data.corner_maps)."""
        projectors = [self.cache.location(i) for i in corners.tolist()]
        layers = sorted({layer for q in projectors for layer in q.layers if len(layer) == 1})
        return {layer: corner_maps(projectors, layer) for layer in layers}

    def _maps_made(self, key, corners, wait: bool, budget: Budget) -> bool:
        """Whether the cell's map textures are all made: packed in the background (``wait``:
        here), then made within the frame's budget."""
        if self._map_textures.whole(key) is not None:
            return True
        packed = self._maps.get(key, partial(self._pack_maps, corners), now=wait)
        if not (wait or packed.done()):
            return False
        if self._map_textures.get(key, list(packed.result().items()),
                                  lambda item: (item[0], array_texture(item[1])), budget) is None:
            return False
        self._maps.pop(key)  # the packed maps let go: made again if the textures are
        return True

    def plan_ahead(self, key):
        """Plan the cell ``key`` (the one an eye heads into) in the background: its corners
        projected, its triangles sorted out and its maps packed, so that entering it costs
        only the uploads."""
        if key is not None:
            corners = self.cache.grid.corners(key)
            for part in self.parts.values():
                part.plan(key, corners)
            if self._map_textures.whole(key) is None:
                self._maps.get(key, partial(self._pack_maps, corners))

    def pending(self) -> bool:
        """Whether a part's plan of some cell is still being made, or a viewport's cell still
        uploaded."""
        return bool(self._waiters) or self._maps.busy() or any(part.plans.busy() for part in self.parts.values())

    def uploading(self) -> bool:
        """Whether a cell's uploads are half made: the next frame goes on with them."""
        return self._map_textures.busy or any(part.uploads.busy for part in self.parts.values())

    def drop(self, key, who):
        """The viewport ``who`` waits for the cell no more: its half-made uploads are given up
        if no other one does."""
        if self._waiters.leave(key, who):
            self._map_textures.forget(key)
            for part in self.parts.values():
                part.uploads.forget(key)

    def close(self):
        self._maps.clear()
        for part in self.parts.values():
            part.close()


class CpuPath:
    """One viewport's CPU path."""

    def __init__(self, scene: CpuScene):
        self.scene = scene
        self._cell: CpuCell | None = None
        self._last_eye = None
        self._in = None  # the cell the eye was in (the scene uploads it for this viewport)

    def update(self, eye, objects, wait: bool = True) -> list[DrawItem]:
        """What to draw for ``eye``; ``objects`` maps names to objects (moving ones' matrices).
        ``wait``: prepare the eye's cell now if it is not ready (an offscreen render); else
        (the viewport) keep drawing the cell drawn before until it is."""
        scene, cache = self.scene, self.scene.cache
        eye = np.asarray(eye, np.float64)
        cell = cache.locate(eye)
        if self._in not in (None, cell.cell):
            scene.drop(self._in, self)
        self._in = cell.cell
        now = self._cell
        if now is None or now.key != cell.cell or now.generation != scene.generation or not now.complete:
            parts = scene.planned(cell, wait, self)
            stale = now is None or now.generation != scene.generation
            # Made anew only when it draws more than the cell drawn so far: another cell, not
            # yet whole, leaves the one drawn so far standing in.
            if stale or len(parts) == len(scene.parts) or (now.key == cell.cell and parts != now.parts):
                if now is None or now.key != cell.cell:
                    cache.prefetch(cache.neighbours(cell))  # loaded from disk in the background
                self._cell = scene.cell(cell, parts)
        if self._last_eye is not None:
            scene.plan_ahead(cache.grid.ahead(eye, eye - self._last_eye))
        self._last_eye = eye
        drawn = self._cell
        where = cell if drawn.key == cell.cell else cache.grid.locate_in(drawn.key, eye)
        items = drawn.items(cache, where, eye)
        for name, geometry in scene.moving.items():
            ob = objects.get(name)
            if ob is not None:
                items += _moving_items(cache, geometry, eye, np.array(ob.matrix_world))
        return items

    def close(self):
        """The viewport is closed: it waits for no cell."""
        if self._in is not None:
            self.scene.drop(self._in, self)
            self._in = None

    def settled(self, eye) -> bool:
        """Whether this viewport draws the cell of ``eye`` whole (as a render waiting for it would)."""
        c = self._cell
        return c is not None and c.key == self.scene.cache.locate(eye).cell and c.complete

    def draws(self, key) -> bool:
        """Whether this viewport draws the static part ``key`` now (a cell of an older
        generation may draw a part of that name that has been replaced since)."""
        c = self._cell
        return c is not None and c.generation == self.scene.generation and key in c.parts


def _moving_items(cache, geometry: Geometry, eye, matrix_world) -> list[DrawItem]:
    """A moving object's geometry (object space), morphed on the CPU for this frame."""
    m = geometry.mesh
    M = np.asarray(matrix_world, np.float64)
    world = m.positions @ M[:3, :3].T + M[:3, 3]
    normals = m.attributes["normal"] @ np.linalg.inv(M[:3, :3])
    sh = shaders.reflected_virtual()
    items = []
    for p in cache.morph(world, eye):
        # Later bounces settle nothing (settled is None there).
        settled = np.zeros(len(p.valid), bool) if p.settled is None else p.settled
        # Every vertex drawn and one seen (a triangle of settled vertices only shows nothing).
        keep = ((p.valid | settled)[m.triangles].all(axis=1) & p.valid[m.triangles].any(axis=1)
                & ~straddling(m.triangles, p.pixel))
        if not keep.any():
            continue
        drop = np.where(p.valid, 0.0, np.where(settled, shaders.DROP_SETTLED, shaders.DROPPED))
        surface = np.where(settled[:, None], p.settled_point, world) if settled.any() else world
        attrs = {"pos": p.virtual_point, "nor": normals, "uv": m.attributes["uv"], "world": surface, "drop": drop}
        attrs = {k: np.nan_to_num(np.asarray(v, np.float32)) for k, v in attrs.items()}
        for g, sl in geometry.group_slices():
            tris = m.triangles[sl][keep[sl]]
            if len(tris):
                batch = batch_for_shader(sh, "TRIS", attrs, indices=tris.astype(np.int32))
                items.append(DrawItem(batch, p.layer, geometry.surfaces[g], sh))
    return items
