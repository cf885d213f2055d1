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


def _brute_force_images(projector, l, X):
    """Every image of points ``X`` in layer ``l``, from all of its rays: texels whose ray passes
    within one ray spacing of the point and nearer than its 8 neighbours' rays (a local
    minimum), off the margin. Returns (point, ci, cj, image) rows."""
    from addon.core import projection

    layer = projector.layers[l]
    plane = projector.rays.planes[projector.rays.plane_index(layer[0], 1)]
    w = plane.valid.shape[0]
    S, R = plane.start.astype(np.float64), plane.direction.astype(np.float64)
    rows = []
    for n, x in enumerate(X):
        t = np.clip(np.einsum("ijk,ijk->ij", x - S, R), 0, plane.length)
        d = np.linalg.norm(S + t[..., None] * R - x, axis=2)
        d = np.where(plane.valid, d, np.inf)
        at = S + t[..., None] * R
        spacing = np.full((w, w), np.inf)
        spacing[:-1] = np.linalg.norm(np.diff(at, axis=0), axis=2)
        pad = np.pad(d, 1, constant_values=np.inf)
        neighbours = np.stack([pad[1 + di:w + 1 + di, 1 + dj:w + 1 + dj] for di in (-1, 0, 1) for dj in (-1, 0, 1)
                               if (di, dj) != (0, 0)])
        inside = np.zeros((w, w), bool)
        inside[2:-2, 2:-2] = True  # not at the map's border, where a minimum may be the border's
        hit = inside & np.isfinite(d) & (d <= neighbours.min(axis=0)) & (d < np.nan_to_num(spacing, nan=np.inf))
        for i, j in zip(*np.nonzero(hit)):
            rows.append((n, i, j))
    if not rows:
        return np.zeros((0, 4))
    rows = np.array(rows)
    sol = projection.newton(projector.patches, [l], X[rows[:, 0]], rows[:, 1:3].astype(np.float32), projector.rays.eye)
    ok = sol.valid & (np.abs(sol.pixel - rows[:, 1:3]).max(axis=1) < 1.5)
    return np.concatenate([rows[ok, :1], sol.pixel[ok], sol.image[ok, None]], axis=1)


def test_both_images_of_a_fold_in_one_chart(tmp_path):
    """A chart's map, with its margin over its neighbours, folds where the mirror's reflection
    does: a point near the caustic has images of both orientations on it. Every image that a
    search over all of a chart's rays finds is projected, in the slot of its orientation, at
    its place (one answer per layer would lose one of each pair)."""
    bowl = _hemisphere_inside()
    box = (np.array([-4.0, -4.0, -2.0]), np.array([4.0, 4.0, 6.0]))
    grid = Grid([0.2, 0.0, 3.8], [0.4, 0.2, 4.0], (2, 2, 2))
    cache = build_cache([bowl], [], grid, BuildSettings(ray_map=128, bounces=1), tmp_path / "bowl.reflmorph", box=box)
    projector = cache.location(0)
    X = np.random.default_rng(7).uniform([-1.0, -1.0, -1.2], [1.0, 1.0, 0.4], (150, 3))
    ours = {p.key: p for p in projector.project(X)}
    found = total = pairs = both = 0
    for l, layer in enumerate(projector.layers):
        truth = _brute_force_images(projector, l, X)
        hit = np.zeros(len(truth), bool)
        for image in (0, 1):
            mine = truth[:, 3] == image
            p = ours[layer, image]
            n = truth[mine, 0].astype(int)
            hit[mine] = p.valid[n] & (np.abs(p.pixel[n] - truth[mine, 1:3]).max(axis=1) < 1.0)
        found += hit.sum()
        total += len(truth)
        # Points with images of both orientations in this layer, and those of them we show twice.
        twice = np.intersect1d(truth[truth[:, 3] == 0, 0], truth[truth[:, 3] == 1, 0])
        pairs += len(twice)
        both += sum(all(hit[(truth[:, 0] == n) & (truth[:, 3] == k)].any() for k in (0, 1)) for n in twice)
    assert total > 100 and pairs >= 10, (total, pairs)
    assert found >= 0.95 * total, (found, total)
    assert both >= 0.9 * pairs, (both, pairs)


