"""The shipped sample scenes (sample_scenes/*.blend): each opens with tagged reflectors, a checker
floor made of geometry, a camera path inside its sampling volume, a small grid, and builds its cache;
and sample_scenes/make_scenes.py rebuilds the same scenes."""

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from blender_support import bpy_ready
from validation.shipped import SAVED_WITH, scene_file

ROOT = Path(__file__).resolve().parents[1]
SCENES_DIR = ROOT / "sample_scenes"
GENERAL = ["bowl", "wavy_sheet", "vase", "knot"]  # issue 11's mirrors, among small balls
NAMES = ["sphere_mirror", "curved_reflectors", "two_mirrors", "moving_object"] + GENERAL
MIRROR_COLOUR = (0.9, 0.9, 0.9, 1.0)
BALL_SHARE = 0.05  # ball radius / the mirror box's largest side


def _open(path):
    bpy = bpy_ready()
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy


def _principled(mat):
    return next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")


def _box(ob, depsgraph):
    ev = ob.evaluated_get(depsgraph)
    m = np.array(ev.matrix_world)
    pts = np.array([tuple(c) for c in ev.bound_box]) @ m[:3, :3].T + m[:3, 3]
    return pts.min(axis=0), pts.max(axis=0)


def _box_distance(p, box):
    lo, hi = box
    return float(np.linalg.norm(np.maximum(np.maximum(lo - p, 0), p - hi)))


def _camera_path(bpy, scene):
    pts = []
    for f in range(1, 49):
        scene.frame_set(f)
        pts.append(np.array(scene.camera.matrix_world.translation))
    scene.frame_set(1)
    return np.array(pts)


def _outside_view(scene, centre, radius) -> bool:
    """Whether a ball lies wholly outside the scene camera's view (beside or behind it): beyond
    one of the four side planes of the view pyramid, or behind the camera."""
    cam = scene.camera
    m = np.array(cam.matrix_world)
    local = np.linalg.inv(m[:3, :3]) @ (np.asarray(centre) - m[:3, 3])  # camera space, looking down -z
    if local[2] > radius:
        return True
    frame = [np.array(tuple(c)) for c in cam.data.view_frame(scene=scene)]  # the image's corners
    for a, b in zip(frame, frame[1:] + frame[:1]):
        n = np.cross(b, a)  # outward normal of the side plane through the eye and one image edge
        if np.dot(n, local) / np.linalg.norm(n) > radius:
            return True
    return False


def _general_rules(scene, mirrors, depsgraph):
    """A general mirror: one smooth primitive with custom normals, eight balls of BALL_SHARE of
    its size, at least two beside or behind the camera all along the path, 2 bounces, cells of
    about 1/15 of the eye's distance."""
    from addon.blender import scene as scn

    assert scene.reflmorph.bounces == 2
    (mirror,) = mirrors
    assert mirror.data.has_custom_normals and len(mirror.data.polygons) >= 20_000
    assert all(p.use_smooth and len(p.vertices) == 3 for p in mirror.data.polygons[:100])
    lo, hi = _box(mirror, depsgraph)
    radius = BALL_SHARE * np.max(hi - lo)
    balls = [ob for ob in scene.objects if ob.name.endswith(" Ball")]
    assert len(balls) == 8 and len({ob.material_slots[0].material.name for ob in balls}) == 8
    for ob in balls:
        b_lo, b_hi = _box(ob, depsgraph)
        assert np.allclose(b_hi - b_lo, 2 * radius, rtol=0.02), ob.name
    hidden = set(ob.name for ob in balls)
    for f in [*range(1, 48, 6), 48]:
        scene.frame_set(f)
        hidden &= {ob.name for ob in balls if _outside_view(scene, ob.matrix_world.translation, radius)}
    scene.frame_set(1)
    assert len(hidden) >= 2, hidden
    eye_distance = min(np.linalg.norm(p - (lo + hi) / 2) for p in _camera_path(None, scene))
    assert eye_distance / scn.sampling_grid(scene).spacing.max() >= 12  # cells of about 1/15 of it


