"""The offscreen drawing path against exact ray tracing, on the CPU path and on the GPU path: a
small red ball reflected in a sphere and in a planar mirror lands where the exact reflection puts
it (512 x 512), only on the mirror, and an object in front of the mirror hides it."""

import numpy as np
import pytest

from blender_support import add_box, add_camera, add_sphere, add_two_cell_scene, add_volume, bpy_ready, pixel_rays, red
from validation.exact import trace_reflection

SIZE = (512, 512)
BALL = ((1.6, -1.5, 0.6), 0.2)


PATHS = ("CPU", "GPU")
RAY_MAP = 128  # rays per side: a quarter of the default's build and projection, ample at 512 x 512


def _render(bpy, tmp_path):
    """The camera's frame drawn by each path (by name), and the frame's pixel rays."""
    from addon.blender import scene as scn
    from addon.blender.render import camera_matrices, render_camera
    from addon.blender.view import ReflectionView
    from addon.core import load_cache

    bpy.context.scene.reflmorph.ray_map = RAY_MAP
    _build(bpy, tmp_path)
    cache = load_cache(scn.cache_path())
    frames = {}
    for path in PATHS:
        view = ReflectionView(bpy.context, cache, path=path)
        assert view.path == path
        frames[path] = render_camera(bpy.context, cache, size=SIZE, view=view)
    view_proj, eye = camera_matrices(bpy.context.scene, bpy.context.scene.camera, *SIZE,
                                     bpy.context.evaluated_depsgraph_get())
    return frames, pixel_rays(view_proj, eye, *SIZE)


def _build(bpy, tmp_path):
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "render.blend"))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}


def _sphere_scene(bpy):
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 128, 64)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *BALL, (1, 0, 0, 1), 48, 24)
    add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (2, 2, 2))  # the camera is mid-cell: a real morph


def _centroid(mask):
    y, x = np.nonzero(mask)
    return np.array([x.mean(), y.mean()])


def _check_ball(frames, rays, mirror):
    exact = trace_reflection(*rays, mirror, [BALL]).reshape(SIZE[1], SIZE[0]) == 0
    assert exact.sum() > 150  # the reflection covers a real area
    for path, frame in frames.items():
        ours = red(frame.colour)
        assert np.linalg.norm(_centroid(ours) - _centroid(exact)) <= 2.0, path
        overlap = (ours & exact).sum() / (ours | exact).sum()
        assert overlap >= 0.8, path
        assert np.all(frame.reflector_ids[ours] == 0), path  # red only on the mirror (the ball is out of view)


def test_sphere_mirror(tmp_path):
    bpy = bpy_ready()
    _sphere_scene(bpy)
    frames, rays = _render(bpy, tmp_path)
    _check_ball(frames, rays, ("sphere", (0, 0, 0), 1.0))


def test_planar_mirror(tmp_path):
    bpy = bpy_ready()
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=(0, 0, 0), rotation=(0, np.pi / 2, 0))
    mirror = bpy.context.active_object
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *BALL, (1, 0, 0, 1))
    add_camera(bpy, (5.0, 0.3, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.3, 0.4), 0.25, (2, 2, 2))
    frames, rays = _render(bpy, tmp_path)
    _check_ball(frames, rays, ("rect", (0, 0, 0), (1, 0, 0), (0, 0, 1.5), (0, 1.5, 0)))


def test_an_object_in_front_hides_the_reflection(tmp_path):
    bpy = bpy_ready()
    _sphere_scene(bpy)
    from validation.exact import sphere_reflection

    (A,), _ = sphere_reflection((0, 0, 0), 1.0, (5.0, 0.0, 0.4), np.array([BALL[0]]))
    eye = np.array([5.0, 0.0, 0.4])
    add_box(bpy, "Screen", tuple(eye + 0.35 * (A - eye)), (0.05, 0.4, 0.4), (0, 1, 0, 1))
    frames, rays = _render(bpy, tmp_path)
    for frame in frames.values():
        green = (frame.colour[..., 1] > 0.05) & (frame.colour[..., 0] < 0.01)
        assert green.sum() > 1000
        assert red(frame.colour).sum() == 0


