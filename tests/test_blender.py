"""The Blender extension in background mode: registration, panels, building, bad input."""

import os

import numpy as np
import pytest

from blender_support import add_camera, add_sphere, add_volume, bpy_ready
from validation.layout import draw_panel


@pytest.fixture
def bpy():
    return bpy_ready()


def _mirror_scene(bpy, tmp_path, name="scene"):
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 64, 32)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", (1.6, -1.5, 0.6), 0.2, (1, 0, 0, 1))
    add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (2, 2, 2))
    bpy.context.scene.reflmorph.ray_map = 96
    path = tmp_path / f"{name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return mirror, path


def test_register_unregister_twice(bpy):
    import threading

    import addon
    from addon.blender import live
    from addon.core.workers import WORKERS

    for _ in range(2):
        WORKERS.background(lambda: None).result()  # the engine's threads are running
        addon.unregister()
        assert not [t for t in threading.enumerate() if t.name.startswith("reflmorph")]  # and end with it
        assert not hasattr(bpy.types.Scene, "reflmorph")
        assert live.on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post
        assert not hasattr(bpy.types, "REFLMORPH_OT_build_cache") and not hasattr(bpy.types, "REFLMORPH_PT_sidebar")
        addon.register()
        assert hasattr(bpy.types, "REFLMORPH_OT_build_cache")
        assert bpy.app.handlers.depsgraph_update_post.count(live.on_depsgraph_update) == 1
    s = bpy.context.scene.reflmorph
    assert s.ray_map == 256 and s.octree_depth == 5 and s.bounces == 1 and tuple(s.resolution) == (4, 4, 2)
    ob = bpy.data.objects.new("o", bpy.data.meshes.new("o"))
    assert ob.reflmorph.reflector is False and ob.reflmorph.dynamic is False


def _draw(panel_cls, bpy):
    return [(kind, name if kind != "label" else text) for kind, name, text, _ in draw_panel(panel_cls, bpy.context)]


def test_panels_draw(bpy, tmp_path):
    from addon.blender import panel

    log = _draw(panel.REFLMORPH_PT_sidebar, bpy)
    assert ("operator", "reflmorph.add_volume") in log and ("operator", "reflmorph.build_cache") in log
    assert ("label", "0 reflectors tagged") in log
    mirror, _ = _mirror_scene(bpy, tmp_path)
    bpy.context.view_layer.objects.active = mirror
    log = _draw(panel.REFLMORPH_PT_sidebar, bpy)
    assert ("prop", "reflector") in log and ("prop", "volume") in log
    assert any(k == "label" and "Cache: no cache yet" in t for k, t in log)
    assert any(k == "label" and "MB" in t for k, t in log)  # the estimate
    log = _draw(panel.REFLMORPH_PT_object, bpy)
    assert ("prop", "reflector") in log and ("prop", "dynamic") in log


def test_build_then_stale_when_the_mirror_moves(bpy, tmp_path):
    from addon.blender import status
    from addon.core import load_cache

    mirror, path = _mirror_scene(bpy, tmp_path)
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    cache_dir = tmp_path / "scene.reflmorph"
    cache = load_cache(cache_dir)
    assert cache.grid.count == 8 and cache.settings.ray_map == 96
    assert status.current(bpy.context).state == "ready"
    mirror.location.x = 0.05
    bpy.context.view_layer.update()
    assert status.current(bpy.context).state == "stale"
    mirror.location.x = 0.0  # back where it was built
    bpy.context.view_layer.update()
    assert status.current(bpy.context).state == "ready"
    # Other settings in the panel: the cache still holds for its own grid and settings (a
    # command-line build with overrides looks the same); the next build applies the panel's.
    bpy.context.scene.reflmorph.bounces = 2
    st = status.current(bpy.context)
    assert st.state == "differs" and "bounces 2 (the cache's 1)" in st.message


def test_live_session_pauses_when_stale_and_survives_unregister(bpy, tmp_path):
    import addon
    from addon.blender import live

    mirror, _ = _mirror_scene(bpy, tmp_path)
    bpy.ops.reflmorph.build_cache()
    assert bpy.ops.reflmorph.live() == {"FINISHED"}
    assert live.session() is not None and bpy.context.scene.reflmorph.live
    mirror.location.z += 0.1
    bpy.context.view_layer.update()
    assert "stale" in live.session().paused
    addon.unregister()  # must remove the draw handler and the session
    assert live.session() is None
    addon.register()