@pytest.mark.parametrize("name", NAMES)
def test_scene_rules(name):
    shipped = SCENES_DIR / f"{name}.blend"
    assert shipped.exists(), f"run sample_scenes/make_scenes.py ({shipped} is missing)"
    assert shipped.stat().st_size < 3e6
    bpy = _open(scene_file(name))  # the shipped file, or where this Blender is older, the same scene made by it
    from addon.blender import scene as scn

    scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    s = scene.reflmorph

    # reflectors: chrome meshes
    mirrors = scn.reflector_objects(bpy.context)
    assert mirrors
    for ob in mirrors:
        assert ob.type == "MESH" and len(ob.data.polygons) > 0
        for slot in ob.material_slots:
            b = _principled(slot.material)
            assert b.inputs["Metallic"].default_value == 1.0 and b.inputs["Roughness"].default_value == 0.0
            assert tuple(b.inputs["Base Color"].default_value) == pytest.approx(MIRROR_COLOUR)

    # every material: Principled with Base Color == diffuse_color
    for mat in bpy.data.materials:
        assert tuple(_principled(mat).inputs["Base Color"].default_value) == pytest.approx(tuple(mat.diffuse_color))

    # the checker floor: square one-unit faces, two materials alternating, top where things stand
    floor = scene.objects["Floor"]
    me = floor.data
    assert len(me.materials) == 2 and me.materials[0] != me.materials[1]
    assert tuple(me.materials[0].diffuse_color) != tuple(me.materials[1].diffuse_color)
    assert len(me.polygons) >= 100
    centres = np.array([tuple(p.center) for p in me.polygons])
    assert all(len(p.vertices) == 4 and abs(p.area - 1.0) < 1e-6 for p in me.polygons)
    assert np.ptp(centres[:, 2]) == 0.0
    parity = (np.floor(centres[:, 0]) + np.floor(centres[:, 1])).astype(int) % 2
    mats = np.array([p.material_index for p in me.polygons])
    assert np.all(mats == parity) or np.all(mats == 1 - parity)
    floor_top = _box(floor, depsgraph)[1][2]
    for ob in scene.objects:
        if ob.type == "MESH" and ob != floor:
            assert _box(ob, depsgraph)[0][2] >= floor_top - 1e-4, ob.name  # nothing sinks into the floor

    # camera: 50 mm, 960 x 540, keyframed over 1..48
    r = scene.render
    assert (r.resolution_x, r.resolution_y, r.resolution_percentage) == (960, 540, 100)
    assert (scene.frame_start, scene.frame_end) == (1, 48)
    cam = scene.camera
    assert cam is not None and cam.data.lens == 50.0
    assert cam.animation_data is not None and cam.animation_data.action is not None
    path_pts = _camera_path(bpy, scene)
    assert np.linalg.norm(path_pts[-1] - path_pts[0]) > 0.3  # it moves

    # sampling volume: a cube empty holding the whole camera path, away from the reflectors
    vol = s.volume
    assert vol is not None and vol.type == "EMPTY" and vol.empty_display_type == "CUBE"
    assert vol.empty_display_size == 1.0
    grid = scn.sampling_grid(scene)
    assert grid.count <= 30 and min(grid.shape) >= 2
    assert s.ray_map == 256
    assert np.all(path_pts > grid.lo) and np.all(path_pts < grid.hi)
    assert np.all(path_pts - grid.lo > 0.1) and np.all(grid.hi - path_pts > 0.1)  # a margin
    for ob in mirrors:
        lo, hi = _box(ob, depsgraph)
        assert np.any(hi < grid.lo) or np.any(lo > grid.hi), f"the volume touches {ob.name}"
        assert min(_box_distance(p, (lo, hi)) for p in path_pts) >= 2.0 - 1e-6
    assert not math.isnan(float(np.sum(path_pts)))

    # lights and world
    assert any(ob.type == "LIGHT" and ob.data.type in {"SUN", "AREA"} for ob in scene.objects)
    world = scene.world
    bg = world.node_tree.nodes["Background"]
    assert tuple(bg.inputs["Color"].default_value)[:3] == pytest.approx(tuple(world.color))
    assert world.color[2] > world.color[0]  # grey-blue

    if name in GENERAL:
        _general_rules(scene, mirrors, depsgraph)
    if name == "two_mirrors":
        assert s.bounces == 2 and len(mirrors) == 2
        n = [np.array(m.matrix_world.to_3x3() @ m.data.polygons[0].normal) for m in mirrors]
        c = [np.array(m.matrix_world.translation) for m in mirrors]
        assert np.dot(n[0], n[1]) == pytest.approx(-1.0)  # facing each other
        assert np.dot(n[0], c[1] - c[0]) > 0 and np.linalg.norm(c[1] - c[0]) == pytest.approx(5.0)
    if name == "curved_reflectors":
        assert {"Chrome Torus", "Chrome Cylinder"} <= {m.name for m in mirrors}
    if name == "moving_object":
        movers = [ob for ob in scene.objects if ob.reflmorph.dynamic]
        assert movers
        for ob in movers:
            scene.frame_set(1)
            a = np.array(ob.matrix_world.translation)
            scene.frame_set(48)
            b = np.array(ob.matrix_world.translation)
            scene.frame_set(1)
            assert np.linalg.norm(b - a) > 1.0
    else:
        assert not any(ob.reflmorph.dynamic for ob in scene.objects)


