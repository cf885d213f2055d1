"""The reflections of one scene, ready to draw from any eye: the bridge from Blender objects
through the engine to the gpu passes, shared by the viewport overlay and the offscreen render."""

from __future__ import annotations

import os
import time
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import gpu
import numpy as np

from ..core import charts
from ..core.mesh import vertex_normals
from ..core.refinement import BOUNDED_POINTS, Refined, Refinements
from ..core.subdivision import ReflectedMesh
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


def _portals(pieces, seen) -> ReflectedMesh:
    """The own triangles of the charts ``seen`` in reflections as reflected geometry, labelled by
    chart: no ray of the cache meets the others."""
    positions, normals, triangles, labels, n = [], [], [], [], 0
    for k in seen:
        m = pieces[k].core
        positions.append(m.vertices)
        normals.append(vertex_normals(len(m.vertices), m.triangles, m.corner_normals))
        triangles.append(m.triangles.astype(np.int64) + n)
        labels.append(np.full(len(m.triangles), k))
        n += len(m.vertices)
    if not seen:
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


# A static object edited (moved, reshaped) is drawn as a moving one until it has had no edit
# for this long (a drag in progress), then refined and drawn as static again.
SETTLE_SECONDS = 0.5
PORTALS = None  # the static part of the reflectors' own triangles (object parts are named)


@dataclass
class _Edited:
    """A static object drawn as moving while it is edited."""

    last: float  # time.monotonic() of its latest edit
    refining: Future | None = None  # its static part being made, once it has settled