def test_mid_cell_morph_shows_the_images_the_eye_sees(tmp_path):
    """Between sampling locations, near the bowl's caustic a point's image exists for some of
    the cell's corners only: blending them alone would show images past the caustic and lose
    some before it. Polished at the eye, the morph shows the images a location placed at the eye
    itself projects, at their place (1080p pixels, 40 degrees): 98.2% of those, and 95.3% of
    what the morph shows is among them, when written (the projection at the eye misses some
    images itself: seeds do not reach every point)."""
    from validation.exact import PixelCamera

    bowl = _hemisphere_inside()
    box = (np.array([-4.0, -4.0, -2.0]), np.array([4.0, 4.0, 6.0]))
    settings = BuildSettings(ray_map=128, bounces=1)
    cache = build_cache([bowl], [], Grid([0.0, 0.0, 3.6], [0.4, 0.4, 4.0], (2, 2, 2)), settings,
                        tmp_path / "bowl.reflmorph", box=box)
    eye = np.array([0.2, 0.2, 3.8])  # the cell's centre: every corner weighs 1/8
    at_eye = build_cache([bowl], [], Grid(eye, eye, (1, 1, 1)), settings, tmp_path / "eye.reflmorph", box=box)
    P = np.random.default_rng(11).uniform([-1.2, -1.2, -1.2], [1.2, 1.2, 0.6], (4_000, 3))
    exact = {p.key: p for p in at_eye.project(P, 0)}
    camera = PixelCamera(eye, np.zeros(3))
    shown = seen = agree = 0
    for p in cache.morph(P, eye):
        e = exact.get(p.key)
        truth = e.valid if e is not None else np.zeros(len(P), bool)
        both = p.valid & truth
        err = camera.error(p.reflection_point[both], e.reflection_point[both]) if both.any() else np.zeros(0)
        shown, seen, agree = shown + p.valid.sum(), seen + truth.sum(), agree + (err <= 0.1).sum()
    assert seen > 2_000
    assert agree >= 0.97 * seen, (agree, seen)  # recall, at a tenth of a pixel
    assert agree >= 0.93 * shown, (agree, shown)  # precision


def test_an_image_on_a_neighbours_margin_is_shown_by_its_own_chart(tmp_path):
    """A chart's margin is its neighbours' own mirror: where one chart's answer lies on its
    margin, on the mirror as another chart's map shows it (the same ray of the same eye, within
    half of projection.CROSS_PIXELS ray spacings), that chart has an image of the point too,
    although its own seeds may not have reached the point (sparse seeds here, one per 16 x 16
    rays: without the search across charts 1.8% lack it, 0.3% with)."""
    from addon.core import projection

    bowl = _hemisphere_inside()
    box = (np.array([-4.0, -4.0, -2.0]), np.array([4.0, 4.0, 6.0]))
    grid = Grid([0.2, 0.0, 3.8], [0.4, 0.2, 4.0], (2, 2, 2))
    settings = BuildSettings(ray_map=128, bounces=1, seed_stride=16)
    cache = build_cache([bowl], [], grid, settings, tmp_path / "bowl.reflmorph", box=box)
    projector = cache.location(0)
    X = np.random.default_rng(13).uniform([-1.4, -1.4, -1.4], [1.4, 1.4, 1.0], (3_000, 3))
    shown = {}
    for p in projector.project(X):
        shown.setdefault(p.layer, []).append(p)
    checked = lacking = 0
    for l, layer in enumerate(projector.layers):
        cam = projector.rays.cameras[layer[0]]
        has = np.logical_or.reduce([p.valid for p in shown[layer]])
        for other in (p for key, ps in shown.items() if key != layer for p in ps):
            rows = np.nonzero(other.valid)[0]
            rows = rows[projector._on_margin(other.pixel[rows], other.layer[0])]
            A = other.reflection_point[rows]
            ci, cj, front = cam.project(A)
            pt = projection.patch_point(projector.patches, l, ci, cj)
            same_ray = rows[front & pt.ok & projection.meets_near(pt, A.T, projection.CROSS_PIXELS / 2)]
            checked += len(same_ray)
            lacking += (~has[same_ray]).sum()
    assert checked > 1_000, checked
    assert lacking <= 0.01 * checked, (lacking, checked)
