"""GPU resources for the reflected geometry of one view: what the renderer draws.

Static geometry is projected at a cell's 8 corners once (on the CPU, cached per location) and
uploaded as a texture; each frame then only sets the eye's weights, and the vertex shader
blends. Moving objects are morphed on the CPU every frame and uploaded as virtual points.
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core import morph
from ...core.reflected import ReflectedMesh, straddling
from . import shaders
from .renderer import BlendUniforms, DrawItem, Surface


@dataclass
class Geometry:
    """Reflected triangles with their groups' surfaces (labels index ``surfaces``)."""

    mesh: ReflectedMesh
    surfaces: list[Surface]

    def vertex_owner(self) -> np.ndarray:
        """Per vertex, the reflector it lies on (its triangles are that reflector's portal), -1
        for ordinary geometry."""
        owner = np.full(len(self.mesh.positions), -1, np.int64)
        portal = np.array([s.portal for s in self.surfaces], np.int64)[self.mesh.labels]
        on = portal >= 0
        owner[self.mesh.triangles[on].ravel()] = np.repeat(portal[on], 3)
        return owner

    def group_slices(self):
        labels = self.mesh.labels
        for g in range(len(self.surfaces)):
            a, b = np.searchsorted(labels, [g, g + 1])
            if b > a:
                yield g, slice(a, b)


def corner_texels(projections_by_corner: list) -> np.ndarray:
    """(N * 8 * 4, 4) float32 texels: per vertex, per corner (A.xyz, path after), (path gradient,
    J00), (J01, J02, J10, J11), (J12, J20, J21, J22); path after = -1 where not seen."""
    n = next(len(p.valid) for _, p in projections_by_corner if p is not None)  # a corner may not see the layer
    out = np.zeros((n, 8, 4, 4), np.float32)
    out[:, :, 0, 3] = -1.0
    for c, (location, p) in enumerate(projections_by_corner):
        if p is None:
            continue
        v = p.valid
        J = p.eye_jacobian.reshape(-1, 9)
        out[v, c, 0, :3] = p.reflection_point[v]
        out[v, c, 0, 3] = morph.path_after(p, location)[v]
        out[v, c, 1, :3] = p.path_gradient[v]
        out[v, c, 1, 3] = J[v, 0]
        out[v, c, 2] = J[v, 1:5]
        out[v, c, 3] = J[v, 5:9]
    return out.reshape(-1, 4)


