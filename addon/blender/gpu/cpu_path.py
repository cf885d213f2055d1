"""The CPU path: static geometry projected at each cell corner once, on the CPU (numpy, kept per
location), uploaded per cell and blended in the vertex shader each frame; moving objects morphed
in numpy every frame and drawn at their virtual points.

CpuScene holds what every viewport shares: the static vertex buffer, the projections per
location, the cells planned ahead and the cells in use; CpuPath is one viewport's: the cell its
eye is in and where the eye heads. Two viewports in two cells keep both cells.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from concurrent.futures import Future
from functools import partial

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core.gpu_data import agree_angle, cell_values, corner_projections
from ...core.gpu_layout import BLEND_PARAMS
from ...core.subdivision import straddling
from . import shaders
from .draw_items import DrawItem, Geometry
from .textures import row_texture

_PLANS_KEPT = 2  # cells planned ahead of the eye and kept (a plan holds a cell's corner projections)


def _bind_blend(corners, params, sh):
    sh.uniform_sampler("corners", corners)
    sh.uniform_block("blend", params)


class CpuCell:
    """One cell's static draw data on the GPU, per layer: the corner projections, the blend's
    uniform buffer and the kept triangles' batches (with their surfaces)."""

    def __init__(self, key, layers: list):
        self.key = key
        self.layers = layers  # (layer, corner texture, uniform buffer, [(batch, surface)])

    def items(self, cache, cell, eye) -> list[DrawItem]:
        values = cell_values(cache.grid.locations()[cell.corners], cell.weights, eye)
        items = []
        for layer, corners, params, batches in self.layers:
            params.update(gpu.types.Buffer("FLOAT", BLEND_PARAMS.floats,
                                           BLEND_PARAMS.pack(cell=values, agree_angle=agree_angle(cache, cell, layer))))
            bind = partial(_bind_blend, corners, params)
            items += [DrawItem(batch, layer, surface, shaders.reflected_blend(), bind) for batch, surface in batches]
        return items


class CpuScene:
    """What every viewport of the CPU path shares (see the module docstring)."""

    name = "CPU"
    description = "CPU: static once per cell, moving each frame"

    def __init__(self, cache, static: Geometry, moving: dict[str, Geometry]):
        self.cache = cache
        self.static = static
        self.moving = moving
        self.points = cache.static(static.mesh.positions, static.vertex_owner())
        self._format = gpu.types.GPUVertFormat()
        for name, width in (("pos", 3), ("nor", 3), ("uv", 2)):
            self._format.attr_add(id=name, comp_type="F32", len=width, fetch_mode="FLOAT")
        self._planned: OrderedDict[tuple, Future] = OrderedDict()  # cells ahead of an eye -> future of _plan
        self._cells = weakref.WeakValueDictionary()  # cell -> CpuCell, while a viewport draws it
        self.cells_prepared = 0  # cells made ready to draw (each a cell change's cost)

    def _vertices(self, used: np.ndarray):
        """A vertex buffer of the static vertices ``used`` (a layer's), in that order."""
        m = self.static.mesh
        vbo = gpu.types.GPUVertBuf(self._format, len(used))
        for name, values in (("pos", m.positions), ("nor", m.attributes["normal"]), ("uv", m.attributes["uv"])):
            vbo.attr_fill(name, np.asarray(values[used], np.float32))
        return vbo

    def path(self) -> "CpuPath":
        return CpuPath(self)

    def cell(self, cell) -> CpuCell:
        """The draw data of the eye's cell: shared with a viewport already in it, else made."""
        ready = self._cells.get(cell.cell)
        if ready is None:
            ready = self._prepare(cell)
            self._cells[cell.cell] = ready
            self.cells_prepared += 1
        return ready

    def plan_ahead(self, key):
        """Plan the cell ``key`` (the one an eye heads into) in the background: its corners
        projected and its triangles sorted out, so that entering it costs only the upload."""
        if key is None or key in self._planned:
            return
        corners = self.cache.grid.corners(key)
        self.points.prefetch(corners)
        self._planned[key] = self.cache.background(self._plan, corners)
        while len(self._planned) > _PLANS_KEPT:
            self._planned.popitem(last=False)[1].cancel()

    def close(self):
        for future in self._planned.values():
            future.cancel()
        self._planned.clear()

    def _prepare(self, cell) -> CpuCell:
        future = self._planned.pop(cell.cell, None)
        if future is not None and not future.cancel():
            plan = future.result()  # planned ahead (or being planned now)
        else:
            plan = self._plan(cell.corners)
        T = self.static.mesh.triangles
        layers = []
        for layer, texels, keep, used in plan:
            params = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", BLEND_PARAMS.floats,
                                                              np.zeros(BLEND_PARAMS.floats, np.float32)))
            vbo = self._vertices(used)  # row k of the corners texture is the layer's vertex k
            remap = np.full(len(self.static.mesh.positions), -1, np.int64)
            remap[used] = np.arange(len(used))
            batches = []
            for g, sl in self.static.group_slices():
                tris = remap[T[sl][keep[sl]]]
                if len(tris):
                    ibo = gpu.types.GPUIndexBuf(type="TRIS", seq=tris.astype(np.int32))
                    batches.append((gpu.types.GPUBatch(type="TRIS", buf=vbo, elem=ibo), self.static.surfaces[g]))
            layers.append((layer, row_texture(texels), params, batches))
        return CpuCell(cell.cell, layers)

    def _plan(self, corners) -> list[tuple]:
        """What a cell draws, per layer: (corner projections, triangles kept). numpy only, so
        that it can run in the background."""
        by_index = {i: self.points.at(i) for i in dict.fromkeys(corners.tolist())}
        locations = self.cache.grid.locations()
        layers = sorted({p.layer for ps in by_index.values() for p in ps}, key=lambda l: (len(l), l))
        # The blend at the cell's centre: a triangle whose vertices show different images of
        # themselves there is torn even where no single corner sees all three.
        centre = {p.layer: p for p in self.points.morph(locations[corners].mean(axis=0))}
        T = self.static.mesh.triangles
        plan = []
        for layer in layers:
            per_corner = []
            seen = np.zeros(len(self.static.mesh.positions), bool)
            torn = straddling(T, centre[layer].pixel) if layer in centre else np.zeros(len(T), bool)
            for index in corners.tolist():
                p = next((q.dense() for q in by_index[index] if q.layer == layer), None)
                per_corner.append((locations[index], p))
                if p is not None:
                    seen |= p.valid
                    torn |= straddling(T, np.where(p.valid[:, None], p.pixel, np.nan))
            keep = seen[T].all(axis=1) & ~torn
            if keep.any():
                # The layer's own vertices only: a chart shows a few of the scene's.
                used = np.unique(T[keep])
                plan.append((layer, corner_projections([(e, None if p is None else p.take(used)) for e, p in per_corner]),
                             keep, used))
        return plan


