"""Charts (addon/core/charts.py): convex mirrors stay whole, concave ones are cut so that a point
has at most one image per chart, and every image of a point is found, each exact."""

import numpy as np

from addon.core import BuildSettings, Grid, build_cache, charts, primitives
from addon.core.mesh import Mesh


def _hemisphere_inside(radius=1.5, rings=48, segments=96) -> Mesh:
    """The inside of a hemispherical bowl (centre at the origin, opening up +z), normals inward."""
    theta = np.linspace(np.pi / 2, np.pi, rings)  # from the rim down to the bottom
    profile = np.stack([radius * np.sin(theta), radius * np.cos(theta)], axis=1)[::-1]
    profile[0, 0] = 0.0  # the pole exactly on the axis (the lathe closes it)
    outside = primitives.lathe(profile, segments, name="bowl")
    inward = -outside.corner_normals  # the lathe's normals face away from the axis: flip them
    return Mesh(outside.vertices, outside.triangles[:, ::-1], inward[:, ::-1], "bowl")


def test_convex_mirrors_are_one_chart():
    for mesh in (primitives.uv_sphere(radius=1.0, segments=64, rings=32), primitives.quad([0, 0, 0], [1, 0, 0], [0, 1, 0])):
        (c,) = charts.split([mesh])
        assert c.name == mesh.name and len(c.own) == len(mesh.triangles) and len(c.traced.triangles) == len(mesh.triangles)


def test_a_concave_mirror_is_cut_into_charts_that_cover_it_once():
    bowl = _hemisphere_inside()
    pieces = charts.split([bowl])
    assert 2 <= len(pieces) <= charts.MAX_CHARTS
    own = np.concatenate([c.own for c in pieces])
    assert np.array_equal(np.sort(own), np.arange(len(bowl.triangles)))  # a partition
    normal = bowl.corner_normals.astype(np.float64).mean(axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    for c in pieces:
        assert charts._cone(normal[c.own]) <= charts.MAX_CONE + 1e-9
        # The margin: more triangles traced than owned, the owned ones first.
        assert len(c.traced.triangles) > len(c.own)
        assert np.allclose(c.traced.vertices[c.traced.triangles[: len(c.own)]], bowl.vertices[bowl.triangles[c.own]])
    again = charts.split([Mesh(bowl.vertices, bowl.triangles, bowl.corner_normals, "bowl")])
    assert [c.own.tolist() for c in again] == [c.own.tolist() for c in pieces]  # deterministic


def test_a_bowl_shows_a_point_twice_and_both_images_are_exact(tmp_path):
    """Seen from above, a point inside a concave bowl is reflected by both of its sides: two
    images in two charts, each obeying the law of reflection on the sphere to 1e-3."""
    bowl = _hemisphere_inside()
    box = (np.array([-4.0, -4.0, -2.0]), np.array([4.0, 4.0, 6.0]))
    grid = Grid([0.2, 0.0, 3.8], [0.4, 0.2, 4.0], (2, 2, 2))
    cache = build_cache([bowl], [], grid, BuildSettings(ray_map=128, bounces=1), tmp_path / "bowl.reflmorph", box=box)
    eye = cache.grid.locations()[0]
    P = np.random.default_rng(5).uniform([-0.6, -0.6, -1.1], [0.6, 0.6, -0.5], (2_000, 3))
    layers = cache.project(P, 0)
    images = np.zeros(len(P), np.int64)
    for p in layers:
        A = p.reflection_point[p.valid]
        n = -A / np.linalg.norm(A, axis=1, keepdims=True)  # inward normal of the sphere at A
        d = (A - eye) / np.linalg.norm(A - eye, axis=1, keepdims=True)
        r = d - 2 * np.einsum("ij,ij->i", d, n)[:, None] * n
        to_p = P[p.valid] - A
        miss = np.linalg.norm(to_p - np.einsum("ij,ij->i", to_p, r)[:, None] * r, axis=1)
        assert np.all(miss < 1e-3 * np.linalg.norm(to_p, axis=1) + 1e-3)
        images += p.valid
    # Distinct images: every point inside below the focal sphere is seen at least twice.
    assert np.mean(images >= 2) > 0.8, np.bincount(images)
