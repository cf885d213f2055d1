"""Reflection points against exact answers, in pixels of a 1080p camera (40 degrees vertical)."""

from dataclasses import replace

import numpy as np
import pytest

from addon.core import BuildSettings, Grid, Mesh, build_cache, morph
from addon.core.primitives import quad
from validation.exact import PixelCamera, environment_map_reflection, plane_reflection, sphere_reflection
from validation.scenes import wall_mirror


def _errors(projection, exact, seen, eye, target):
    cam = PixelCamera(eye, target)
    ok = projection.valid & seen
    return cam.error(projection.reflection_point[ok], exact[ok]), ok


def test_sphere_at_sampling_locations(sphere_cache, sphere_scene):
    s = sphere_scene
    P = s.points(40_000)
    for index in (0, 13, 26):
        eye = sphere_cache.grid.locations()[index]
        (proj,) = sphere_cache.project(P, index)
        exact, seen = sphere_reflection(s.centre, s.radius, eye, P)
        err, ok = _errors(proj, exact, seen, eye, s.centre)
        assert ok.sum() >= 0.96 * seen.sum()  # all but the last pixel of the silhouette
        assert (proj.valid & ~seen).sum() <= 0.005 * len(P)  # the extrapolated halo, at the rim
        assert np.median(err) <= 0.08
        assert np.percentile(err, 95) <= 0.25


@pytest.mark.parametrize("eye", [[4.75, -0.25, 0.25], [5.25, 0.25, 0.75], [4.6, -0.1, 0.9]])
def test_sphere_mid_cell(sphere_cache, sphere_scene, eye):
    """The targets: median <= 0.15 px and p95 <= 0.7 px mid-cell; an environment map is far worse."""
    s = sphere_scene
    P = s.points(40_000)
    (proj,) = sphere_cache.morph(P, eye)
    exact, seen = sphere_reflection(s.centre, s.radius, eye, P)
    err, ok = _errors(proj, exact, seen, eye, s.centre)
    assert ok.sum() >= 0.96 * seen.sum()
    assert np.median(err) <= 0.15
    assert np.percentile(err, 95) <= 0.7
    env, env_seen = environment_map_reflection(s.centre, s.radius, eye, P)
    env_err = PixelCamera(eye, s.centre).error(env[ok & env_seen], exact[ok & env_seen])
    assert np.median(env_err) >= 20 * np.median(err)


def test_morph_at_a_location_equals_projection(sphere_cache, sphere_scene):
    P = sphere_scene.points(5_000)
    eye = sphere_cache.grid.locations()[13]
    (m,) = sphere_cache.morph(P, eye)
    (p,) = sphere_cache.project(P, 13)
    assert np.array_equal(m.valid, p.valid)
    # The morph's polish solves again at the eye, in float32 as the projection does: the same
    # answers to float32 round-off (at most a hundredth of a pixel here).
    assert np.allclose(m.reflection_point[m.valid], p.reflection_point[p.valid], atol=5e-5)
    assert np.allclose(m.depth[m.valid], p.depth[p.valid], atol=5e-5)


def test_virtual_point_is_on_the_eye_ray_at_the_path_length(sphere_cache, sphere_scene):
    eye = np.array([4.8, 0.1, 0.4])
    P = sphere_scene.points(3_000)
    (m,) = sphere_cache.morph(P, eye)
    v = m.valid
    A, V = m.reflection_point[v], m.virtual_point[v]
    along = (A - eye) / np.linalg.norm(A - eye, axis=1, keepdims=True)
    assert np.allclose((V - eye) / np.linalg.norm(V - eye, axis=1, keepdims=True), along, atol=1e-9)
    # path length = eye to mirror + mirror to point, within the interpolation's error
    path = np.linalg.norm(A - eye, axis=1) + np.linalg.norm(P[v] - A, axis=1)
    assert np.median(np.abs(m.depth[v] - path)) < 2e-3


