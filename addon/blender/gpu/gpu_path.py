"""The GPU path: every reflected vertex, static or moving, projected and blended in a compute
shader each frame (glsl/morph_compute.glsl: projection.newton + morph.combine), then drawn by
triangle (glsl/morphed_vertex.glsl).

Per frame the CPU only fills a uniform buffer per layer and mesh (gpu_layout.MORPH_PARAMS: the
eye, the cell's corners and weights) and the object matrices; textures change when an eye
enters another cell (the corners' ray maps and seed grids: GpuCell) or when a mesh deforms (its
vertices: GpuMesh). Rigid motion is the model matrix. GpuScene holds what every viewport shares,
GpuPath is one viewport's (the cell its eye is in). A viewport entering another cell keeps
drawing the cell it was in, weighted at its nearest point to the eye, while the background
packs the new cell's layers (gpu_data.cell_layers; a jump to where no corner's data are at
hand: ~3 s) and its frames make their textures, textures.UPLOAD_BUDGET_S of each.
"""

from __future__ import annotations

import weakref
from concurrent.futures import Future
from dataclasses import dataclass
from functools import partial

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core.gpu_data import CellLayer, GpuLocations, agree_angle, cell_layers, cell_values
from ...core.gpu_layout import MESH_TRIANGLE, MESH_VERTEX, MORPH_PARAMS, MORPHED_VERTEX
from . import shaders
from .draw_items import DrawItem, Geometry, as_matrix
from .textures import Budget, array_texture, row_image, row_texture, volume_texture
from .waiters import Waiters


def _bind_morphed(triangles, morphed, sh):
    sh.uniform_sampler("triangles", triangles)
    sh.uniform_sampler("morphed", morphed)


@dataclass
class GpuLayerData:
    maps: object  # 2D array texture of CellLayer.maps (RaySegment texels)
    seeds: object  # 3D texture of CellLayer.seeds (SeedCell records)
    params: np.ndarray  # MORPH_PARAMS packed with what stays in the cell (the frame sets the rest)


class GpuCell:
    """The textures of one cell's 8 corners, per (layer, image), made from its packed layers
    one texture at a time: a viewport makes them over several frames."""

    def __init__(self, key, layers: dict[tuple, CellLayer]):
        self.key = key
        self.keys = list(layers)
        self.data: dict[tuple, GpuLayerData] = {}
        self._packed = dict(layers)  # those whose textures are still to make
        self._maps = None  # the maps' texture of the first of them, made before its seeds'

    def upload(self, budget: Budget) -> bool:
        """Make textures until all are made (returns True) or the frame's budget is spent."""
        while self._packed and budget.more():
            key, layer = next(iter(self._packed.items()))
            if self._maps is None:
                self._maps = array_texture(layer.maps)
                continue
            self.data[key] = GpuLayerData(self._maps, volume_texture(layer.seeds), layer.params)
            self._maps = None
            del self._packed[key]
        return not self._packed


@dataclass
class GpuMesh:
    """One object's reflected geometry on the GPU (object space)."""

    geometry: Geometry
    vertices: object  # row texture of MeshVertex records
    triangles: object  # row texture of MeshTriangle records
    batch: object  # non-indexed, 3 vertices per triangle
    outputs: dict  # (layer, image) -> row image of MorphedVertex records, written by the compute morph

    @classmethod
    def upload(cls, geometry: Geometry) -> "GpuMesh":
        mesh = geometry.mesh
        vertices = MESH_VERTEX.pack(position=mesh.positions, normal=mesh.attributes["normal"], uv=mesh.attributes["uv"],
                                    owner=geometry.vertex_owner())
        triangles = MESH_TRIANGLE.pack(vertices=mesh.triangles)
        corner = np.tile(np.arange(3, dtype=np.float32), len(mesh.triangles))
        batch = batch_for_shader(shaders.reflected_morphed(), "TRIS", {"corner": corner})
        return cls(geometry, row_texture(vertices), row_texture(triangles), batch, {})

    @property
    def count(self) -> int:
        return len(self.geometry.mesh.positions)

    def output(self, key):
        if key not in self.outputs:
            self.outputs[key] = row_image(self.count * MORPHED_VERTEX.texels)
        return self.outputs[key]


