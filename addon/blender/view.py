"""The reflections of one scene, ready to draw from any eye: the bridge from Blender objects
through the engine to the gpu passes, shared by the viewport overlay and the offscreen render."""

from __future__ import annotations

from collections import OrderedDict

import gpu
import numpy as np

from ..core import charts
from ..core.mesh import vertex_normals
from ..core.subdivision import ReflectedMesh, map_views, subdivide
from . import scene as scn
from .gpu import envmap, shaders
from .gpu.context import ensure_gpu
from .gpu.cpu_path import CpuScene
from .gpu.draw_items import Geometry, Surface
from .gpu.gpu_path import GpuScene
from .gpu.renderer import ReflectionRenderer

# The draw paths by the names the panel offers (props.path_mode).
PATHS = {"CPU": CpuScene, "GPU": GpuScene}


def surface_of(material: scn.Material) -> Surface:
    image = None
    if material.image is not None:
        try:
            image = gpu.texture.from_image(material.image)
        except (RuntimeError, ValueError):
            image = None  # an image Blender cannot load: fall back to the flat colour
    return Surface(tuple(material.colour), image)


def world_colour(scene) -> tuple:
    w = scene.world
    return (*tuple(w.color)[:3], 1.0) if w is not None else (0.05, 0.05, 0.05, 1.0)


# Refinement stops at this share of the scene box diagonal: footprints vanish at caustics.
MIN_EDGE_SHARE = 5e-4
# Refinement projects every new vertex at each probe in every layer: with more layers than this
# (a mirror cut into many charts) the probes are the grid's middle and two opposite corners,
# not the middle and all eight.
MANY_LAYERS = 8


