"""The GPU path: every reflected vertex, static or moving, projected and blended in a compute
shader each frame (glsl/morph_compute.glsl: projection.newton + morph.combine), then drawn by
triangle (glsl/morphed_vertex.glsl).

Per frame the CPU only fills a uniform buffer per layer and mesh (gpu_layout.MORPH_PARAMS: the
eye, the cell's corners and weights) and the object matrices; textures change when an eye
enters another cell (the corners' ray maps and seed grids: GpuCell) or when a mesh deforms (its
vertices: GpuMesh). Rigid motion is the model matrix. GpuScene holds what every viewport shares,
GpuPath is one viewport's (the cell its eye is in). A viewport entering a cell whose corners'
data are not at hand (a jump: ~3 s of reading and packing on the main thread) keeps drawing
the cell it was in, weighted at its nearest point to the eye, while the background makes them.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from functools import partial

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core import projection
from ...core.gpu_data import SEED_GRID, GpuLocations, agree_angle, blank_segments, camera_values, cell_values
from ...core.gpu_layout import MESH_TRIANGLE, MESH_VERTEX, MORPH_PARAMS, MORPHED_VERTEX, SEED_CELL
from ...core.grid import CELL_CORNERS
from . import shaders
from .draw_items import DrawItem, Geometry, as_matrix
from .textures import array_texture, row_image, row_texture, volume_texture


def _bind_morphed(triangles, morphed, sh):
    sh.uniform_sampler("triangles", triangles)
    sh.uniform_sampler("morphed", morphed)


@dataclass
class GpuLayerData:
    maps: object  # 2D array texture: per corner, the ray maps of the layer's path (RaySegment texels)
    seeds: object  # 3D texture: per corner, the coarse and fine seed grids (SeedCell records)
    params: np.ndarray  # MORPH_PARAMS packed with what stays in the cell (the frame sets the rest)


class GpuCell:
    """The textures of one cell's 8 corners, per (layer, image), and its uniforms but the frame's."""

    def __init__(self, cache, locations: GpuLocations, cell):
        self.key = cell.cell
        box_lo, box_hi = cache.box
        fine_lo, fine_hi = locations.fine
        corners = cell.corners.tolist()
        per_location = {i: locations.at(i) for i in dict.fromkeys(corners)}
        self.keys = sorted({k for d in per_location.values() for k in d}, key=lambda k: (len(k[0]), k))
        empty_maps = blank_segments(cache.sizes["W"])  # a chart-cut mirror's maps are smaller than the setting
        empty_seeds = np.zeros((2,) + (SEED_GRID,) * 3 + (SEED_CELL.texels, 4), np.float32)
        self.data: dict[tuple, GpuLayerData] = {}
        for key in self.keys:
            layer, image = key
            path = [(layer[:k], 0) for k in range(1, len(layer) + 1)]  # first bounce first (every image's maps)
            maps = [per_location[i][k].segments if k in per_location[i] else empty_maps for i in corners for k in path]
            seeds = [per_location[i][key].seeds if key in per_location[i] else empty_seeds for i in corners]
            # Seeds of all corners stacked along z (coarse grids, then fine ones); each cell's
            # texels side by side along x.
            s = np.stack(seeds, axis=1)  # (2, 8, G, G, G, texels, 4) as [grid, corner, z, y, x, k]
            s = s.reshape(2 * CELL_CORNERS * SEED_GRID, SEED_GRID, SEED_GRID * SEED_CELL.texels, 4)
            params = MORPH_PARAMS.pack(
                cell=cell_values(np.zeros((CELL_CORNERS, 3)), cell.weights, np.zeros(3)),
                camera=camera_values([cache.location(i).rays.cameras[layer[0]] for i in corners]),
                has_layer=np.array([float(key in per_location[i]) for i in corners]),
                has_map=np.array([float(path[-1] in per_location[i]) for i in corners]), box_lo=box_lo, box_hi=box_hi,
                fine_lo=fine_lo, fine_hi=fine_hi, vertex_count=0, bounces=len(layer),
                trivial_distance=projection.trivial_distance(box_lo, box_hi), agree_angle=0.0, image=image)
            self.data[key] = GpuLayerData(array_texture(np.concatenate(maps)), volume_texture(s), params)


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
        self._preparing: dict = {}  # cell -> the future of its corners' data, made in the background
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
        """Whether a cell a viewport waits for is being prepared in the background (a
        preparation that failed raises here, in the draw that polls)."""
        for f in [f for f in self._preparing.values() if f.done()]:
            f.result()
        self._preparing = {k: f for k, f in self._preparing.items() if not f.done()}
        return bool(self._preparing)

    def ready(self, cell) -> bool:
        """Whether the cell can be drawn without waiting: in use, or its corners' data (and
        their location files, which GpuCell reads too) at hand."""
        return cell.cell in self._cells or (self.locations.has(cell.corners) and self.cache.has(cell.corners))

    def prepare(self, cell):
        """Make the cell's corners' data in the background (once per cell)."""
        if cell.cell not in self._preparing:
            self._preparing[cell.cell] = self.locations.prefetch(dict.fromkeys(cell.corners.tolist()))

    def cell(self, cell) -> GpuCell:
        ready = self._cells.get(cell.cell)
        if ready is None:
            ready = GpuCell(self.cache, self.locations, cell)
            self._cells[cell.cell] = ready
            self.cells_prepared += 1
            self.prefetched = self.locations.prefetch(self.cache.neighbours(cell))
        return ready

    def close(self):
        for f in [self.prefetched, *self._preparing.values()]:
            if f is not None:
                f.cancel()  # the neighbours' or a cell's data, if not started yet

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

    def update(self, eye, objects, wait: bool = True) -> list[DrawItem]:
        """What to draw for ``eye``; ``objects`` maps names to objects (moving ones' matrices).
        ``wait``: make the eye's cell now if its data are not at hand (an offscreen render);
        else (the viewport) keep drawing the cell drawn before (nothing, at first) until they are."""
        scene = self.scene
        eye = np.asarray(eye, np.float64)
        cell = scene.cache.locate(eye)
        if self._cell is None or self._cell.key != cell.cell:
            if wait or scene.ready(cell):
                self._cell = scene.cell(cell)
            else:
                scene.prepare(cell)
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

    def draws(self, key) -> bool:
        return key in self.scene.static