def upload_texels(texels: np.ndarray):
    width = shaders.CORNER_TEXTURE_WIDTH
    rows = -(-len(texels) // width)
    data = np.zeros((rows * width, 4), np.float32)
    data[: len(texels)] = texels
    return gpu.types.GPUTexture((width, rows), format="RGBA32F", data=gpu.types.Buffer("FLOAT", data.size, data.ravel()))


_BLEND_FLOATS = 48  # shaders.reflected_blend's BlendParams
_PLANS_KEPT = 2  # cells planned ahead of the eye and kept (a plan holds a cell's corner texels)


class StaticReflections:
    """Static geometry: corner projections re-uploaded on cell change, blended per frame."""

    def __init__(self, cache, geometry: Geometry):
        self.cache = cache
        self.geometry = geometry
        self.points = cache.static(geometry.mesh.positions, geometry.vertex_owner())
        m = geometry.mesh
        attrs = {"pos": m.positions.astype(np.float32), "nor": m.attributes["normal"].astype(np.float32),
                 "uv": m.attributes["uv"].astype(np.float32)}
        fmt = gpu.types.GPUVertFormat()
        fmt.attr_add(id="pos", comp_type="F32", len=3, fetch_mode="FLOAT")
        fmt.attr_add(id="nor", comp_type="F32", len=3, fetch_mode="FLOAT")
        fmt.attr_add(id="uv", comp_type="F32", len=2, fetch_mode="FLOAT")
        self._vbo = gpu.types.GPUVertBuf(fmt, len(m.positions))
        for k, v in attrs.items():
            self._vbo.attr_fill(k, v)
        self._cell = None
        self._last_eye = None
        self._planned: dict[tuple, Future] = {}  # cells ahead of the eye -> future of their _plan
        self._layers = []  # (layer, texture, uniform buffer, [(batch, surface)])

    def update(self, eye) -> list[DrawItem]:
        eye = np.asarray(eye, np.float64)
        cell = self.cache.locate(eye)
        if cell.cell != self._cell:
            self._rebuild(cell)
            self._cell = cell.cell
            self.cache.prefetch(self.cache.neighbours(cell))  # loaded from disk in the background
        if self._last_eye is not None:
            # The cell the eye heads into: its corners projected and its triangles sorted out in
            # the background, so that entering it costs only the upload.
            ahead = self.cache.grid.ahead(eye, eye - self._last_eye)
            if ahead is not None and ahead not in self._planned:
                corners = self.cache.grid.corners(ahead)
                self.points.prefetch(corners)
                self._planned[ahead] = self.cache.background(self._plan, corners)
                while len(self._planned) > _PLANS_KEPT:
                    self._planned.pop(next(iter(self._planned))).cancel()
        self._last_eye = eye
        eyes = self.cache.grid.locations()[cell.corners]
        order = np.argsort(-cell.weights, kind="stable")
        params = np.concatenate([np.column_stack([eyes, cell.weights]).ravel(), np.asarray(eye, float), [morph.MIN_WEIGHT]])
        items = []
        cameras = self.cache.location(int(cell.corners[order[0]])).rays.cameras  # the heaviest corner's, as morph.combine
        for layer, texture, ubo, batches in self._layers:
            agree = morph.AGREE_PIXELS * cameras[layer[0]].pixel_angle
            values = np.concatenate([params, [agree, 0, 0, 0], order]).astype(np.float32)
            ubo.update(gpu.types.Buffer("FLOAT", _BLEND_FLOATS, values))
            blend = BlendUniforms(texture, ubo)
            items += [DrawItem(batch, layer, surface, "blend", blend) for batch, surface in batches]
        return items

    def _rebuild(self, cell):
        future = self._planned.pop(cell.cell, None)
        if future is not None and not future.cancel():
            plan = future.result()  # planned ahead (or being planned now)
        else:
            plan = self._plan(cell.corners)
        T = self.geometry.mesh.triangles
        self._layers = []
        for layer, texels, keep in plan:
            texture = upload_texels(texels)
            ubo = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", _BLEND_FLOATS, np.zeros(_BLEND_FLOATS, np.float32)))
            batches = []
            for g, sl in self.geometry.group_slices():
                tris = T[sl][keep[sl]]
                if len(tris):
                    ibo = gpu.types.GPUIndexBuf(type="TRIS", seq=tris.astype(np.int32))
                    batches.append((gpu.types.GPUBatch(type="TRIS", buf=self._vbo, elem=ibo), self.geometry.surfaces[g]))
            self._layers.append((layer, texture, ubo, batches))

    def _plan(self, corners) -> list[tuple]:
        """What a cell draws, per layer: (corner texels, triangles kept). numpy only, so that
        it can run in the background."""
        by_index = {i: self.points.at(i) for i in dict.fromkeys(corners.tolist())}
        locations = self.cache.grid.locations()
        layers = sorted({p.layer for ps in by_index.values() for p in ps}, key=lambda l: (len(l), l))
        # The blend at the cell's centre: a triangle whose vertices show different images of
        # themselves there is torn even where no single corner sees all three.
        centre = {p.layer: p for p in self.points.morph(locations[corners].mean(axis=0))}
        T = self.geometry.mesh.triangles
        plan = []
        for layer in layers:
            per_corner = []
            seen = np.zeros(len(self.geometry.mesh.positions), bool)
            torn = straddling(T, centre[layer].pixel) if layer in centre else np.zeros(len(T), bool)
            for index in corners.tolist():
                p = next((q for q in by_index[index] if q.layer == layer), None)
                per_corner.append((locations[index], p))
                if p is not None:
                    seen |= p.valid
                    torn |= straddling(T, np.where(p.valid[:, None], p.pixel, np.nan))
            keep = seen[T].all(axis=1) & ~torn
            if keep.any():
                plan.append((layer, corner_texels(per_corner), keep))
        return plan


class MovingReflections:
    """A moving object's geometry (object space): morphed on the CPU each frame."""

    def __init__(self, cache, geometry: Geometry):
        self.cache = cache
        self.geometry = geometry

    def update(self, eye, matrix_world) -> list[DrawItem]:
        m = self.geometry.mesh
        M = np.asarray(matrix_world, np.float64)
        world = m.positions @ M[:3, :3].T + M[:3, 3]
        normals = m.attributes["normal"] @ np.linalg.inv(M[:3, :3])
        items = []
        for p in self.cache.morph(world, eye):
            keep = p.valid[m.triangles].all(axis=1) & ~straddling(m.triangles, p.pixel)
            if not keep.any():
                continue
            attrs = {"pos": p.virtual_point, "nor": normals, "uv": m.attributes["uv"], "world": world,
                     "drop": (~p.valid).astype(np.float32)}
            attrs = {k: np.nan_to_num(np.asarray(v, np.float32)) for k, v in attrs.items()}
            for g, sl in self.geometry.group_slices():
                tris = m.triangles[sl][keep[sl]]
                if len(tris):
                    batch = batch_for_shader(shaders.reflected_virtual(), "TRIS", attrs, indices=tris.astype(np.int32))
                    items.append(DrawItem(batch, p.layer, self.geometry.surfaces[g]))
        return items
