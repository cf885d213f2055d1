"""Editing a scene while its reflections are live touches only what was edited: a moved static
object is drawn as moving until it settles, then static again (the others untouched); objects
added or deleted come and go alone; an eye entering a cell not prepared yet keeps the cell it
was in until the new one is ready, instead of waiting for it."""

import time

import numpy as np
import pytest

from blender_support import add_sphere, add_two_cell_scene, bpy_ready, material, red

BALL = ((1.6, -1.5, 0.6), 0.2)
SIZE = (256, 256)


@pytest.fixture(scope="module")
def edit_scene(tmp_path_factory):
    """The sphere mirror, a red ball and a grey floor; two cells along x, the camera in the first."""
    bpy = bpy_ready()
    add_two_cell_scene(bpy, BALL, 4.75)
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0, 0, -1.05))
    bpy.context.active_object.data.materials.append(material(bpy, "grey", (0.5, 0.5, 0.5, 1)))
    bpy.context.scene.reflmorph.ray_map = 128
    path = tmp_path_factory.mktemp("edits") / "edits.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    return path


def _open(path):
    bpy = bpy_ready()
    bpy.ops.wm.open_mainfile(filepath=str(path))
    from addon.blender import scene as scn

    return bpy, scn.open_current_cache(bpy.context)


def _frame(bpy, cache, view):
    from addon.blender.render import render_camera

    return render_camera(bpy.context, cache, size=SIZE, view=view).colour


def _settle(bpy, view, timeout=120.0):
    """Poll as the live overlay does, past the settling time, until no work remains."""
    from addon.blender.view import SETTLE_SECONDS

    later = time.monotonic() + SETTLE_SECONDS + 1
    deadline = time.monotonic() + timeout
    while view.poll(bpy.context, now=later):
        assert time.monotonic() < deadline
        view.cache.wait_background(timeout)
        _frame(bpy, view.cache, view)  # a viewport draws the settled part
        time.sleep(0.05)


def _differs(a, b) -> float:
    return float((np.abs(a - b).max(axis=2) > 1e-3).mean())


@pytest.mark.parametrize("path", ["CPU", "GPU"])
def test_a_moved_static_object_is_drawn_moving_then_static_again(edit_scene, path):
    bpy, cache = _open(edit_scene)
    from addon.blender.view import ReflectionView

    view = ReflectionView(bpy.context, cache, path=path)
    before = _frame(bpy, cache, view)
    floor = view.static["Plane"]
    floor_part = view.scene.parts["Plane"] if path == "CPU" else view.scene.static["Plane"]
    ball = bpy.context.scene.objects["Ball"]
    ball.location.y += 0.4
    bpy.context.view_layer.update()
    view.edit(bpy.context, {"Ball": False})
    assert "Ball" not in view.static and "Ball" in view.scene.moving  # drawn as moving meanwhile
    moved = ReflectionView(bpy.context, cache, path=path)
    truth = _frame(bpy, cache, moved)
    dragging = _frame(bpy, cache, view)
    assert _differs(before, truth) > 1e-3  # the ball's reflection did move
    # While it moves, its refined triangles follow its matrix: the image of a fresh view.
    assert red(dragging).sum() > 30 and _differs(dragging, truth) < 2e-3
    _settle(bpy, view)
    assert "Ball" in view.static and "Ball" not in view.scene.moving
    assert _differs(_frame(bpy, cache, view), truth) < 1e-3
    # Moved again right after it settled: its static part goes again, whatever was kept of it.
    view.edit(bpy.context, {"Ball": False})
    assert "Ball" not in view.static and "Ball" in view.scene.moving
    later = time.monotonic() + 1
    view.poll(bpy.context, now=later)  # settling: refined again, drawn static once ready
    view._edited["Ball"].refining.result(120)
    view.poll(bpy.context, now=later)
    # Static again; on the CPU path also still moving until a viewport has planned its cell,
    # the GPU path draws it static from the next frame on.
    assert "Ball" in view.static and ("Ball" in view.scene.moving) == (path == "CPU")
    view.edit(bpy.context, {"Ball": False})
    assert "Ball" not in view.static and "Ball" in view.scene.moving
    _settle(bpy, view)
    assert _differs(_frame(bpy, cache, view), truth) < 1e-3
    # The floor was not touched: its refinement and its projections are the ones made before.
    assert view.static["Plane"] is floor
    assert (view.scene.parts["Plane"] if path == "CPU" else view.scene.static["Plane"]) is floor_part


