"""Blender scene -> engine inputs: reflector meshes, the sampling grid, settings, the cache path,
and the diffuse geometry the mirrors reflect. Reads only; never changes the scene."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core import BuildSettings, Grid, InputError, Mesh, ReflMorphError, StaleCacheError, load_cache, scene_box
from ..core.derived import key_of
from ..core.mesh import with_area
from ..core.subdivision import ReflectedMesh

# Objects with a surface: meshes, and what Blender converts to one (evaluated, ``to_mesh``).
GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT"}
DEFAULT_COLOUR = (0.8, 0.8, 0.8, 1.0)


def is_reflector(ob) -> bool:
    return ob.type in GEOMETRY_TYPES and ob.reflmorph.reflector


def reflector_objects(context) -> list:
    return sorted((ob for ob in context.view_layer.objects if is_reflector(ob) and ob.visible_get()),
                  key=lambda ob: ob.name)


def diffuse_objects(context) -> list:
    return sorted((ob for ob in context.view_layer.objects
                   if ob.type in GEOMETRY_TYPES and not is_reflector(ob) and ob.visible_get()), key=lambda ob: ob.name)


def why_not_reflector(ob) -> str:
    """Why an object cannot be a reflector ("" if it can)."""
    if ob.type not in GEOMETRY_TYPES:
        kind = ob.type.lower().replace("_", " ")
        return (f"'{ob.name}' is {'an' if kind[0] in 'aeiou' else 'a'} {kind}, which has no surface to reflect: only "
                "meshes, curves, surfaces, metaballs and text can be reflectors")
    if not ob.visible_get():
        return f"reflector '{ob.name}' is hidden: show it (or untick Reflector)"
    return ""


@dataclass
class MeshData:
    """An evaluated mesh's triangles, in world space (or object space, ``world=False``)."""

    positions: np.ndarray  # (V, 3) float64
    triangles: np.ndarray  # (T, 3) vertex indices
    corners: np.ndarray  # (T, 3) loop indices
    corner_normals: np.ndarray  # (T, 3, 3)
    uvs: np.ndarray | None  # (T, 3, 2) per corner, or None
    material: np.ndarray  # (T,) material slot


@dataclass
class RawMesh:
    """An evaluated object's mesh as Blender hands it over (float32, normals and UVs per loop,
    object space), before any processing: reading it is the only part that needs bpy, and its
    fingerprint names a kept refinement without the processing (refinement.Refinements.get)."""

    positions: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) int32 vertex indices
    corners: np.ndarray  # (T, 3) int32 loop indices
    loop_normals: np.ndarray  # (L, 3) float32
    loop_uvs: np.ndarray | None  # (L, 2) float32, or None
    material: np.ndarray  # (T,) int32 material slot
    matrix: np.ndarray  # (4, 4) the object's matrix_world

    def fingerprint(self) -> str:
        """A digest of everything the object's MeshData and diffuse mesh are made from (its
        label names their processing: change it when data() or diffuse_mesh() changes its answer)."""
        uv = np.zeros(0, np.float32) if self.loop_uvs is None else self.loop_uvs
        return key_of("raw mesh", 2, self.positions, self.triangles, self.corners, self.loop_normals, uv,
                      self.material, np.asarray(self.matrix, np.float64))

    def placed(self, world: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(positions, loop normals) as float64, in world space (``world``) or the object's."""
        p, n = self.positions.astype(np.float64), self.loop_normals.astype(np.float64)
        if world:
            m = self.matrix
            p = p @ m[:3, :3].T + m[:3, 3]
            n = n @ np.linalg.inv(m[:3, :3])  # normals transform by the inverse transpose
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        return p, n

    def data(self, world: bool = True) -> MeshData:
        """The triangles with per-corner normals and UVs, in world space (``world``) or the object's."""
        p, n = self.placed(world)
        uvs = None if self.loop_uvs is None else self.loop_uvs[self.corners]
        return MeshData(p, self.triangles, self.corners, n[self.corners], uvs, self.material)


def read_mesh(ob, depsgraph) -> RawMesh:
    """The evaluated object's triangles (curves, surfaces, metaballs and text converted)."""
    ev = ob.evaluated_get(depsgraph)
    me = ev.to_mesh()
    matrix = np.array(ob.matrix_world)
    try:
        if me is None or len(me.vertices) == 0:  # nothing to convert, or an empty mesh (no "position")
            return RawMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((0, 3), np.int32),
                           np.zeros((0, 3), np.float32), None, np.zeros(0, np.int32), matrix)
        me.calc_loop_triangles()
        n_t, n_v, n_l = len(me.loop_triangles), len(me.vertices), len(me.loops)
        pos = np.empty(n_v * 3, np.float32)
        me.attributes["position"].data.foreach_get("vector", pos)
        tri = np.empty(n_t * 3, np.int32)
        me.loop_triangles.foreach_get("vertices", tri)
        loops = np.empty(n_t * 3, np.int32)
        me.loop_triangles.foreach_get("loops", loops)
        cn = np.empty(n_l * 3, np.float32)
        me.corner_normals.foreach_get("vector", cn)
        mat = np.empty(n_t, np.int32)
        me.loop_triangles.foreach_get("material_index", mat)
        uv = None
        if me.uv_layers.active is not None:
            uv = np.empty(n_l * 2, np.float32)
            me.uv_layers.active.data.foreach_get("uv", uv)
            uv = uv.reshape(-1, 2)
    finally:
        ev.to_mesh_clear()
    return RawMesh(pos.reshape(-1, 3), tri.reshape(-1, 3), loops.reshape(-1, 3), cn.reshape(-1, 3), uv, mat, matrix)