@pytest.mark.slow  # the full-size caches (test_against_cycles builds them too)
@pytest.mark.parametrize("name", NAMES)
def test_scene_builds_its_cache(name, tmp_path):
    from addon.core import load_cache

    shutil.copy(scene_file(name), tmp_path / f"{name}.blend")
    bpy = _open(tmp_path / f"{name}.blend")
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    cache = load_cache(tmp_path / f"{name}.reflmorph")
    assert cache.grid.count == math.prod(bpy.context.scene.reflmorph.resolution)


@pytest.mark.slow  # Cycles renders
@pytest.mark.parametrize("name", GENERAL)
def test_cycles_reflects_the_engine_mirror(name):
    """Cycles shades a general mirror with the normals the engine reflects: the floor and balls
    Cycles shows in it (one bounce) are where an Embree trace of the engine's mesh, with its
    interpolated corner normals, puts them."""
    from addon.blender import scene as scn
    from addon.blender.groundtruth import render_positions
    from addon.blender.render import camera_matrices
    from addon.core.mesh import Mesh
    from addon.core.tracing import Tracer

    from blender_support import pixel_rays

    bpy = _open(scene_file(name))
    context, size = bpy.context, (240, 135)
    scene = context.scene
    scene.frame_set(24)
    depsgraph = context.evaluated_depsgraph_get()
    truth = render_positions(scene, size=size, reflections=1)
    diffuse, _ = scn.diffuse_geometry(scn.diffuse_objects(context), depsgraph)
    view_proj, eye = camera_matrices(scene, scene.camera, *size, depsgraph)
    o, d = pixel_rays(view_proj, eye, *size)
    on_mirror = Tracer(scn.reflector_meshes(context, depsgraph)).intersect(o, d)
    hit = on_mirror.hit & truth.judged.ravel()
    n = on_mirror.normal[hit]
    r = d[hit] - 2 * np.sum(d[hit] * n, axis=1, keepdims=True) * n
    seen = Tracer([Mesh(diffuse.positions, diffuse.triangles)]).intersect(on_mirror.point[hit], r, offset=1e-4)
    off = np.linalg.norm(seen.point - truth.position.reshape(-1, 3)[hit], axis=1)
    assert hit.sum() >= 0.95 * truth.judged.sum() > 1000
    assert np.mean(off < 0.01) >= 0.97  # the rest: grazing pixels, where Cycles bends the normal


def _fingerprint(path):
    """What the scene is made of: objects (type, size of the mesh, place at frames 1 and 48, materials,
    tags) and materials (colours)."""
    bpy = _open(path)
    scene = bpy.context.scene
    out = {}
    for frame in (1, 48):
        scene.frame_set(frame)
        for ob in scene.objects:
            mesh = None
            if ob.type == "MESH":
                co = np.empty(3 * len(ob.data.vertices))
                ob.data.vertices.foreach_get("co", co)
                mesh = (len(ob.data.vertices), len(ob.data.polygons), round(float(np.abs(co).sum()), 3))
            out[(ob.name, frame)] = (ob.type, mesh, tuple(np.round(np.array(ob.matrix_world), 4).ravel()),
                                     tuple(s.material.name if s.material else None for s in ob.material_slots),
                                     ob.reflmorph.reflector, ob.reflmorph.dynamic)
    scene.frame_set(1)
    for m in bpy.data.materials:
        out[("material", m.name)] = tuple(np.round(tuple(m.diffuse_color), 6))
    s = scene.reflmorph
    out["settings"] = (s.volume.name, tuple(s.resolution), s.ray_map, s.bounces, len(bpy.data.materials),
                       len(bpy.data.objects), scene.camera.name)
    return out


def test_make_scenes_is_reproducible(tmp_path):
    out = tmp_path / "scenes"
    subprocess.run([sys.executable, str(SCENES_DIR / "make_scenes.py"), "--out", str(out)], cwd=ROOT, check=True,
                   capture_output=True, timeout=120)
    assert sorted(p.name for p in out.glob("*.blend")) == sorted(f"{n}.blend" for n in NAMES)
    for name in NAMES:
        assert _fingerprint(out / f"{name}.blend") == _fingerprint(scene_file(name)), name


def test_shipped_files_say_their_version():
    bpy = bpy_ready()
    if tuple(bpy.app.version[:2]) < SAVED_WITH:
        pytest.skip(f"Blender {bpy.app.version_string} cannot open files saved by {SAVED_WITH}")
    for name in NAMES:
        bpy.ops.wm.open_mainfile(filepath=str(SCENES_DIR / f"{name}.blend"))
        assert tuple(bpy.data.version[:2]) == SAVED_WITH, name