def test_mirror_seen_in_a_mirror(tmp_path):
    """Two facing planar mirrors, bounces=2: the ball shows in the second-order layer too."""
    bpy = bpy_ready()
    for x, rot in ((0.0, np.pi / 2), (6.0, -np.pi / 2)):
        bpy.ops.mesh.primitive_plane_add(size=3.0, location=(x, 0, 0), rotation=(0, rot, 0))
        bpy.context.active_object.reflmorph.reflector = True
    add_sphere(bpy, "Ball", (3.0, -0.9, 0.5), 0.2, (1, 0, 0, 1))
    add_camera(bpy, (4.0, 0.3, 0.2), (0, 0, 0), lens=35)
    add_volume(bpy, (4.0, 0.3, 0.2), 0.15, (2, 2, 2))
    bpy.context.scene.reflmorph.bounces = 2
    frames, rays = _render(bpy, tmp_path)
    # Exact: the ball in the near mirror (x = 0), and its image across the far one (x = 6) in it.
    near = ("rect", (0, 0, 0), (1, 0, 0), (0, 0, 1.5), (0, 1.5, 0))
    first = trace_reflection(*rays, near, [((3.0, -0.9, 0.5), 0.2)])
    second = trace_reflection(*rays, near, [((9.0, -0.9, 0.5), 0.2)])
    exact = ((first == 0) | (second == 0)).reshape(SIZE[1], SIZE[0])
    assert (second == 0).sum() > 30
    for path, frame in frames.items():
        ours = red(frame.colour)
        overlap = (ours & exact).sum() / (ours | exact).sum()
        assert overlap >= 0.75, path


def test_a_mirror_seen_in_a_mirror_past_the_last_bounce_is_black(tmp_path):
    """A sphere mirror in front of a planar one, one bounce: each sees the other. Where the planar
    mirror shows the sphere, the ray would need a second bounce, and both paths draw it black
    (the sphere's portal), as a ray tracer limited to one bounce does; a viewport's view draws
    the same once its portals are refined, in the background."""
    bpy = bpy_ready()
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=(0, 0, 0), rotation=(0, np.pi / 2, 0))
    bpy.context.active_object.reflmorph.reflector = True
    sphere = ((3.0, -0.9, 0.5), 0.3)
    add_sphere(bpy, "Sphere Mirror", *sphere, (1, 1, 1, 1)).reflmorph.reflector = True
    add_camera(bpy, (4.0, 0.3, 0.2), (0, 0, 0), lens=35)
    add_volume(bpy, (4.0, 0.3, 0.2), 0.15, (2, 2, 2))
    bpy.context.scene.world = bpy.data.worlds.new("Sky")
    bpy.context.scene.world.color = (0.5, 0.5, 0.5)  # unlike the portal
    frames, rays = _render(bpy, tmp_path)
    exact = trace_reflection(*rays, ("rect", (0, 0, 0), (1, 0, 0), (0, 0, 1.5), (0, 1.5, 0)), [sphere])
    on_plane, seen = (exact != -2).reshape(SIZE[1], SIZE[0]), (exact == 0).reshape(SIZE[1], SIZE[0])
    assert seen.sum() > 500
    for path, frame in frames.items():
        black = on_plane & (frame.colour[..., :3].max(axis=2) < 0.05)
        assert (black & seen).sum() / (black | seen).sum() >= 0.9, path
    # A viewport's view draws the portals as they are at once, refined (first) in the background.
    from addon.blender import scene as scn
    from addon.blender.render import render_camera
    from addon.blender.view import PORTALS, ReflectionView

    cache = scn.open_current_cache(bpy.context)
    view = ReflectionView(bpy.context, cache, path="CPU", wait=False)
    as_read = view.static[PORTALS].mesh
    assert cache.portals == [0, 1] and len(as_read.triangles) and list(view._refining) == [PORTALS]
    view._refining[PORTALS].result()
    assert not view.poll(bpy.context) and len(view.static[PORTALS].mesh.triangles) > len(as_read.triangles)
    frame = render_camera(bpy.context, cache, size=SIZE, view=view)
    assert (np.abs(frame.colour - frames["CPU"].colour).max(axis=2) > 1e-3).mean() < 1e-3