def mesh_data(ob, depsgraph, world: bool = True) -> MeshData:
    """The evaluated object's triangles, processed (RawMesh.data)."""
    return read_mesh(ob, depsgraph).data(world)


def reflector_meshes(context, depsgraph=None, objects=None) -> list[Mesh]:
    """The reflectors' meshes: of the tagged objects, or of ``objects``; says which object is
    the problem when there is none to use."""
    depsgraph = depsgraph or context.evaluated_depsgraph_get()
    if objects is None:
        objects = reflector_objects(context)
        # A camera or light tagged (by a script) is an error; a hidden mirror when no other is left.
        for ob in sorted(context.view_layer.objects, key=lambda ob: (ob.type in GEOMETRY_TYPES, ob.name)):
            if ob.reflmorph.reflector and why_not_reflector(ob) and (ob.type not in GEOMETRY_TYPES or not objects):
                raise InputError(why_not_reflector(ob))
    out = []
    for ob in objects:
        d = mesh_data(ob, depsgraph)
        keep = np.ones(len(d.triangles), bool)
        if ob.type != "MESH":  # Blender's conversion of text and curves leaves slivers the user cannot edit away
            keep = with_area(d.positions, d.triangles)
        if not keep.any():
            hint = "" if ob.type == "MESH" else f" (a {ob.type.lower()}: give it a bevel, extrusion or fill)"
            raise InputError(f"reflector '{ob.name}' has no faces{hint}")
        out.append(Mesh(d.positions, d.triangles[keep], d.corner_normals[keep], ob.name))
    if not out:
        raise InputError("no reflector: tick Reflector in a mesh's Object properties (Reflection Morphing panel)")
    return out


def cache_reflector_objects(context, cache) -> list:
    """The scene's objects a cache was built for, by name (for a scene with none tagged)."""
    names = cache.objects
    objects = [context.view_layer.objects.get(n) for n in names]
    missing = [n for n, ob in zip(names, objects) if ob is None]
    if missing:
        raise InputError(f"no reflector is tagged, and the cache's reflectors {missing} are not in this scene: "
                         "tick Reflector on the mirrors")
    for ob in objects:
        if why_not_reflector(ob):
            raise InputError(why_not_reflector(ob))
    return objects


def current_reflectors(context, cache) -> tuple[list, str]:
    """The reflectors to show ``cache`` on: the tagged ones or, when none is tagged (a build
    from the command line with --reflectors), the cache's own; and a note saying so."""
    if any(ob.reflmorph.reflector for ob in context.view_layer.objects):
        return reflector_objects(context), ""
    objects = cache_reflector_objects(context, cache)
    return objects, f"no reflector is tagged: using the cache's {', '.join(ob.name for ob in objects)}"


def adopt_reflectors(context, cache) -> str:
    """Tag the cache's reflectors when none is tagged (the view draws the tagged ones); returns
    the note saying so, or "" when tags were there. Not in a draw callback: it writes data."""
    objects, note = current_reflectors(context, cache)
    if note:
        for ob in objects:
            ob.reflmorph.reflector = True
    return note


