"""The offscreen drawing path against exact ray tracing: a small red ball reflected in a sphere
and in a planar mirror lands where the exact reflection puts it (512 x 512), only on the mirror,
and an object in front of the mirror hides it."""

import numpy as np

from blender_support import add_box, add_camera, add_sphere, add_volume, bpy_ready, pixel_rays, red
from validation.exact import trace_reflection

SIZE = (512, 512)
BALL = ((1.6, -1.5, 0.6), 0.2)


def _render(bpy, tmp_path):
    from addon.blender import scene as scn
    from addon.blender.render import camera_matrices, render_camera
    from addon.core import load_cache

    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "render.blend"))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    frame = render_camera(bpy.context, load_cache(scn.cache_path()), size=SIZE)
    view_proj, eye = camera_matrices(bpy.context.scene, bpy.context.scene.camera, *SIZE,
                                     bpy.context.evaluated_depsgraph_get())
    return frame, pixel_rays(view_proj, eye, *SIZE)


def _sphere_scene(bpy):
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 128, 64)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *BALL, (1, 0, 0, 1), 48, 24)
    add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (2, 2, 2))  # the camera is mid-cell: a real morph


def _centroid(mask):
    y, x = np.nonzero(mask)
    return np.array([x.mean(), y.mean()])


def _check_ball(frame, rays, mirror):
    exact = trace_reflection(*rays, mirror, [BALL]).reshape(SIZE[1], SIZE[0]) == 0
    ours = red(frame.colour)
    assert exact.sum() > 150  # the reflection covers a real area
    assert np.linalg.norm(_centroid(ours) - _centroid(exact)) <= 2.0
    overlap = (ours & exact).sum() / (ours | exact).sum()
    assert overlap >= 0.8
    assert np.all(frame.reflector_ids[ours] == 0)  # red only on the mirror (the ball is out of view)


def test_sphere_mirror(tmp_path):
    bpy = bpy_ready()
    _sphere_scene(bpy)
    frame, rays = _render(bpy, tmp_path)
    _check_ball(frame, rays, ("sphere", (0, 0, 0), 1.0))


def test_planar_mirror(tmp_path):
    bpy = bpy_ready()
    bpy.ops.mesh.primitive_plane_add(size=3.0, location=(0, 0, 0), rotation=(0, np.pi / 2, 0))
    mirror = bpy.context.active_object
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *BALL, (1, 0, 0, 1))
    add_camera(bpy, (5.0, 0.3, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.3, 0.4), 0.25, (2, 2, 2))
    frame, rays = _render(bpy, tmp_path)
    _check_ball(frame, rays, ("rect", (0, 0, 0), (1, 0, 0), (0, 0, 1.5), (0, 1.5, 0)))


def test_an_object_in_front_hides_the_reflection(tmp_path):
    bpy = bpy_ready()
    _sphere_scene(bpy)
    from validation.exact import sphere_reflection

    (A,), _ = sphere_reflection((0, 0, 0), 1.0, (5.0, 0.0, 0.4), np.array([BALL[0]]))
    eye = np.array([5.0, 0.0, 0.4])
    add_box(bpy, "Screen", tuple(eye + 0.35 * (A - eye)), (0.05, 0.4, 0.4), (0, 1, 0, 1))
    frame, rays = _render(bpy, tmp_path)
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
    frame, rays = _render(bpy, tmp_path)
    ours = red(frame.colour)
    # Exact: the ball in the near mirror (x = 0), and its image across the far one (x = 6) in it.
    near = ("rect", (0, 0, 0), (1, 0, 0), (0, 0, 1.5), (0, 1.5, 0))
    first = trace_reflection(*rays, near, [((3.0, -0.9, 0.5), 0.2)])
    second = trace_reflection(*rays, near, [((9.0, -0.9, 0.5), 0.2)])
    exact = ((first == 0) | (second == 0)).reshape(SIZE[1], SIZE[0])
    assert (second == 0).sum() > 30
    overlap = (ours & exact).sum() / (ours | exact).sum()
    assert overlap >= 0.75


def test_cell_planned_ahead_draws_as_one_planned_on_entry(tmp_path):
    """CPU path: a cell prepared in the background while the camera dollies towards it draws
    the same image as a view that prepares it on entry."""
    bpy = bpy_ready()
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 128, 64)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *BALL, (1, 0, 0, 1), 48, 24)
    camera = add_camera(bpy, (4.7, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (3, 2, 2)).scale = (0.5, 0.25, 0.25)  # two cells along x
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "dolly.blend"))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    from addon.blender import scene as scn
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView

    cache = scn.open_current_cache(bpy.context)
    dolly = ReflectionView(bpy.context, cache, path="CPU")
    for x in (4.7, 4.75, 4.8):
        camera.location.x = x
        bpy.context.view_layer.update()
        render_camera(bpy.context, cache, size=(128, 128), view=dolly)
    assert len(dolly.static._planned) == 1  # the next cell along x
    cache.wait_background(60)
    camera.location.x = 5.3
    bpy.context.view_layer.update()
    planned = render_camera(bpy.context, cache, size=(256, 256), view=dolly)
    fresh = render_camera(bpy.context, cache, size=(256, 256), view=ReflectionView(bpy.context, cache, path="CPU"))
    assert red(planned.colour).sum() > 50  # the ball's reflection
    assert (np.abs(planned.colour - fresh.colour).max(axis=2) > 1e-3).mean() < 1e-3


def test_every_shader_reports_exactly_the_inputs_its_batches_fill():
    """Blender versions report different attributes for a declared input that a shader does not
    read (5.3 lists it, 4.5 drops it, 4.2 lists others twice), and a batch must fill every one
    reported: so each shader declares only what it reads, and this is what the batches give it."""
    bpy_ready()
    from addon.blender.gpu import envmap, gpu_morph, shaders
    from addon.blender.gpu.context import ensure_gpu

    ensure_gpu()
    surface = ["nor", "pos", "uv"]
    filled = {shaders.diffuse: surface, shaders.reflector_id: ["pos"], shaders.mirror: ["pos"],
              shaders.reflected_virtual: ["drop", "nor", "pos", "uv", "world"], shaders.reflected_blend: surface,
              envmap.mirror_shader: ["nor", "pos"], gpu_morph.draw_shader: ["slot"]}
    for make, names in filled.items():
        assert sorted(name for name, _ in make().attrs_info_get()) == names, make.__name__