def refined(cache, mesh: ReflectedMesh) -> ReflectedMesh:
    """Split triangles until every edge spans a few rays where a mirror shows it, judged from
    the sampling grid's middle and its corners (what any eye in the volume may see)."""
    if len(mesh.triangles) == 0:
        return mesh
    g = cache.grid
    n = np.asarray(g.shape) - 1
    layers = cache.layers
    corners = [(0, 0, 0), (1, 1, 1)] if len(layers) > MANY_LAYERS else list(np.ndindex(2, 2, 2))
    probes = sorted({int(g.index(n // 2))} | {int(g.index(n * np.array(c))) for c in corners})

    def views(points, attributes):
        owner = np.rint(attributes["owner"][:, 0]).astype(np.int64)  # a mirror's own points are no reflection of it
        return map_views(cache.project_at(points, probes, owner), layers, len(points))

    diagonal = float(np.linalg.norm(cache.box[1] - cache.box[0]))
    return subdivide(mesh, views, max_edge=diagonal / 48, min_edge=diagonal * MIN_EDGE_SHARE)


def _merged(a: ReflectedMesh, b: ReflectedMesh, label_offset: int) -> ReflectedMesh:
    return ReflectedMesh(np.concatenate([a.positions, b.positions]), np.concatenate([a.triangles, b.triangles + len(a.positions)]),
                         {k: np.concatenate([a.attributes[k], b.attributes[k]]) for k in a.attributes},
                         np.concatenate([a.labels, b.labels + label_offset]))


def _portals(pieces) -> ReflectedMesh:
    """The charts' own triangles as reflected geometry, labelled by chart."""
    positions, normals, triangles, labels, n = [], [], [], [], 0
    for k, c in enumerate(pieces):
        m = c.core
        positions.append(m.vertices)
        normals.append(vertex_normals(len(m.vertices), m.triangles, m.corner_normals))
        triangles.append(m.triangles.astype(np.int64) + n)
        labels.append(np.full(len(m.triangles), k))
        n += len(m.vertices)
    if not pieces:
        return ReflectedMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), {"normal": np.zeros((0, 3)), "uv": np.zeros((0, 2))},
                             np.zeros(0, np.int64))
    positions = np.concatenate(positions)
    return ReflectedMesh(positions, np.concatenate(triangles), {"normal": np.concatenate(normals),
                         "uv": np.zeros((len(positions), 2))}, np.concatenate(labels))


def gpu_path_available() -> bool:
    """Whether the GPU path's shaders compile here (else the CPU path is used)."""
    try:
        shaders.morph_compute()
        shaders.reflected_morphed()
        return True
    except Exception as e:  # any compile or capability failure means: use the CPU path
        print(f"Reflection Morphing: GPU morphing unavailable ({e}); using the CPU path")
        return False


class ReflectionView:
    """The reflections of one scene for any number of viewports. ``path``: "GPU" projects every
    vertex in a compute shader each frame; "CPU" projects static geometry once per cell
    (blended in the vertex shader) and moving objects each frame in numpy; "AUTO" is the GPU
    where it works. Each viewport (a key: a region's pointer) has its own draw path, so that
    viewports in different cells keep their own cells."""

    def __init__(self, context, cache, depsgraph=None, path: str = "AUTO"):
        ensure_gpu()
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        self.cache = cache
        self.renderer = ReflectionRenderer()
        self.background = world_colour(context.scene)
        self.mirrors, self._reflector_data = [], []
        reflectors = scn.reflector_objects(context)
        for ob in reflectors:
            d = scn.mesh_data(ob, depsgraph)
            tint = scn.material_of(ob, 0).colour if len(ob.material_slots) else (1.0, 1.0, 1.0, 1.0)
            self.mirrors.append((ReflectionRenderer.reflector_batch(d.positions, d.triangles, "mirror"), tint))
            self._reflector_data.append((d, tint))
        # The engine's reflectors are the mirrors' charts, cut as the build cut them (charts.py).
        pieces = charts.split(scn.reflector_meshes(context, depsgraph, reflectors)) if reflectors else []
        self.reflectors = [(k, ReflectionRenderer.reflector_batch(c.core.vertices, c.core.triangles, "id"))
                           for k, c in enumerate(pieces)]
        diffuse = scn.diffuse_objects(context)
        mesh, groups = scn.diffuse_geometry([ob for ob in diffuse if not ob.reflmorph.dynamic], depsgraph)
        surfaces = [surface_of(g.material) for g in groups]
        # The reflectors themselves, as seen in reflections: portals onto the next bounce, chart by chart.
        mesh = _merged(mesh, _portals(pieces), len(surfaces))
        surfaces += [Surface(portal=int(k)) for k in charts.portal_ids(pieces)]
        mesh.attributes["owner"] = Geometry(mesh, surfaces).vertex_owner()[:, None].astype(np.float64)
        self.static_geometry = Geometry(refined(cache, mesh), surfaces)
        self.levels = cache.settings.bounces
        self.moving_geometry = {ob.name: self._moving(ob, depsgraph) for ob in diffuse if ob.reflmorph.dynamic}
        self.path = "GPU" if path in ("AUTO", "GPU") and gpu_path_available() else "CPU"
        self._new_scene()

    def _new_scene(self):
        self.scene = PATHS[self.path](self.cache, self.static_geometry, self.moving_geometry)
        self._viewports: OrderedDict = OrderedDict()  # viewport key -> its draw path

    def viewport(self, key=None):
        """The draw path of viewport ``key`` (None: the one of the offscreen render)."""
        path = self._viewports.get(key)
        if path is None:
            path = self._viewports[key] = self.scene.path()
        return path

    def retain(self, keys):
        """Forget the viewports not among ``keys`` (closed regions)."""
        for key in [k for k in self._viewports if k not in keys]:
            del self._viewports[key]

    def close(self):
        self.scene.close()
        self._viewports.clear()

    def envmap_mirrors(self) -> list:
        """(batch, tint) of each reflector with its shading normals, for the environment map."""
        return [(envmap.mirror_batch(d.positions[d.triangles].reshape(-1, 3), d.corner_normals.reshape(-1, 3)), tint)
                for d, tint in self._reflector_data]

    @property
    def description(self) -> str:
        return self.scene.description

    def _moving(self, ob, depsgraph) -> Geometry:
        """Refined in world space where the object is now, kept in object space to follow it."""
        mesh, groups = scn.diffuse_geometry([ob], depsgraph)
        mesh.attributes["owner"] = np.full((len(mesh.positions), 1), -1.0)
        fine = refined(self.cache, mesh)
        M = np.array(ob.matrix_world)
        inv = np.linalg.inv(M)
        local = ReflectedMesh(fine.positions @ inv[:3, :3].T + inv[:3, 3], fine.triangles,
                              {**fine.attributes, "normal": fine.attributes["normal"] @ M[:3, :3]}, fine.labels)
        return Geometry(local, [surface_of(g.material) for g in groups])

    def refresh_moving(self, context, names, depsgraph=None):
        """Rebuild moving objects whose geometry changed (a deformation, not just a move)."""
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        for name in names:
            ob = context.scene.objects.get(name)
            if ob is not None and name in self.moving_geometry:
                self.moving_geometry[name] = self._moving(ob, depsgraph)
        self.close()
        self._new_scene()

    def items(self, eye, objects, viewport=None) -> list:
        """Draw items for ``eye`` in ``viewport``; ``objects`` maps names to objects (for
        moving ones' matrices)."""
        return self.viewport(viewport).update(eye, objects)

    def draw(self, view_proj, size, eye, objects, mode=0, passthrough=False, viewport=None):
        """Passes 1-3 into the bound framebuffer; returns the reflection target (for reading)."""
        target = self.renderer.reflections(view_proj, size, self.reflectors, self.items(eye, objects, viewport),
                                           self.background if mode == 0 else (0, 0, 0, 0), mode, self.levels)
        self.renderer.composite(view_proj, self.mirrors, target, passthrough)
        return target