def sampling_grid(scene) -> Grid:
    s = scene.reflmorph
    vol = s.volume
    if vol is None:
        raise InputError("no sampling volume: use 'Add Sampling Volume' in the Reflections panel")
    m = np.array(vol.matrix_world)
    size = vol.empty_display_size
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * size
    world = cube @ m[:3, :3].T + m[:3, 3]
    return Grid(world.min(axis=0), world.max(axis=0), tuple(s.resolution))


def build_settings(scene) -> BuildSettings:
    s = scene.reflmorph
    return BuildSettings(ray_map=s.ray_map, octree_depth=s.octree_depth, bounces=s.bounces)


def bounds(obs, depsgraph) -> list[np.ndarray]:
    """World-space corners of objects' evaluated bounding boxes."""
    out = []
    for ob in obs:
        ev = ob.evaluated_get(depsgraph)
        m = np.array(ev.matrix_world)
        box = np.array([tuple(c) for c in ev.bound_box], float)
        out.append(box @ m[:3, :3].T + m[:3, 3])
    return out


def box_of(context, reflectors: list[Mesh], grid: Grid, depsgraph=None):
    """The scene box: everything visible, with the sampling volume."""
    depsgraph = depsgraph or context.evaluated_depsgraph_get()
    return scene_box(reflectors, bounds(diffuse_objects(context), depsgraph) + [grid.lo[None], grid.hi[None]])


@dataclass
class BuildInputs:
    reflectors: list[Mesh]
    grid: Grid
    settings: BuildSettings
    box: tuple[np.ndarray, np.ndarray]


def build_inputs(context, grid: Grid | None = None, settings: BuildSettings | None = None) -> BuildInputs:
    """What Build Cache builds: the tagged reflectors, and the sampling volume and settings of
    the panel unless given (command-line overrides)."""
    depsgraph = context.evaluated_depsgraph_get()
    reflectors = reflector_meshes(context, depsgraph)
    grid = grid or sampling_grid(context.scene)
    return BuildInputs(reflectors, grid, settings or build_settings(context.scene),
                       box_of(context, reflectors, grid, depsgraph))


def open_current_cache(context, path=None):
    """The cache of this scene, checked against its reflectors (check_current)."""
    cache = load_cache(path or cache_path())
    check_current(context, cache)
    return cache


def check_current(context, cache) -> str:
    """StaleCacheError, saying what changed, unless the cache holds this scene's reflectors
    (the tagged ones, else the cache's: current_reflectors, whose note it returns). The cache's
    own grid and settings are used, whatever the panel says (see panel_differences)."""
    objects, note = current_reflectors(context, cache)
    changed = cache.differences(reflector_meshes(context, objects=objects))
    if changed:
        raise StaleCacheError("the cache is stale (" + "; ".join(changed) + "): rebuild it")
    return note


def panel_differences(context, cache) -> list[str]:
    """How the panel's sampling volume and settings differ from the cache's (what the next
    Build Cache changes); the cache stays usable: its reflections hold for its own grid."""
    try:
        return cache.differences(grid=sampling_grid(context.scene), settings=build_settings(context.scene))
    except ReflMorphError as e:
        return [str(e)]


def cache_path(blend_path: str | None = None) -> Path:
    """``//<blend name>.reflmorph/`` next to the saved .blend file."""
    blend = blend_path if blend_path is not None else bpy.data.filepath
    if not blend:
        raise InputError("save the .blend file first: the cache is stored next to it")
    p = Path(blend)
    return p.with_name(p.stem + ".reflmorph")


# -- what the mirrors reflect -------------------------------------------------------------------

@dataclass
class Material:
    colour: tuple[float, float, float, float]
    image: object | None  # bpy.types.Image feeding the base colour, if any


def material_of(ob, slot: int) -> Material:
    mat = ob.material_slots[slot].material if slot < len(ob.material_slots) else None
    if mat is None:
        return Material(tuple(ob.color) if tuple(ob.color) != (1, 1, 1, 1) else DEFAULT_COLOUR, None)
    tree = mat.node_tree
    if tree is not None:
        for node in tree.nodes:
            base = node.inputs.get("Base Color") if node.type == "BSDF_PRINCIPLED" else \
                node.inputs.get("Color") if node.type in {"BSDF_DIFFUSE", "EMISSION"} else None
            if base is None:
                continue
            if base.is_linked and base.links[0].from_node.type == "TEX_IMAGE" and base.links[0].from_node.image:
                return Material(tuple(base.default_value), base.links[0].from_node.image)
            return Material(tuple(base.default_value), None)
    return Material(tuple(mat.diffuse_color), None)


