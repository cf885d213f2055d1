"""Subdividing reflected geometry: conforming splits, attributes carried, limits met."""

import numpy as np

from addon.core.subdivision import BOUNDARY_PIXELS, EDGE_PIXELS, ReflectedMesh, chunked, straddling, subdivide


def _one(spacing):
    """Views of one probe and layer: a plane map at ``spacing(p)`` world units per ray, NaN
    (unseen) where the spacing is infinite."""
    def views(p, attributes):
        s = np.asarray(spacing(p), float)
        s = np.where(np.isfinite(s), s, np.nan)
        return np.where(np.isfinite(s), 0, -1)[:, None], (p[:, :2] / s[:, None])[:, None, :], s[:, None]
    return views


def _edges(T):
    e = np.sort(T[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return e


def test_subdivision_is_watertight_and_meets_the_limit():
    # A floor of two triangles, limit shrinking towards one corner (like a mirror's footprint).
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0.0]])
    T = np.array([[0, 1, 2], [0, 2, 3]])
    colour = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    # The rays' spacing shrinks towards the origin: 1/16 there, 1/2 at the far corner, so an
    # edge of EDGE_PIXELS rays is 0.5 long there and 4 at the far corner.
    spacing = lambda p: (0.5 + 3.5 * np.linalg.norm(p, axis=1) / 14.15) / EDGE_PIXELS  # noqa: E731
    out = subdivide(ReflectedMesh(P, T, {"colour": colour}), _one(spacing), max_edge=4.0)
    assert len(out.triangles) > 50
    e = _edges(out.triangles)
    span = np.abs(out.positions[e[:, 0], :2] / spacing(out.positions[e[:, 0]])[:, None]
                  - out.positions[e[:, 1], :2] / spacing(out.positions[e[:, 1]])[:, None]).max(axis=1)
    assert np.all(span <= EDGE_PIXELS * np.sqrt(2) + 1e-9)
    # Watertight: every interior edge is shared by exactly two triangles, the border by one.
    _, counts = np.unique(e[:, 0] * len(out.positions) + e[:, 1], return_counts=True)
    assert set(counts.tolist()) <= {1, 2}
    # Area and winding preserved.
    a = out.positions[out.triangles]
    n = np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0])
    assert np.all(n[:, 2] > 0) and np.isclose(n[:, 2].sum() / 2, 100.0)
    # Attributes are interpolated linearly along the split edges.
    assert np.allclose(out.attributes["colour"][:4], colour)
    assert np.all((out.attributes["colour"] >= 0) & (out.attributes["colour"] <= 1))


def test_nothing_seen_nothing_split():
    P = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0.0]])
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2]])), _one(lambda p: np.full(len(p), np.inf)), max_edge=np.inf)
    assert len(out.triangles) == 1


def test_a_seen_patch_inside_an_unseen_triangle_is_found():
    """Only a disc in the middle of a big triangle is seen: refinement still reaches it."""
    P = np.array([[-10, -10, 0], [10, -10, 0], [0, 12, 0.0]])
    seen = lambda p: np.where(np.linalg.norm(p, axis=1) < 1.5, 0.05, np.inf)  # noqa: E731
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2]])), _one(seen), max_edge=2.0)
    inside = np.linalg.norm(out.positions, axis=1) < 1.5
    assert inside.sum() > 20


def test_straddling_triangles():
    T = np.array([[0, 1, 2], [1, 2, 3]])
    pix = np.array([[10, 10], [12, 10], [10, 13], [120, 40.0]])
    assert straddling(T, pix).tolist() == [False, True]
    pix[3] = np.nan
    assert straddling(T, pix).tolist() == [False, False]
    pix[1] = [200, 10]  # an unknown vertex is skipped, the other two still compared
    assert straddling(T, pix).tolist() == [True, True]
    assert straddling(T[:0], pix).tolist() == []


def test_labels_follow_their_triangles():
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0.0]])
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2], [0, 2, 3]]), labels=np.array([7, 3])),
                    _one(lambda p: np.full(len(p), 3.0 / EDGE_PIXELS)), max_edge=3.0)
    assert np.all(np.diff(out.labels) >= 0)  # contiguous per label
    c = out.positions[out.triangles].mean(axis=1)
    below = c[:, 0] > c[:, 1]  # triangle 0 (label 7) is the half below the diagonal
    assert np.all(out.labels[below] == 7) and np.all(out.labels[~below] == 3)


def test_edges_across_the_edge_of_a_reflection_are_refined():
    """Only x < 0.3 is seen: edges crossing it get BOUNDARY_PIXELS of the seen end's spacing."""
    P = np.array([[-4, -4, 0], [4, -4, 0], [4, 4, 0], [-4, 4, 0.0]])
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2], [0, 2, 3]])), _one(lambda p: np.where(p[:, 0] < 0.3, 0.1, np.inf)),
                    max_edge=2.0)
    e = _edges(out.triangles)
    a, b = out.positions[e[:, 0]], out.positions[e[:, 1]]
    across = (a[:, 0] < 0.3) != (b[:, 0] < 0.3)
    length = np.linalg.norm(a - b, axis=1)
    assert across.sum() > 20 and length[across].max() <= BOUNDARY_PIXELS * 0.1 + 1e-9
    assert length[(a[:, 0] > 0.5) & (b[:, 0] > 0.5)].max() > 1.0  # unseen: only max_edge


def test_new_vertices_seen_in_more_views_than_the_old():
    """The corners are seen in one view, the middle of the triangle in two (another chart's
    layer): the slots widen for the new vertices and both views refine there."""
    P = np.array([[-10, -10, 0], [10, -10, 0], [0, 12, 0.0]])

    def views(p, attributes):
        two = np.linalg.norm(p, axis=1) < 6.0
        view = np.stack([np.zeros(len(p), np.int64), np.where(two, 1, -1)], axis=1)
        pixel = np.repeat(p[:, None, :2] / 0.5, 2, axis=1)
        spacing = np.where(view >= 0, 0.5, np.nan)
        width = 2 if two.any() else 1
        return view[:, :width], pixel[:, :width], spacing[:, :width]

    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2]])), views, max_edge=np.inf)
    e = _edges(out.triangles)
    span = np.linalg.norm(out.positions[e[:, 0], :2] - out.positions[e[:, 1], :2], axis=1) / 0.5
    assert span.max() <= EDGE_PIXELS + 1e-9


def test_views_asked_in_chunks_answer_as_at_once():
    """chunked(): the same slots, padded to one width, whichever chunk saw the most views."""
    rng = np.random.default_rng(4)
    P = rng.uniform(-1, 1, (1000, 3))

    def views(points, attributes):
        seen = np.stack([points[:, 0] > 0, points[:, 1] > 0.5, points[:, 2] > 0.8], axis=1)
        width = int(seen.sum(axis=1).max(initial=0)) or 1
        view = np.full((len(points), width), -1)
        pixel = np.full((len(points), width, 2), np.nan)
        spacing = np.full((len(points), width), np.nan)
        fill = np.zeros(len(points), int)
        for v in range(3):
            rows = np.nonzero(seen[:, v])[0]
            view[rows, fill[rows]] = v
            pixel[rows, fill[rows]] = points[rows, :2] * (v + 1)
            spacing[rows, fill[rows]] = v
            fill[rows] += 1
        return view, pixel, spacing

    whole = views(P, {})
    parts = chunked(views, 64)(P, {"uv": np.zeros((len(P), 2))})
    for a, b in zip(whole, parts):
        assert a.shape == b.shape and np.array_equal(np.asarray(a, np.float32), np.asarray(b, np.float32), equal_nan=True)