def test_an_undo_that_changes_the_reflectors_makes_the_live_view_stale(bpy, tmp_path):
    """After an undo the overlay remakes its view from the scene: with a reflector no longer the
    cache's (here a second mirror tagged), it says the cache is stale instead of drawing."""
    from addon.blender import live
    from addon.core import StaleCacheError

    _mirror_scene(bpy, tmp_path)
    bpy.ops.reflmorph.build_cache()
    assert bpy.ops.reflmorph.live() == {"FINISHED"}
    add_sphere(bpy, "Second Mirror", (0, 2.5, 0), 0.5, (0.9, 0.9, 0.9, 1)).reflmorph.reflector = True
    session = live.session()
    session.dirty_static = True  # as on_undo marks it
    with pytest.raises(StaleCacheError, match="stale"):
        live._refresh(bpy.context, session)
    live.stop(bpy.context)


def test_live_needs_a_current_cache(bpy, tmp_path):
    mirror, _ = _mirror_scene(bpy, tmp_path)
    with pytest.raises(RuntimeError, match="no cache"):
        bpy.ops.reflmorph.live()
    bpy.ops.reflmorph.build_cache()
    mirror.scale = (1.1, 1.1, 1.1)
    with pytest.raises(RuntimeError, match="rebuild"):
        bpy.ops.reflmorph.live()


def test_no_reflector_and_unsaved_file(bpy, tmp_path):
    with pytest.raises(RuntimeError, match="no reflector"):
        bpy.ops.reflmorph.build_cache()
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (1, 1, 1, 1))
    mirror.reflmorph.reflector = True
    with pytest.raises(RuntimeError, match="sampling volume"):
        bpy.ops.reflmorph.build_cache()
    add_volume(bpy, (5, 0, 0), 0.2, (2, 2, 2))
    with pytest.raises(RuntimeError, match="save the .blend file first"):
        bpy.ops.reflmorph.build_cache()


def test_unwritable_cache_folder_loses_nothing(bpy, tmp_path):
    _, path = _mirror_scene(bpy, tmp_path)
    blocker = tmp_path / "scene.reflmorph"
    blocker.write_text("not a folder")  # where the cache would go: it cannot be created
    if os.geteuid() != 0:
        blocker.unlink()
        os.chmod(tmp_path, 0o555)
    try:
        with pytest.raises(RuntimeError, match="cannot create cache folder|read-only|cannot write"):
            bpy.ops.reflmorph.build_cache()
    finally:
        os.chmod(tmp_path, 0o755)
    if blocker.exists():
        assert blocker.read_text() == "not a folder"
    assert path.exists()


def test_corrupt_cache_is_reported_then_rebuilt(bpy, tmp_path):
    from addon.core import load_cache

    _mirror_scene(bpy, tmp_path)
    bpy.ops.reflmorph.build_cache()
    victim = tmp_path / "scene.reflmorph" / "loc_000003.npz"
    victim.write_bytes(victim.read_bytes()[:500])
    with pytest.raises(RuntimeError, match="loc_000003.npz"):
        bpy.ops.reflmorph.live()
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}  # resume rebuilds just that file
    load_cache(tmp_path / "scene.reflmorph").project(np.array([[2.0, 0.5, 0.5]]), 3)


@pytest.mark.slow  # a Cycles render
def test_error_map_against_cycles(bpy, tmp_path):
    bpy.ops.mesh.primitive_plane_add(size=10.0, location=(0, 0, -1.0))  # something for the mirror to show
    _mirror_scene(bpy, tmp_path)
    bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y = 160, 120
    bpy.ops.reflmorph.build_cache()
    assert bpy.ops.reflmorph.error_map(scale=1.0) == {"FINISHED"}
    image = bpy.data.images["Reflection Error"]
    assert tuple(image.size) == (160, 120)
    px = np.empty(160 * 120 * 4, np.float32)
    image.pixels.foreach_get(px)
    px = px.reshape(120, 160, 4)
    blue = (px[..., 2] > 0.6) & (px[..., 0] < 0.3)  # mirror pixels within a pixel of Cycles
    assert blue.sum() > 500


def test_reflectors_that_cannot_be_used_are_named(bpy, tmp_path):
    mirror, _ = _mirror_scene(bpy, tmp_path)
    mirror.reflmorph.reflector = False
    empty = bpy.data.objects.new("Nothing", bpy.data.meshes.new("Nothing"))
    bpy.context.scene.collection.objects.link(empty)
    empty.reflmorph.reflector = True
    with pytest.raises(RuntimeError, match="reflector 'Nothing' has no faces"):
        bpy.ops.reflmorph.build_cache()
    empty.reflmorph.reflector = False
    bpy.context.scene.camera.reflmorph.reflector = True  # only a script can tag a camera
    with pytest.raises(RuntimeError, match="'Camera' is a camera, which has no surface"):
        bpy.ops.reflmorph.build_cache()
    bpy.context.scene.camera.reflmorph.reflector = False
    mirror.reflmorph.reflector = True
    mirror.hide_viewport = True
    with pytest.raises(RuntimeError, match="reflector 'Mirror' is hidden"):
        bpy.ops.reflmorph.build_cache()


