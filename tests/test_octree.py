"""The ray octree: leaf lookup and closest seed segment against brute force."""

import numpy as np

from addon.core.octree import RayOctree
from addon.core.paths import trace_location
from addon.core.projection import LocationProjector
from addon.core.tracing import Tracer
from validation.exact import sphere_reflection


def _location(scene, eye, size=128):
    m = scene.mirror()
    rays = trace_location(np.asarray(eye), [m], [Tracer([m])], Tracer([m]), scene.box, size, 1)
    return rays, RayOctree.build(rays, scene.box, 8, 5, 3, 12)


def test_closest_seed_equals_brute_force(sphere_scene):
    rays, octree = _location(sphere_scene, [5.0, 0.3, 0.8])
    proj = LocationProjector(rays, octree)
    rng = np.random.default_rng(0)
    lo, hi = sphere_scene.box
    P = np.concatenate([rng.uniform(lo, hi, (20_000, 3)), sphere_scene.points(20_000)])
    seed, dist = proj.closest_seeds(P, 0)
    # Brute force over every seed segment of the location.
    S, L, R = proj.seed_table[0:3].T, proj.seed_table[3], proj.seed_table[4:7].T
    r0, r1 = octree.tubes[:, 0], octree.tubes[:, 1]
    best = np.empty(len(P), np.int64)
    best_d = np.empty(len(P))
    best_r = np.empty(len(P))
    for a in range(0, len(P), 2000):
        w = P[a:a + 2000, None, :] - S[None]
        t = np.clip(np.einsum("nsd,sd->ns", w, R), 0, L)
        d = np.linalg.norm(w - t[..., None] * R[None], axis=2)
        k = d.argmin(axis=1)
        best[a:a + 2000] = k
        best_d[a:a + 2000] = d[np.arange(len(k)), k]
        best_r[a:a + 2000] = r0[k] + r1[k] * t[np.arange(len(k)), k]
    within = best_d <= best_r  # the point is inside its closest seed's tolerance tube
    assert within.sum() > 5_000
    same = (seed[within] == best[within]) | np.isclose(dist[within], best_d[within], rtol=0, atol=1e-6)
    assert same.all()
    # Whatever the octree answers is a real seed at the distance it reports.
    found = seed >= 0
    assert np.all(dist[found] >= best_d[found] - 1e-6)


def test_octree_stats_and_lookup(sphere_scene):
    rays, octree = _location(sphere_scene, [5.0, 0.0, 0.5], size=256)
    st = octree.stats()
    assert st["leaves"] > 1000 and st["rays_per_leaf_avg"] < 20 and st["max_depth"] >= 5
    assert st["bytes"] < 1_000_000
    lo, hi = sphere_scene.box
    assert np.all(octree.locate(np.array([lo - 1, hi + 1])) == -1)  # outside the box: no leaf
    P = sphere_scene.points(5000)
    _, seen = sphere_reflection(sphere_scene.centre, sphere_scene.radius, [5.0, 0.0, 0.5], P)
    assert (octree.locate(P[seen]) >= 0).mean() > 0.999  # a point the mirror shows has a leaf


def test_octree_round_trip(sphere_scene):
    rays, octree = _location(sphere_scene, [5.0, 0.0, 0.5])
    again = RayOctree.from_arrays(octree.to_arrays())
    P = sphere_scene.points(2000)
    assert np.array_equal(again.locate(P), octree.locate(P))


def test_each_leaf_box_holds_the_points_located_in_that_leaf(sphere_scene):
    _, octree = _location(sphere_scene, [5.0, 0.3, 0.8])
    lo, size = octree.leaf_boxes()
    points = np.random.default_rng(0).uniform(*sphere_scene.box, (20000, 3))
    leaf = octree.locate(points)
    has = leaf >= 0
    assert has.mean() > 0.1
    inside = (points[has] >= lo[leaf[has]] - 1e-9) & (points[has] <= lo[leaf[has]] + size[leaf[has]] + 1e-9)
    assert inside.all()
    # A leaf's centre is located in that leaf.
    assert np.array_equal(octree.locate(lo + size / 2), np.arange(len(lo)))