@dataclass
class DiffuseGroup:
    """Triangles of one object and material: the ReflectedMesh's triangles labelled with its index."""

    object_name: str
    material: Material


def diffuse_geometry(obs, depsgraph, world: bool = True) -> tuple[ReflectedMesh, list[DiffuseGroup]]:
    """Triangles of objects (world or object space) grouped by material, with normals and UVs."""
    raws = [read_mesh(ob, depsgraph) for ob in obs]
    return diffuse_mesh(raws, world), [g for ob, raw in zip(obs, raws) for g in diffuse_groups(ob, raw)]


def diffuse_groups(ob, raw: RawMesh) -> list[DiffuseGroup]:
    """The object's surface groups, one per material slot its triangles use (diffuse_mesh's labels)."""
    return [DiffuseGroup(ob.name, material_of(ob, slot)) for slot in np.unique(raw.material).tolist()]


def diffuse_mesh(raws: list[RawMesh], world: bool = True) -> ReflectedMesh:
    """The triangles of objects' meshes (world or object space), labelled by their groups in
    diffuse_groups order, with normals and UVs (no bpy: it runs on the refinement's threads).

    A vertex is shared by the triangles whose corners agree on normal, UV and material, and
    split where they do not (flat shading, seams): as few vertices to morph as possible. The
    corners are merged as Blender's loops (a quad's two triangles share two), each loop's
    normal and UV compared to 1e-5 and 1e-6.
    """
    positions, normals, uvs, triangles, labels = [], [], [], [], []
    n_vertices = n_labels = 0
    for raw in raws:
        if len(raw.triangles) == 0:
            continue
        p, n = raw.placed(world)
        uv = raw.loop_uvs if raw.loop_uvs is not None else np.zeros((len(n), 2))
        slots, label = np.unique(raw.material, return_inverse=True)
        # Per loop: its vertex and its triangles' group (a loop is a corner of one face).
        vertex = np.zeros(len(n), np.int64)
        vertex[raw.corners] = raw.triangles
        group = np.full(len(n), -1, np.int64)
        group[raw.corners] = label[:, None]
        used = np.nonzero(group >= 0)[0]
        first, inverse = _distinct_rows(group[used], vertex[used], np.rint(n[used] * 1e5).astype(np.int64),
                                        np.rint(uv[used].astype(np.float64) * 1e6).astype(np.int64))
        loop_vertex = np.zeros(len(n), np.int64)
        loop_vertex[used] = inverse + n_vertices
        order = np.argsort(label, kind="stable")  # each group's triangles together, in group order
        positions.append(p[vertex[used[first]]])
        normals.append(n[used[first]])
        uvs.append(uv[used[first]])
        triangles.append(loop_vertex[raw.corners[order]])
        labels.append(label[order] + n_labels)
        n_vertices += len(first)
        n_labels += len(slots)
    if not positions:
        return ReflectedMesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64),
                             {"normal": np.zeros((0, 3)), "uv": np.zeros((0, 2))})
    return ReflectedMesh(np.concatenate(positions), np.concatenate(triangles),
                         {"normal": np.concatenate(normals), "uv": np.concatenate(uvs)}, np.concatenate(labels))


def _distinct_rows(group, vertex, normal, uv) -> tuple[np.ndarray, np.ndarray]:
    """(first row of each distinct row, each row's distinct index, numbered in (group, vertex,
    ...) order) of loop keys (group, vertex, quantised normal (n, 3) and uv (n, 2)): a smooth mesh
    without seams has one row per (group, vertex), found by sorting that pair alone; else every
    column is compared (np.unique's row sort, ~10x slower)."""
    pair = group * (int(vertex.max(initial=0)) + 1) + vertex
    order = np.argsort(pair, kind="stable")
    inner = pair[order][1:] == pair[order][:-1]  # a row and the one before it share their pair
    if not any((c[order][1:] != c[order][:-1])[inner].any() for c in (*normal.T, *uv.T)):
        starts = np.r_[True, ~inner]
        inverse = np.empty(len(pair), np.int64)
        inverse[order] = np.cumsum(starts) - 1
        return order[starts], inverse
    key = np.column_stack([group, vertex, normal, uv])
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)