def test_objects_added_and_deleted_come_and_go_alone(edit_scene):
    bpy, cache = _open(edit_scene)
    from addon.blender.view import ReflectionView

    view = ReflectionView(bpy.context, cache, path="CPU")
    floor_part = view.scene.parts["Plane"]
    bpy.data.objects.remove(bpy.context.scene.objects["Ball"])
    bpy.context.view_layer.update()
    view.sync(bpy.context)
    assert "Ball" not in view.static and "Ball" not in view.scene.parts
    assert red(_frame(bpy, cache, view)).sum() == 0
    add_sphere(bpy, "Ball 2", *BALL, (1, 0, 0, 1), 48, 24)
    bpy.context.view_layer.update()
    view.sync(bpy.context)
    _settle(bpy, view)
    assert "Ball 2" in view.static and view.scene.parts["Plane"] is floor_part
    fresh = ReflectionView(bpy.context, cache, path="CPU")
    assert fresh.refined["Ball 2"].reused  # kept beside the cache by the first view
    assert _differs(_frame(bpy, cache, view), _frame(bpy, cache, fresh)) < 1e-3


def test_a_viewports_start_waits_for_no_refinement(edit_scene):
    """A viewport's view (no waiting) starts with no static object, refines them in the
    background and draws them as they come: settled, it holds what a waiting view holds and
    draws its frame. (The sphere is seen in no reflection: it has no portal to refine.)"""
    bpy, cache = _open(edit_scene)
    from addon.blender.view import PORTALS, ReflectionView

    waited = ReflectionView(bpy.context, cache, path="CPU")
    view = ReflectionView(bpy.context, cache, path="CPU", wait=False)
    assert cache.portals == [] and PORTALS not in waited.static
    assert set(view._refining) == set(waited.refined) == {"Ball", "Plane"} and view.static == {}
    assert "refining 2 static parts" in view.description
    _settle(bpy, view)
    assert set(view.static) == set(waited.static) and set(view.refined) == set(waited.refined)
    for key, part in waited.static.items():
        assert np.array_equal(view.static[key].mesh.triangles, part.mesh.triangles), key
        assert np.allclose(view.static[key].mesh.positions, part.mesh.positions), key
    assert _differs(_frame(bpy, cache, view), _frame(bpy, cache, waited)) < 1e-3


def _drawn_whole(bpy, view, cache, eye, objects, frames: int = 200) -> tuple[list, list]:
    """A viewport's frames at ``eye``, the background's work done between them, until it draws
    the eye's cell whole: each frame's count of draw items and the cell it drew. Until then the
    view has work left (the overlay redraws), and some frames its uploads (it redraws at once)."""
    path = view.viewport("viewport")
    drawn, cells, uploading = [], [], []
    for _ in range(frames):
        drawn.append(len(view.items(eye, objects, "viewport", wait=False)))
        cells.append(None if path._cell is None else path._cell.key)
        if path.settled(eye):
            assert any(uploading) and not view.uploading()  # the overlay redrew at once meanwhile
            return drawn, cells
        assert view.poll(bpy.context)
        cache.wait_background(120)
        uploading.append(view.uploading())
    raise AssertionError(f"the cell was not drawn whole in {frames} frames")