def test_planar_mirror(tmp_path):
    mirror = wall_mirror(0.0, 3.0)
    box = (np.array([-0.5, -4.0, -4.0]), np.array([8.0, 4.0, 4.0]))
    grid = Grid([4.5, -0.5, -0.5], [5.5, 0.5, 0.5], (3, 3, 3))
    cache = build_cache([mirror], [], grid, BuildSettings(ray_map=128), tmp_path / "wall.reflmorph", box=box)
    rng = np.random.default_rng(3)
    P = np.column_stack([rng.uniform(0.3, 4.0, 20_000), rng.uniform(-2, 2, 20_000), rng.uniform(-2, 2, 20_000)])
    for eye in ([5.0, 0.0, 0.0], [4.75, 0.25, -0.25], [5.3, -0.4, 0.1]):
        (proj,) = cache.morph(P, eye)
        exact = plane_reflection([0, 0, 0], [1, 0, 0], eye, P)
        seen = np.all(np.abs(exact[:, 1:]) < 3.0 - 1e-6, axis=1)
        err, ok = _errors(proj, exact, seen, eye, [0, 0, 0])
        assert ok.sum() >= 0.99 * seen.sum()
        assert np.percentile(err, 99) <= 0.02  # a plane's rays are exactly bilinear
        image = P * np.array([-1.0, 1.0, 1.0])  # the virtual point is the mirror image
        assert np.allclose(proj.depth[ok], np.linalg.norm(image[ok] - eye, axis=1), atol=1e-4)
        assert np.abs(proj.virtual_point[ok] - image[ok]).max() <= 5e-4


def test_two_facing_mirrors_second_order(tmp_path):
    """Eye between two parallel mirrors: points seen via m1 then m2 land in layer (0, 1)."""
    m1 = wall_mirror(0.0, 2.0, "m1")
    m2 = wall_mirror(6.0, 2.0, "m2")
    m2 = type(m2)(m2.vertices, m2.triangles[:, ::-1], None, "m2")  # facing -x
    box = (np.array([-0.5, -4.0, -4.0]), np.array([6.5, 4.0, 4.0]))
    grid = Grid([3.8, -0.2, -0.2], [4.2, 0.2, 0.2], (2, 2, 2))
    cache = build_cache([m1, m2], [], grid, BuildSettings(ray_map=128, bounces=2), tmp_path / "two.reflmorph", box=box)
    assert (0, 1) in cache.layers and (1, 0) in cache.layers
    rng = np.random.default_rng(5)
    P = np.column_stack([rng.uniform(0.5, 5.5, 20_000), rng.uniform(-1.5, 1.5, 20_000), rng.uniform(-1.5, 1.5, 20_000)])
    eye = np.array([4.1, 0.05, -0.1])
    layers = {p.layer: p for p in cache.morph(P, eye)}
    second = layers[(0, 1)]
    image2 = P + [-12.0, 0, 0]  # across m2 (x = 6), then across m1 (x = 0)
    A1 = eye + (image2 - eye) * ((0 - eye[0]) / (image2[:, 0] - eye[0]))[:, None]
    image1 = P * [-1, 1, 1] + [12.0, 0, 0]  # across m2 only: where m1's reflected ray aims
    A2 = A1 + (image1 - A1) * ((6 - A1[:, 0]) / (image1[:, 0] - A1[:, 0]))[:, None]
    seen = np.all(np.abs(A1[:, 1:]) < 1.98, axis=1) & np.all(np.abs(A2[:, 1:]) < 1.98, axis=1)
    err, ok = _errors(second, A1, seen, eye, [0, 0, 0])
    assert seen.sum() > 1000
    assert ok.sum() >= 0.98 * seen.sum()
    assert np.percentile(err, 99) <= 0.15  # plain trilinear blend: no eye derivative past one bounce
    assert np.allclose(second.depth[ok], np.linalg.norm(image2[ok] - eye, axis=1), atol=1e-2)
    # First order through m1: the mirror image across x = 0, where m1's rays reach the point.
    first = layers[(0,)]
    image = P * [-1, 1, 1]
    A = plane_reflection([0, 0, 0], [1, 0, 0], eye, P)
    seen1 = np.all(np.abs(A[:, 1:]) < 1.98, axis=1)
    err1, ok1 = _errors(first, A, seen1, eye, [0, 0, 0])
    assert ok1.sum() >= 0.98 * seen1.sum() and np.percentile(err1, 99) <= 0.05
    assert np.allclose(first.virtual_point[ok1], image[ok1], atol=1e-3)


