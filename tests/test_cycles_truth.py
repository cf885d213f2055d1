"""validation/cycles.py against analytic reflections: the positions Cycles decodes lie on the exact
reflected rays (sphere mirror) and on exact multi-bounce paths (two facing planar mirrors), the mirror
mask is the sphere's silhouette, the object ids name the right objects, and the scene is left as it was."""

import numpy as np
import pytest

from blender_support import add_box, add_camera, add_sphere, bpy_ready, pixel_rays
from validation.shipped import scene_file

pytestmark = pytest.mark.slow  # Cycles renders: make test-slow

SIZE = (128, 128)
BALLS = [("Red", (1.7, -0.6, -0.72), 0.30, (0.8, 0.05, 0.05, 1)),
         ("Green", (-2.0, -1.3, -0.62), 0.40, (0.05, 0.7, 0.1, 1)),
         ("Blue", (0.6, -3.3, -0.77), 0.25, (0.05, 0.1, 0.9, 1))]
FLOOR_Z = -1.02
EYE = (0.0, -4.6, 1.6)
WORLD = (0.2, 0.3, 0.8)
FLOOR_COLOUR = (0.8, 0.4, 0.1, 1)


def _scene():
    """Unit sphere mirror (128 x 80: 20,224 triangles), a floor, three small balls, camera 4.9 away."""
    from addon.blender.versions import node_tree

    bpy = bpy_ready()
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 128, 80)
    mirror.reflmorph.reflector = True
    b = mirror.data.materials[0].node_tree.nodes["Principled BSDF"]
    b.inputs["Metallic"].default_value, b.inputs["Roughness"].default_value = 1.0, 0.0
    add_box(bpy, "Floor", (0, 0, FLOOR_Z - 0.05), (20, 20, 0.1), FLOOR_COLOUR)
    for name, c, r, col in BALLS:
        add_sphere(bpy, name, c, r, col)
    light = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    bpy.context.scene.collection.objects.link(light)
    world = bpy.data.worlds.new("World")
    world.color = WORLD
    node_tree(world).nodes["Background"].inputs["Color"].default_value = (*WORLD, 1)
    bpy.context.scene.world = world
    cam = add_camera(bpy, EYE, (0, 0, 0))
    return bpy, cam


def _state(bpy):
    """What render_positions / render_cycles must leave as it was."""
    scene = bpy.context.scene
    r, cy, vl = scene.render, scene.cycles, bpy.context.view_layer
    mats = {}
    for m in bpy.data.materials:
        nodes = tuple(sorted((n.name, n.type, tuple(tuple(i.default_value) if hasattr(i.default_value, "__len__")
                                                        else i.default_value for i in n.inputs if hasattr(i, "default_value")))
                             for n in m.node_tree.nodes))
        mats[m.name] = (nodes, len(m.node_tree.links), tuple(m.diffuse_color), m.cycles.emission_sampling)
    objects = {ob.name: (ob.pass_index, ob.hide_render, tuple(s.material.name for s in ob.material_slots),
                         tuple(s.link for s in ob.material_slots)) for ob in scene.objects}
    settings = (r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.filepath, r.film_transparent,
                getattr(r.image_settings, "media_type", None), r.image_settings.file_format, r.image_settings.color_depth,
                cy.samples, cy.pixel_filter_type, cy.filter_width, cy.sample_clamp_indirect, cy.glossy_bounces,
                cy.caustics_reflective, scene.view_settings.view_transform, scene.view_settings.look,
                vl.material_override, vl.world_override, vl.use_pass_object_index, vl.use_pass_position,
                scene.camera.name, scene.world.name)
    return mats, objects, settings, len(bpy.data.materials), len(bpy.data.worlds)


@pytest.fixture(scope="module")
def sphere_truth():
    from addon.blender.render import camera_matrices
    from addon.blender.groundtruth import render_positions

    bpy, cam = _scene()
    before = _state(bpy)
    frame = render_positions(bpy.context.scene, size=SIZE)
    after = _state(bpy)
    view_proj, eye = camera_matrices(bpy.context.scene, cam, *SIZE, bpy.context.evaluated_depsgraph_get())
    o, d = pixel_rays(view_proj, eye, *SIZE)
    return frame, o.reshape(SIZE[1], SIZE[0], 3), d.reshape(SIZE[1], SIZE[0], 3), before, after