@pytest.fixture(scope="module")
def two_cells(tmp_path_factory):
    """A .blend (and its cache) of the sphere and ball with a sampling volume of two cells along
    x, the camera in the first."""
    bpy = bpy_ready()
    add_two_cell_scene(bpy, BALL, 4.7)
    bpy.context.scene.reflmorph.ray_map = RAY_MAP
    path = tmp_path_factory.mktemp("two_cells") / "dolly.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    return path


def _open(path):
    bpy = bpy_ready()
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return bpy, bpy.context.scene.camera


def test_cell_planned_ahead_draws_as_one_planned_on_entry(two_cells):
    """CPU path: a cell prepared in the background while the camera dollies towards it draws
    the same image as a view that prepares it on entry."""
    bpy, camera = _open(two_cells)
    from addon.blender import scene as scn
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView

    cache = scn.open_current_cache(bpy.context)
    dolly = ReflectionView(bpy.context, cache, path="CPU")
    for x in (4.7, 4.75, 4.8):
        camera.location.x = x
        bpy.context.view_layer.update()
        render_camera(bpy.context, cache, size=(128, 128), view=dolly)
    # Every static object's part has planned its cell and the next one along x.
    assert {tuple(sorted(part.plans)) for part in dolly.scene.parts.values()} == {((0, 0, 0), (1, 0, 0))}
    cache.wait_background(60)
    camera.location.x = 5.3
    bpy.context.view_layer.update()
    planned = render_camera(bpy.context, cache, size=(256, 256), view=dolly)
    fresh = render_camera(bpy.context, cache, size=(256, 256), view=ReflectionView(bpy.context, cache, path="CPU"))
    assert red(planned.colour).sum() > 50  # the ball's reflection
    assert (np.abs(planned.colour - fresh.colour).max(axis=2) > 1e-3).mean() < 1e-3


def test_a_camera_outside_the_sampling_volume_keeps_the_reflections(tmp_path):
    """2.4 beyond the volume the nearest cell's corners still show the ball where it is, and
    the notice says that the reflections are approximate."""
    from addon.blender import scene as scn
    from addon.blender.notice import outside_text
    from addon.blender.render import camera_matrices, render_camera

    bpy = bpy_ready()
    _sphere_scene(bpy)
    _build(bpy, tmp_path)
    camera = bpy.context.scene.camera
    camera.location.x = 5.25 + 2.4
    bpy.context.view_layer.update()
    cache = scn.open_current_cache(bpy.context)
    assert outside_text(cache.grid, camera.location) == "outside the sampling volume by 2.4 m: reflections approximate"
    assert outside_text(cache.grid, (5.1, 0.1, 0.3)) == ""
    frame = render_camera(bpy.context, cache, size=SIZE)
    view_proj, eye = camera_matrices(bpy.context.scene, camera, *SIZE, bpy.context.evaluated_depsgraph_get())
    rays = pixel_rays(view_proj, eye, *SIZE)
    exact = trace_reflection(*rays, ("sphere", (0, 0, 0), 1.0), [BALL]).reshape(SIZE[1], SIZE[0]) == 0
    ours = red(frame.colour) & (frame.reflector_ids == 0)  # from here the ball itself is in view too
    assert exact.sum() > 50
    assert np.linalg.norm(_centroid(ours) - _centroid(exact)) <= 2.0
    assert (ours & exact).sum() / (ours | exact).sum() >= 0.8