class GpuScene:
    """What every viewport of the GPU path shares: the meshes, each location's GPU data, the
    cells in use."""

    name = "GPU"
    description = "GPU: every vertex morphed each frame"

    def __init__(self, cache, static: dict, moving: dict[str, Geometry]):
        self.cache = cache
        self.locations = GpuLocations(cache, cache.resident)
        self.static = {key: GpuMesh.upload(g) for key, g in static.items()}  # one part per static object
        self.moving = {name: GpuMesh.upload(g) for name, g in moving.items()}
        self.generation = 0
        self._cells = weakref.WeakValueDictionary()  # cell -> GpuCell, while a viewport draws it
        self.cells_prepared = 0  # cells made ready to draw (each a cell change's cost)
        self.prefetched = None  # the future of the latest cell's neighbours' data
        # Cells on their way while a viewport waits for them: the future of their packed
        # layers (made in the background), then the GpuCell whose textures are being made.
        self._coming: dict[tuple, Future | GpuCell] = {}
        self._waiters = Waiters()
        self._params = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", MORPH_PARAMS.floats,
                                                                np.zeros(MORPH_PARAMS.floats, np.float32)))

    def path(self) -> "GpuPath":
        return GpuPath(self)

    def add_static(self, key, geometry: Geometry):
        """Add (or replace) a static part: uploaded, and morphed from the next frame on."""
        self.static[key] = GpuMesh.upload(geometry)
        self.generation += 1

    def remove_static(self, key):
        if self.static.pop(key, None) is not None:
            self.generation += 1

    def set_moving(self, name, geometry: Geometry):
        self.moving[name] = GpuMesh.upload(geometry)

    def remove_moving(self, name):
        self.moving.pop(name, None)

    def pending(self) -> bool:
        """Whether a cell a viewport waits for is on its way (a packing that failed raises
        here, in the draw that polls)."""
        for f in self._coming.values():
            if isinstance(f, Future) and f.done():
                f.result()
        return bool(self._coming)

    def cell(self, cell, wait: bool = True, who=None) -> GpuCell | None:
        """The cell's textures. ``wait``: made now if need be; else (the frame of the viewport
        ``who``) its layers are packed in the background and their textures made within each
        frame's textures.Budget, None until all are."""
        key = cell.cell
        ready = self._cells.get(key)
        if ready is not None:
            return ready
        coming = self._coming.get(key)
        if coming is None:
            coming = self._coming[key] = (GpuCell(key, cell_layers(self.cache, self.locations, cell)) if wait else
                                          self.cache.background(cell_layers, self.cache, self.locations, cell))
        if isinstance(coming, Future):
            if not (wait or coming.done()):
                self._waiters.add(key, who)
                return None
            coming = self._coming[key] = GpuCell(key, coming.result())
        if not coming.upload(Budget(wait)):
            self._waiters.add(key, who)
            return None
        del self._coming[key]
        self._waiters.served(key)
        self._cells[key] = coming
        self.cells_prepared += 1
        self.prefetched = self.locations.prefetch(self.cache.neighbours(cell))
        return coming

    def uploading(self) -> bool:
        """Whether a cell's textures can be made now: the next frame goes on with them."""
        return any(not isinstance(c, Future) or c.done() for c in self._coming.values())

    def drop(self, key, who):
        """The viewport ``who`` waits for the cell no more: given up if no other one does."""
        if self._waiters.leave(key, who):
            coming = self._coming.pop(key, None)
            if isinstance(coming, Future):
                coming.cancel()

    def close(self):
        for f in [self.prefetched, *self._coming.values()]:
            if isinstance(f, Future):
                f.cancel()  # the neighbours' data or a cell's packing, if not started yet

    def morph(self, gpu_cell: GpuCell, cell, eye, meshes) -> list[DrawItem]:
        """Dispatch the morph of every (mesh, matrix) for each (layer, image) and return what to draw."""
        cache = self.cache
        values = cell_values(cache.grid.locations()[cell.corners], cell.weights, eye)
        sh = shaders.morph_compute()
        drawn = shaders.reflected_morphed()
        items = []
        for key in gpu_cell.keys:
            layer = key[0]
            data = gpu_cell.data[key]
            params = data.params
            MORPH_PARAMS.set(params, cell=values, agree_angle=agree_angle(cache, cell, layer))
            for gmesh, matrix in meshes:
                MORPH_PARAMS.set(params, vertex_count=gmesh.count)
                self._params.update(gpu.types.Buffer("FLOAT", MORPH_PARAMS.floats, params))
                output = gmesh.output(key)
                sh.bind()
                sh.uniform_block("P", self._params)
                sh.uniform_float("model", as_matrix(matrix))
                sh.uniform_sampler("maps", data.maps)
                sh.uniform_sampler("seeds", data.seeds)
                sh.uniform_sampler("vertices", gmesh.vertices)
                sh.image("morphed", output)
                gpu.compute.dispatch(sh, -(-gmesh.count // shaders.LOCAL_SIZE), 1, 1)
                bind = partial(_bind_morphed, gmesh.triangles, output)
                for g, sl in gmesh.geometry.group_slices():
                    items.append(DrawItem(gmesh.batch, layer, gmesh.geometry.surfaces[g], drawn, bind,
                                          (3 * sl.start, 3 * (sl.stop - sl.start))))
        return items


class GpuPath:
    """One viewport's GPU path."""

    def __init__(self, scene: GpuScene):
        self.scene = scene
        self._cell: GpuCell | None = None
        self._wanted = None  # the cell the eye is in while it is not ready (the drawn one stands in)

    def update(self, eye, objects, wait: bool = True) -> list[DrawItem]:
        """What to draw for ``eye``; ``objects`` maps names to objects (moving ones' matrices).
        ``wait``: make the eye's cell now if its data are not at hand (an offscreen render);
        else (the viewport) keep drawing the cell drawn before (nothing, at first) until they are."""
        scene = self.scene
        eye = np.asarray(eye, np.float64)
        cell = scene.cache.locate(eye)
        want = cell.cell if self._cell is None or self._cell.key != cell.cell else None
        if self._wanted not in (None, want):
            scene.drop(self._wanted, self)  # the eye moved on before that cell was ready
        self._wanted = None
        if want is not None:
            ready = scene.cell(cell, wait, self)
            if ready is not None:
                self._cell = ready
            else:
                self._wanted = want
                if self._cell is None:
                    return []
        meshes = [(gmesh, np.eye(4)) for gmesh in scene.static.values()]
        for name, gmesh in scene.moving.items():
            ob = objects.get(name)
            if ob is not None:
                meshes.append((gmesh, np.array(ob.matrix_world)))
        drawn = self._cell
        where = cell if drawn.key == cell.cell else scene.cache.grid.locate_in(drawn.key, eye)
        return scene.morph(drawn, where, eye, meshes)

    def close(self):
        """The viewport is closed: it waits for no cell."""
        if self._wanted is not None:
            self.scene.drop(self._wanted, self)
            self._wanted = None

    def settled(self, eye) -> bool:
        """Whether this viewport draws the cell of ``eye`` (as a render waiting for it would)."""
        return self._cell is not None and self._cell.key == self.scene.cache.locate(eye).cell

    def draws(self, key) -> bool:
        return key in self.scene.static