def _sphere_hit(o, d):
    b = np.sum(d * o, axis=-1)
    disc = b * b - (np.sum(o * o, axis=-1) - 1.0)
    return np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.nan)


def _line_distance(p, origin, direction):
    v = p - origin
    t = np.maximum(np.sum(v * direction, axis=-1), 0.0)
    return np.linalg.norm(v - t[..., None] * direction, axis=-1)


def test_frame_layout(sphere_truth):
    frame = sphere_truth[0]
    w, h = SIZE
    assert frame.position.shape == (h, w, 3) and frame.position.dtype == np.float32
    assert frame.mirror.shape == (h, w) and frame.mirror.dtype == bool
    assert frame.object_index.shape == (h, w)
    assert sorted(frame.objects) == ["Blue", "Floor", "Green", "Red"]
    seen = frame.object_index >= 0
    assert np.all(np.isfinite(frame.position[seen])) and np.all(np.isnan(frame.position[~seen]))
    assert np.all(frame.object_index >= -1) and np.all(frame.object_index < len(frame.objects))
    # negative coordinates survive: the floor lies at z = -1.02, much of it at x, y < 0
    floor = frame.object_index == frame.objects.index("Floor")
    assert np.median(frame.position[floor][:, 2]) == pytest.approx(FLOOR_Z, abs=1e-5)
    assert frame.position[floor][:, 0].min() < -1 and frame.position[floor][:, 1].min() < -1


def test_mirror_mask_is_the_silhouette(sphere_truth):
    frame, o, d = sphere_truth[:3]
    analytic = np.isfinite(_sphere_hit(o, d))
    assert analytic.sum() > 1000
    assert np.mean(frame.mirror == analytic) >= 0.99
    assert np.sum(frame.mirror != analytic) <= 0.03 * analytic.sum()  # only at the silhouette's facets


def test_reflected_points_lie_on_the_exact_reflected_rays(sphere_truth):
    frame, o, d = sphere_truth[:3]
    t = _sphere_hit(o, d)
    sel = frame.mirror & np.isfinite(t) & (frame.object_index >= 0)
    assert sel.sum() > 500
    s = o[sel] + t[sel, None] * d[sel]  # unit sphere at the origin: the normal is s
    r = d[sel] - 2 * np.sum(d[sel] * s, axis=1, keepdims=True) * s
    err = _line_distance(frame.position[sel], s, r)
    assert np.median(err) < 0.01
    assert np.percentile(err, 90) < 0.05
    # every small ball shows up in the mirror, and its id names the surface the point is on
    for name, c, radius, _ in BALLS:
        k = frame.objects.index(name)
        on = sel & (frame.object_index == k)
        assert on.sum() >= 3, name
        assert np.all(np.abs(np.linalg.norm(frame.position[on] - c, axis=1) - radius) < 0.01), name


def test_direct_points_lie_on_the_primary_rays(sphere_truth):
    frame, o, d = sphere_truth[:3]
    sel = ~frame.mirror & (frame.object_index >= 0)
    assert sel.sum() > 1000
    err = _line_distance(frame.position[sel], o[sel], d[sel])
    assert np.median(err) < 1e-3 and np.percentile(err, 99) < 1e-2
    for name, c, radius, _ in BALLS:
        on = sel & (frame.object_index == frame.objects.index(name))
        assert np.all(np.abs(np.linalg.norm(frame.position[on] - c, axis=1) - radius) < 0.01), name
    # the surface pass: the first hit, on the sphere for mirror pixels
    m = frame.mirror
    assert np.median(np.abs(np.linalg.norm(frame.surface[m], axis=1) - 1.0)) < 2e-3


def test_the_scene_is_left_unchanged(sphere_truth):
    before, after = sphere_truth[3:]
    assert after == before