class CpuPath:
    """One viewport's CPU path."""

    def __init__(self, scene: CpuScene):
        self.scene = scene
        self._cell: CpuCell | None = None
        self._last_eye = None

    def update(self, eye, objects) -> list[DrawItem]:
        """What to draw for ``eye``; ``objects`` maps names to objects (moving ones' matrices)."""
        scene, cache = self.scene, self.scene.cache
        eye = np.asarray(eye, np.float64)
        cell = cache.locate(eye)
        if self._cell is None or self._cell.key != cell.cell:
            self._cell = scene.cell(cell)
            cache.prefetch(cache.neighbours(cell))  # loaded from disk in the background
        if self._last_eye is not None:
            scene.plan_ahead(cache.grid.ahead(eye, eye - self._last_eye))
        self._last_eye = eye
        items = self._cell.items(cache, cell, eye)
        for name, geometry in scene.moving.items():
            ob = objects.get(name)
            if ob is not None:
                items += _moving_items(cache, geometry, eye, np.array(ob.matrix_world))
        return items


def _moving_items(cache, geometry: Geometry, eye, matrix_world) -> list[DrawItem]:
    """A moving object's geometry (object space), morphed on the CPU for this frame."""
    m = geometry.mesh
    M = np.asarray(matrix_world, np.float64)
    world = m.positions @ M[:3, :3].T + M[:3, 3]
    normals = m.attributes["normal"] @ np.linalg.inv(M[:3, :3])
    sh = shaders.reflected_virtual()
    items = []
    for p in cache.morph(world, eye):
        keep = p.valid[m.triangles].all(axis=1) & ~straddling(m.triangles, p.pixel)
        if not keep.any():
            continue
        attrs = {"pos": p.virtual_point, "nor": normals, "uv": m.attributes["uv"], "world": world,
                 "drop": (~p.valid).astype(np.float32)}
        attrs = {k: np.nan_to_num(np.asarray(v, np.float32)) for k, v in attrs.items()}
        for g, sl in geometry.group_slices():
            tris = m.triangles[sl][keep[sl]]
            if len(tris):
                batch = batch_for_shader(sh, "TRIS", attrs, indices=tris.astype(np.int32))
                items.append(DrawItem(batch, p.layer, geometry.surfaces[g], sh))
    return items