def test_a_curve_is_a_reflector(bpy, tmp_path):
    mirror, _ = _mirror_scene(bpy, tmp_path)
    mirror.reflmorph.reflector = False
    bpy.ops.curve.primitive_bezier_circle_add(radius=1.0, location=(0, 0, 0))
    tube = bpy.context.active_object
    tube.data.bevel_depth = 0.3
    tube.reflmorph.reflector = True
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    from addon.core import load_cache

    cache = load_cache(tmp_path / "scene.reflmorph")
    # A torus: its inner half is a saddle, so it is cut into charts, each a first-bounce layer.
    assert cache.objects == [tube.name] and len(cache.manifest["reflectors"]) > 1
    assert cache.layers == [(k,) for k in range(len(cache.manifest["reflectors"]))]


def test_after_a_command_line_build_the_panel_uses_the_cache(bpy, tmp_path):
    """Built with overrides and tags that the .blend does not hold: the cache is current (its
    own grid and settings, its own reflectors when none is tagged), the panel says how it
    differs, and Live Reflections starts."""
    from addon import cli
    from addon.blender import live, status

    mirror, path = _mirror_scene(bpy, tmp_path)
    mirror.reflmorph.reflector = False
    bpy.ops.wm.save_mainfile()
    assert cli.main(["build", str(path), "--reflectors", "Mirror", "--ray-map", "48", "--grid-lo", "4.8,-0.2,0.2",
                     "--grid-hi", "5.2,0.2,0.6", "--grid-shape", "2,2,2"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(path))  # as saved: no reflector tagged, ray map 96
    st = status.current(bpy.context)
    assert st.state == "differs", st.message
    assert "using the cache's Mirror" in st.message and "ray map 96 (the cache's 48)" in st.message
    assert bpy.ops.reflmorph.live() == {"FINISHED"}
    assert live.session().cache.settings.ray_map == 48 and bpy.data.objects["Mirror"].reflmorph.reflector
    live.stop(bpy.context)


def test_diffuse_vertices_are_shared_where_corners_agree(bpy):
    """A vertex is split exactly where its corners differ in normal, UV or material: a flat
    cube has 24 (4 per face), a smooth UV sphere one per distinct (vertex, UV) pair and
    material, and every corner keeps Blender's own position, normal and UV."""
    from addon.blender import scene as scn

    bpy.ops.mesh.primitive_cube_add(location=(-2, 0, 0), rotation=(0.3, 0.2, 0.1))
    cube = bpy.context.active_object
    bpy.ops.mesh.primitive_uv_sphere_add(location=(1, 2, 3))
    bpy.ops.object.shade_smooth()
    sphere = bpy.context.active_object
    for k in range(2):
        sphere.data.materials.append(bpy.data.materials.new(f"half {k}"))
    faces = sphere.data.polygons
    centre_z = np.array([f.center.z for f in faces])
    faces.foreach_set("material_index", (centre_z > 0).astype(np.int32))
    sphere.data.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    raws = [scn.read_mesh(ob, depsgraph) for ob in (cube, sphere)]
    mesh = scn.diffuse_mesh(raws)
    me = sphere.data
    vertex = np.array([loop.vertex_index for loop in me.loops])
    uv = np.array([d.uv[:] for d in me.uv_layers.active.data])
    material = np.array([f.material_index for f in faces for _ in f.loop_indices])
    distinct = len(np.unique(np.column_stack([vertex, np.round(uv, 6), material]), axis=0))
    assert np.bincount(mesh.labels).tolist() == [12, *np.bincount(raws[1].material).tolist()]
    assert len(mesh.positions) == 24 + distinct
    offset = 0
    for raw, ob in zip(raws, (cube, sphere)):
        d = raw.data()
        T = mesh.triangles[offset:offset + len(raw.triangles)]
        order = np.argsort(raw.material, kind="stable")
        assert np.allclose(mesh.positions[T], d.positions[d.triangles[order]])
        assert np.allclose(mesh.attributes["normal"][T], d.corner_normals[order], atol=1e-6)
        assert np.allclose(mesh.attributes["uv"][T], d.uvs[order])
        offset += len(raw.triangles)