def test_sampling_locations_edge_on_to_a_mirror(tmp_path):
    """The volume's lower nodes lie in a planar mirror's plane: they see no reflector (empty
    locations). Above them both paths draw the ball where it is; near them, where most of the
    weight is on corners that see nothing, nothing is drawn."""
    from addon.blender import scene as scn
    from addon.blender.render import camera_matrices, render_camera
    from addon.blender.view import ReflectionView

    bpy = bpy_ready()
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0, 0, 0))
    bpy.context.active_object.reflmorph.reflector = True
    ball = ((-0.8, 0.0, 0.4), 0.2)
    add_sphere(bpy, "Ball", *ball, (1, 0, 0, 1))
    camera = add_camera(bpy, (2.2, 0.0, 0.45), (0, 0, 0))
    add_volume(bpy, (2.25, 0.0, 0.25), 0.25, (2, 2, 2))
    _build(bpy, tmp_path)
    cache = scn.open_current_cache(bpy.context)
    assert [e["layers"] for e in cache.manifest["locations"]][:4] == [[]] * 4
    size = (256, 192)
    view_proj, eye = camera_matrices(bpy.context.scene, camera, *size, bpy.context.evaluated_depsgraph_get())
    exact = trace_reflection(*pixel_rays(view_proj, eye, *size), ("rect", (0, 0, 0), (0, 0, 1), (1, 0, 0), (0, 1, 0)),
                             [ball]).reshape(size[1], size[0]) == 0
    for path in ("GPU", "CPU"):
        frame = render_camera(bpy.context, cache, size=size, view=ReflectionView(bpy.context, cache, path=path))
        ours = red(frame.colour) & (frame.reflector_ids == 0)
        assert (ours & exact).sum() / (ours | exact).sum() >= 0.8, path
    camera.location.z = 0.1
    bpy.context.view_layer.update()
    frame = render_camera(bpy.context, cache, size=size)
    assert not (red(frame.colour) & (frame.reflector_ids == 0)).any()


@pytest.mark.parametrize("path", ["CPU", "GPU"])
def test_viewports_in_neighbouring_cells_keep_their_cells(two_cells, path):
    """Two viewports whose eyes are in neighbouring cells, redrawn in turn: each keeps its own
    cell (two cells prepared in all, where one state for both re-prepared one every redraw), a
    third viewport in either cell shares it, and each draws what a view of its own draws (a CPU
    one: the two paths draw the same)."""
    bpy, camera = _open(two_cells)
    from addon.blender import scene as scn
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView

    cache = scn.open_current_cache(bpy.context)
    view = ReflectionView(bpy.context, cache, path=path)
    assert view.path == path
    eyes = {"left": np.array([4.75, 0.0, 0.4]), "right": np.array([5.25, 0.0, 0.4])}
    objects = bpy.context.scene.objects
    for _ in range(3):
        for viewport, eye in eyes.items():
            view.items(eye, objects, viewport)
    assert view.scene.cells_prepared == 2
    for _ in range(2):
        for eye in eyes.values():
            view.items(eye, objects)  # a third viewport, in the one cell, then in the other
    assert view.scene.cells_prepared == 2
    view.retain({"left", "right"})  # the third viewport closed
    assert set(view._viewports) == {"left", "right"}
    camera.location = eyes["right"]
    bpy.context.view_layer.update()
    right = render_camera(bpy.context, cache, size=(128, 128), view=view, viewport="right")
    fresh = render_camera(bpy.context, cache, size=(128, 128), view=ReflectionView(bpy.context, cache, path="CPU"))
    assert view.scene.cells_prepared == 2  # the right viewport drew its kept cell
    assert red(right.colour).sum() > 5 and (right.reflector_ids == 0).sum() > 1000
    assert (np.abs(right.colour - fresh.colour).max(axis=2) > 1e-3).mean() < 2e-3


def test_every_shader_reports_exactly_the_inputs_its_batches_fill():
    """Blender versions report different attributes for a declared input that a shader does not
    read (5.3 lists it, 4.5 drops it, 4.2 lists others twice), and a batch must fill every one
    reported: so each shader declares only what it reads, and this is what the batches give it
    (cpu_path, gpu_path, diffuse, renderer, envmap). Every shader the add-on makes is listed."""
    bpy_ready()
    from addon.blender.gpu import envmap, shaders
    from addon.blender.gpu.context import ensure_gpu

    ensure_gpu()
    surface = ["nor", "pos", "uv"]
    filled = {shaders.diffuse: surface, shaders.reflector_id: ["pos"], shaders.mirror: ["pos"],
              shaders.reflected_virtual: ["drop", "nor", "pos", "uv", "world"], shaders.reflected_blend: ["nor", "owner", "pos", "uv"],
              shaders.reflected_morphed: ["corner"], shaders.morph_compute: [], envmap.mirror_shader: ["nor", "pos"]}
    made = {f for module in (shaders, envmap) for f in vars(module).values() if hasattr(f, "cache_info")}
    assert made == set(filled), sorted(f.__name__ for f in made ^ set(filled))
    for make, names in filled.items():
        assert sorted(name for name, _ in make().attrs_info_get()) == names, make.__name__