class ReflectionView:
    """The reflections of one scene for any number of viewports. ``path``: "GPU" projects every
    vertex in a compute shader each frame; "CPU" projects static geometry once per cell
    (blended in the vertex shader) and moving objects each frame in numpy; "AUTO" is the GPU
    where it works. Each viewport (a key: a region's pointer) has its own draw path, so that
    viewports in different cells keep their own cells.

    Each static object is a part of its own: culled and refined once per cache and kept beside
    it (core.refinement), nearest the mirrors first, in parallel. ``wait``: have every part
    ready before returning (an offscreen render); else (the viewport) the parts not kept yet are
    made in the background and drawn as they come (poll()). Editing a static object re-does
    that object only (edit(), sync())."""

    def __init__(self, context, cache, depsgraph=None, path: str = "AUTO", wait: bool = True):
        ensure_gpu()
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        self.cache = cache
        self.refinements = Refinements(cache)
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
        self.levels = cache.settings.bounces
        self._pool = ThreadPoolExecutor(max_workers=(os.cpu_count() or 1) + 1, thread_name_prefix="reflmorph-refine")
        try:
            self._prepare(context, depsgraph, pieces, path, wait)
        except BaseException:  # a failed start (a damaged cache file) leaves no refinement running
            self._pool.shutdown(wait=True, cancel_futures=True)
            raise

    def _prepare(self, context, depsgraph, pieces, path: str, wait: bool):
        """__init__'s geometry: portals and objects refined on the pool, the draw path made."""
        # The reflectors themselves, as seen in reflections (a mirror in a mirror, or in itself where
        # it is concave): portals onto the next bounce, chart by chart, black on the last bounce
        # (the ray would need one more). Drawn as they are from the start, and refined on the pool
        # first, like an object.
        portals = Geometry(_portals(pieces, self.cache.portals),
                           [Surface(portal=int(k)) for k in charts.portal_ids(pieces)])
        any_portal = len(portals.mesh.triangles) > 0
        self.static: dict = {PORTALS: portals} if any_portal else {}  # part key -> Geometry drawn as static
        self.refined: dict[str, Refined] = {}  # static object -> what its refinement did
        self._matrices: dict[str, np.ndarray] = {}  # static object -> its matrix_world when refined
        self._refining: dict = {PORTALS: self._pool.submit(self._refine_portals, portals)} if any_portal else {}
        self._edited: dict[str, _Edited] = {}
        diffuse = scn.diffuse_objects(context)
        statics = [ob for ob in diffuse if not ob.reflmorph.dynamic]
        # The cache's grids (made by the build, or else here), read beside the meshes' reading.
        self._grids = self._pool.submit(self.refinements.prepare, any(
            len(getattr(ob.data, "vertices", ())) > BOUNDED_POINTS for ob in statics)) if statics else None
        self.moving_geometry = {ob.name: self._moving(ob, depsgraph, kept=True) for ob in diffuse
                                if ob.reflmorph.dynamic}
        for ob in _nearest_first(statics, depsgraph, self.cache.reflector_box):
            self._refining[ob.name] = self._refine(ob, depsgraph)
        if wait:
            for name, future in self._refining.items():
                self._adopt(name, future.result())
            self._refining.clear()
        self.path = "GPU" if path in ("AUTO", "GPU") and gpu_path_available() else "CPU"
        self.scene = PATHS[self.path](self.cache, self.static, self.moving_geometry)
        self._viewports: OrderedDict = OrderedDict()  # viewport key -> its draw path

    def _refine(self, ob, depsgraph) -> Future:
        """Refine a static object on the pool: its triangles read here (bpy), the rest there."""
        raw = scn.read_mesh(ob, depsgraph)
        surfaces = [surface_of(g.material) for g in scn.diffuse_groups(ob, raw)]

        def work():
            # Kept refinements are found by the mesh as read: a warm start prepares no triangles.
            done = self.refinements.get(lambda: scn.diffuse_mesh([raw]), len(surfaces), source=raw.fingerprint())
            return done, Geometry(done.mesh, surfaces), raw.matrix

        return self._pool.submit(work)

    def _refine_portals(self, portals: Geometry):
        done = self.refinements.get(portals.mesh, len(portals.surfaces), portals.vertex_owner())
        return done, Geometry(done.mesh, portals.surfaces), None

    def _adopt(self, name, result):
        done, geometry, matrix = result
        self.static[name] = geometry
        if name is not PORTALS:  # the reflectors are no object: never edited, not in the culled share
            self.refined[name], self._matrices[name] = done, matrix
        return geometry

    def viewport(self, key=None):
        """The draw path of viewport ``key`` (None: the one of the offscreen render)."""
        path = self._viewports.get(key)
        if path is None:
            path = self._viewports[key] = self.scene.path()
        return path

    def retain(self, keys):
        """Forget the viewports not among ``keys`` (closed regions)."""
        for key in [k for k in self._viewports if k not in keys]:
            self._viewports.pop(key).close()

    def close(self):
        for path in self._viewports.values():
            path.close()
        self._viewports.clear()
        self.scene.close()
        for future in [*self._refining.values(), self._grids]:
            if future is not None:
                future.cancel()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def envmap_mirrors(self) -> list:
        """(batch, tint) of each reflector with its shading normals, for the environment map."""
        return [(envmap.mirror_batch(d.positions[d.triangles].reshape(-1, 3), d.corner_normals.reshape(-1, 3)), tint)
                for d, tint in self._reflector_data]

    @property
    def description(self) -> str:
        culled = f"; {self.culled_share:.0%} of static triangles culled (no mirror shows them)" if self.refined else ""
        n = len(self._refining)
        waiting = f"; refining {n} static part{'s' if n > 1 else ''}" if n else ""
        return self.scene.description + culled + waiting

    @property
    def culled_share(self) -> float:
        """The share of the static objects' triangles no mirror shows to any eye in the volume."""
        total = sum(r.triangles for r in self.refined.values())
        return sum(r.culled for r in self.refined.values()) / total if total else 0.0

    @property
    def static_triangles(self) -> int:
        return sum(len(g.mesh.triangles) for g in self.static.values())

    @property
    def static_vertices(self) -> int:
        return sum(len(g.mesh.positions) for g in self.static.values())

    def _moving(self, ob, depsgraph, refined: bool = True, kept: bool = False) -> Geometry:
        """Refined in world space where the object is now (``refined``: else as it is; ``kept``:
        reusing a refinement kept from a start with the object there, and keeping it), held in
        object space to follow it."""
        raw = scn.read_mesh(ob, depsgraph)
        groups = scn.diffuse_groups(ob, raw)
        if kept:
            fine = self.refinements.get(lambda: scn.diffuse_mesh([raw]), len(groups), source=raw.fingerprint(),
                                        cull=False).mesh
        else:
            mesh = scn.diffuse_mesh([raw])
            fine = self.refinements.refine(mesh) if refined else mesh
        return _in_object_space(Geometry(fine, [surface_of(g.material) for g in groups]), raw.matrix)

    def refresh_moving(self, context, names, depsgraph=None):
        """Rebuild moving objects whose geometry changed (a deformation, not just a move)."""
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        for name in names:
            ob = context.scene.objects.get(name)
            if ob is not None and name in self.moving_geometry:
                self.moving_geometry[name] = self._moving(ob, depsgraph)
                self.scene.set_moving(name, self.moving_geometry[name])

    # -- edits of static objects ------------------------------------------------------------

    def edit(self, context, names, depsgraph=None, now: float | None = None):
        """Static objects ``names`` were moved or reshaped: each is drawn as a moving object
        from now on (its static part dropped; its triangles as they are now when reshaped,
        else its refined ones, following its matrix) until it settles (poll())."""
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        now = time.monotonic() if now is None else now
        for name, reshaped in names.items():
            ob = context.scene.objects.get(name)
            if ob is None:
                continue
            # Its static part goes, whether the first one or one made as it settled last time.
            part = self.static.pop(name, None)
            self.scene.remove_static(name)
            future = self._refining.pop(name, None)
            if future is not None:
                future.cancel()
            edited = self._edited.get(name)
            if edited is None:
                if part is not None and not reshaped:
                    geometry = _in_object_space(part, self._matrices[name])
                else:
                    geometry = self._moving(ob, depsgraph, refined=False)
                edited = self._edited[name] = _Edited(now)
                self.scene.set_moving(name, geometry)
            elif reshaped:
                self.scene.set_moving(name, self._moving(ob, depsgraph, refined=False))
            edited.last = now
            if edited.refining is not None:  # edited again while settling: settle later
                edited.refining.cancel()
                edited.refining = None

    def sync(self, context, depsgraph=None):
        """Static objects added, deleted, hidden or made moving since: only they change."""
        depsgraph = depsgraph or context.evaluated_depsgraph_get()
        diffuse = {ob.name: ob for ob in scn.diffuse_objects(context)}
        static = {n for n, ob in diffuse.items() if not ob.reflmorph.dynamic}
        known = (set(self.static) | set(self._refining) | set(self._edited)) - {PORTALS}
        for name in known - static:
            self.static.pop(name, None)
            self.refined.pop(name, None)
            self.scene.remove_static(name)
            for future in (self._refining.pop(name, None), getattr(self._edited.pop(name, None), "refining", None)):
                if future is not None:
                    future.cancel()
            self.scene.remove_moving(name)
        for name in sorted(static - known):
            self._refining[name] = self._refine(diffuse[name], depsgraph)
        moving = {n for n, ob in diffuse.items() if ob.reflmorph.dynamic}
        for name in set(self.moving_geometry) - moving:
            del self.moving_geometry[name]
            self.scene.remove_moving(name)
        for name in moving - set(self.moving_geometry):
            self.moving_geometry[name] = self._moving(diffuse[name], depsgraph)
            self.scene.set_moving(name, self.moving_geometry[name])

    def poll(self, context, now: float | None = None) -> bool:
        """Draw what became ready: static objects refined in the background, edited ones that
        settled (refined again, then drawn as static once every viewport draws them so).
        Returns whether work remains (call again after a while, redrawing)."""
        now = time.monotonic() if now is None else now
        for name, future in list(self._refining.items()):
            if future.done():
                del self._refining[name]
                self.scene.add_static(name, self._adopt(name, future.result()))
        for name, edited in list(self._edited.items()):
            ob = context.scene.objects.get(name)
            if edited.refining is None and now - edited.last >= SETTLE_SECONDS and ob is not None:
                edited.refining = self._refine(ob, context.evaluated_depsgraph_get())
            elif edited.refining is not None and edited.refining.done():
                if name not in self.static:
                    self.scene.add_static(name, self._adopt(name, edited.refining.result()))
                if all(v.draws(name) for v in self._viewports.values()):
                    del self._edited[name]
                    self.scene.remove_moving(name)
        return bool(self._refining or self._edited or self.scene.pending())

    def uploading(self) -> bool:
        """Whether a cell's uploads are under way (made a budget's worth a frame: redraw soon)."""
        return self.scene.uploading()

    def items(self, eye, objects, viewport=None, wait: bool = True) -> list:
        """Draw items for ``eye`` in ``viewport``; ``objects`` maps names to objects (for
        moving ones' matrices). ``wait``: see CpuPath.update."""
        return self.viewport(viewport).update(eye, objects, wait)

    def draw(self, view_proj, size, eye, objects, mode=0, passthrough=False, viewport=None, wait: bool = True):
        """Passes 1-3 into the bound framebuffer; returns the reflection target (for reading)."""
        target = self.renderer.reflections(view_proj, size, self.reflectors, self.items(eye, objects, viewport, wait),
                                           self.background if mode == 0 else (0, 0, 0, 0), mode, self.levels)
        self.renderer.composite(view_proj, self.mirrors, target, passthrough)
        return target


def _in_object_space(g: Geometry, matrix_world: np.ndarray) -> Geometry:
    """World-space geometry in the object space of ``matrix_world`` (to follow the object)."""
    M = np.asarray(matrix_world, np.float64)
    inv = np.linalg.inv(M)
    m = g.mesh
    local = ReflectedMesh(m.positions @ inv[:3, :3].T + inv[:3, 3], m.triangles,
                          {**m.attributes, "normal": m.attributes["normal"] @ M[:3, :3]}, m.labels)
    return Geometry(local, g.surfaces)


def _nearest_first(obs, depsgraph, reflector_box) -> list:
    """Objects by the distance of their bounding boxes' centres to the reflectors' box."""
    lo, hi = reflector_box
    centres = [b.mean(axis=0) for b in scn.bounds(obs, depsgraph)]
    return [ob for _, ob in sorted(zip((float(np.linalg.norm(c - np.clip(c, lo, hi))) for c in centres), obs),
                                   key=lambda x: x[0])]