def test_no_patch_across_an_occlusion_edge(tmp_path):
    """One reflector of two parallel steps, the near one hiding part of the far one: the rays
    on either side of the near step's edge start a whole unit apart, and a patch between them
    would reflect points from thin air. The steps are two charts (charts.py), each with its own
    map; every valid answer in either lies on a step, exactly, and most points have one."""
    near = quad([0.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.5])
    far = quad([-1.0, 1.0, 0.0], [0.0, 1.5, 0.0], [0.0, 0.0, 1.5])
    steps = Mesh(np.concatenate([near.vertices, far.vertices]),
                 np.concatenate([near.triangles, far.triangles + len(near.vertices)]), None, "steps")
    box = (np.array([-3.0, -6.0, -4.0]), np.array([6.0, 6.0, 4.0]))
    grid = Grid([4.0, -0.2, -0.2], [4.4, 0.2, 0.2], (2, 2, 2))
    cache = build_cache([steps], [], grid, BuildSettings(ray_map=128), tmp_path / "steps.reflmorph", box=box)
    P = np.random.default_rng(3).uniform([0.3, -1.0, -1.0], [4.0, 1.0, 1.0], (100_000, 3))
    eye = cache.grid.locations()[0]
    layers = cache.project(P, 0)
    assert [p.layer for p in layers] == [(0,), (1,)]
    for p in layers:
        A = p.reflection_point[p.valid]
        on_near, on_far = np.abs(A[:, 0]) < 1e-4, np.abs(A[:, 0] + 1) < 1e-4
        assert np.all(on_near | on_far)
        exact = np.where(on_near[:, None], plane_reflection([0, 0, 0], [1, 0, 0], eye, P[p.valid]),
                         plane_reflection([-1, 0, 0], [1, 0, 0], eye, P[p.valid]))
        assert np.abs(A - exact).max() < 1e-3
    assert np.logical_or.reduce([p.valid for p in layers]).sum() > 0.8 * len(P)


def test_blend_keeps_to_one_image(sphere_cache, sphere_scene):
    """Corners that found another image of a point (here: their answers moved far across the
    mirror) count as not seeing it, rather than pulling the blend between the two images; where
    only they see it, the polish at the eye still solves it from their answer, to the point's
    one image."""
    P = sphere_scene.points(5_000)
    eye = np.array([4.8, 0.1, 0.4])
    # The sphere's one layer, its first image (a convex mirror has no other).
    per_corner = [(w, sphere_cache.location(i), ps[0]) for w, i, ps in sphere_cache.static(P).corners(eye)]
    light = range(len(per_corner) - 3, len(per_corner))  # the three lightest corners

    def blend(change):
        return morph.combine([(w, rays, [change(p) if k in light else p]) for k, (w, rays, p) in enumerate(per_corner)],
                             eye, P)[0]

    everyone = blend(lambda p: p)
    moved = blend(lambda p: replace(p, reflection_point=p.reflection_point + [0.0, 0.0, 0.6]))
    unseen = blend(lambda p: replace(p, valid=np.zeros_like(p.valid)))
    assert unseen.valid.sum() > 0.95 * everyone.valid.sum()
    # Where the corners left alone hold most of the weight, the moved ones are outvoted.
    alone = sum(w * p.dense().valid for k, (w, _, p) in enumerate(per_corner) if k not in light)
    both = unseen.valid & (alone >= 0.5 * sum(w for w, _, _ in per_corner))
    assert both.sum() > 0.9 * unseen.valid.sum()
    assert moved.valid[both].all()
    assert np.allclose(moved.virtual_point[both], unseen.virtual_point[both], atol=1e-9)
    only_moved = moved.valid & ~unseen.valid
    assert np.allclose(moved.virtual_point[only_moved], everyone.virtual_point[only_moved], atol=1e-5)