@pytest.mark.parametrize("path", ["CPU", "GPU"])
def test_a_cell_change_does_not_hold_the_viewports_frames(edit_scene, path, monkeypatch):
    """A viewport (no waiting), here with no upload budget (a texture or a piece a frame) and,
    on the CPU path, parts cut into pieces of 97 triangles: its first frame draws nothing rather
    than wait; a jump into a cell whose data are not at hand keeps drawing the cell it was in,
    whole, while the background packs the new cell and each frame makes one of its textures or
    pieces; then it draws what a render waiting for the cell draws with whole parts. A viewport
    closed while it waits leaves no work behind."""
    bpy, cache = _open(edit_scene)
    from addon.blender.gpu import cpu_path, textures
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView
    from addon.core.gpu_data import GpuLocations

    here, there = np.array([4.75, 0.0, 0.4]), np.array([5.3, 0.0, 0.4])
    camera = bpy.context.scene.camera
    camera.location = there
    bpy.context.view_layer.update()
    view = ReflectionView(bpy.context, cache, path=path)
    if view.path != path:
        pytest.skip("no compute shaders here")
    fresh = render_camera(bpy.context, cache, size=SIZE, view=ReflectionView(bpy.context, cache, path=path))
    monkeypatch.setattr(textures, "UPLOAD_BUDGET_S", 0.0)
    monkeypatch.setattr(cpu_path, "PIECE_TRIANGLES", 97)
    objects = bpy.context.scene.objects
    assert view.items(here, objects, "viewport", wait=False) == [] and view.poll(bpy.context)
    drawn, _ = _drawn_whole(bpy, view, cache, here, objects)
    assert len(drawn) >= (12 if path == "CPU" else 3) and drawn[-1] > 0  # the data, then a texture or piece a frame
    cache.wait_background(120)  # the neighbours' data, made ahead of the eye: forgotten below
    if path == "GPU":
        view.scene.locations = GpuLocations(cache, cache.resident)
    jumped, cells = _drawn_whole(bpy, view, cache, there, objects)
    assert len(jumped) >= 3 and set(cells[:-1]) == {cache.locate(here).cell}  # the old cell stands in,
    assert set(jumped[:-1]) == {drawn[-1]}  # whole
    assert not view.scene.pending()
    settled = render_camera(bpy.context, cache, size=SIZE, view=view, viewport="viewport")
    assert red(settled.colour).sum() > 5
    assert _differs(settled.colour, fresh.colour) < 1e-3
    closed = ReflectionView(bpy.context, cache, path=path)
    assert closed.items(here, objects, "viewport", wait=False) == [] and closed.poll(bpy.context)
    closed.retain(set())
    cache.wait_background(120)
    assert not closed.poll(bpy.context)


def test_a_moving_object_is_refined_once_over_two_starts(edit_scene, monkeypatch):
    """A moving object's refinement, made where it stands, is kept like a static one's: the next
    start with the object there refines nothing and draws the same frame."""
    bpy, cache = _open(edit_scene)
    from addon.blender.view import ReflectionView
    from addon.core import refinement

    bpy.context.scene.objects["Ball"].reflmorph.dynamic = True
    refined = []
    refine = refinement.refine  # what kept refinements and those made anew both call
    monkeypatch.setattr(refinement, "refine", lambda cache, mesh, *a: refined.append(len(mesh.triangles))
                        or refine(cache, mesh, *a))
    first = ReflectionView(bpy.context, cache, path="CPU")
    assert "Ball" in first.moving_geometry and refined  # the ball, at least, refined by this start
    refined.clear()
    again = ReflectionView(bpy.context, cache, path="CPU")
    assert refined == []
    ball = (first.moving_geometry["Ball"].mesh, again.moving_geometry["Ball"].mesh)
    assert np.array_equal(ball[0].triangles, ball[1].triangles) and np.allclose(ball[0].positions, ball[1].positions)
    frame = _frame(bpy, cache, first)
    assert red(frame).sum() > 0 and _differs(frame, _frame(bpy, cache, again)) < 1e-3