def test_render_cycles_rows_bottom_up_and_restores():
    from addon.blender.groundtruth import render_cycles

    bpy, _ = _scene()
    before = _state(bpy)
    img = render_cycles(bpy.context.scene, size=(48, 32), samples=4)
    assert _state(bpy) == before
    assert img.shape == (32, 48, 4) and img.dtype == np.float32 and np.all(np.isfinite(img))
    top, bottom = img[-1, :, :3].mean(axis=0), img[0, :, :3].mean(axis=0)
    assert top == pytest.approx(WORLD, abs=0.02)  # the sky at the top row
    assert bottom[0] > 1.5 * bottom[2] and bottom[0] > 0.05  # the orange floor at the bottom row


# -- two facing planar mirrors (sample_scenes/two_mirrors.blend): exact multi-bounce paths -------

def _trace_two_mirrors(mirrors, o, d, bounces=8):
    """Polylines through planar rectangular mirrors: a list of (start, direction) per bounce, NaN where
    the path ended. ``mirrors`` are (centre, normal, u half-axis, v half-axis)."""
    segments = [(o.copy(), d.copy())]
    p, r = o.copy(), d.copy()
    alive = np.ones(len(o), bool)
    for _ in range(bounces):
        best_t = np.full(len(o), np.inf)
        best_n = np.zeros_like(o)
        for c, n, u, v in mirrors:
            denom = r @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((c - p) @ n) / denom
            q = p + t[:, None] * r
            inside = (np.abs((q - c) @ u) <= u @ u) & (np.abs((q - c) @ v) <= v @ v) & (t > 1e-6)
            take = alive & inside & (t < best_t)
            best_t[take] = t[take]
            best_n[take] = n
        alive &= np.isfinite(best_t)
        if not alive.any():
            break
        p = np.where(alive[:, None], p + np.where(np.isfinite(best_t), best_t, 0)[:, None] * r, np.nan)
        r = np.where(alive[:, None], r - 2 * np.sum(r * best_n, axis=1, keepdims=True) * best_n, np.nan)
        segments.append((p.copy(), r.copy()))
    return segments


def test_two_planar_mirrors_multi_bounce():
    from addon.blender import scene as scn
    from addon.blender.render import camera_matrices
    from addon.blender.groundtruth import render_positions

    bpy = bpy_ready()
    bpy.ops.wm.open_mainfile(filepath=str(scene_file("two_mirrors")))
    scene = bpy.context.scene
    size = (160, 90)
    frame = render_positions(scene, size=size)
    view_proj, eye = camera_matrices(scene, scene.camera, *size, bpy.context.evaluated_depsgraph_get())
    o, d = pixel_rays(view_proj, eye, *size)
    mirrors = []
    for ob in scn.reflector_objects(bpy.context):
        m = np.array(ob.matrix_world)
        v = np.array([tuple(x.co) for x in ob.data.vertices]) @ m[:3, :3].T + m[:3, 3]
        c = v.mean(axis=0)
        n = np.cross(v[1] - v[0], v[3] - v[0])
        mirrors.append((c, n / np.linalg.norm(n), (v[1] - v[0]) / 2, (v[3] - v[0]) / 2))
    segments = _trace_two_mirrors(mirrors, o, d)
    pos = frame.position.reshape(-1, 3)
    seen = frame.mirror.ravel() & (frame.object_index.ravel() >= 0)
    assert seen.sum() > 1000
    # the distance to each segment of the exact path; the decoded point is on one of the reflected ones
    dist = np.stack([np.where(np.isfinite(s[:, 0]), _line_distance(pos, s, r), np.inf) for s, r in segments[1:]], axis=1)
    best = np.argmin(dist, axis=1)
    err = dist[np.arange(len(pos)), best][seen]
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 1e-2
    assert np.sum(best[seen] >= 1) > 200  # seen after two or more reflections
    # the mirror mask: the pixels whose primary ray hits a mirror rectangle, unless an object is in front
    analytic = np.isfinite(segments[1][0][:, 0])
    mask = frame.mirror.ravel()
    assert np.mean(mask <= analytic) >= 0.995
    hidden = analytic & ~mask
    to_mirror = np.linalg.norm(segments[1][0][hidden] - o[hidden], axis=1)
    to_object = np.linalg.norm(pos[hidden] - o[hidden], axis=1)
    assert np.mean(to_object < to_mirror + 1e-3) >= 0.99
