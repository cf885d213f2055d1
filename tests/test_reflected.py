"""Subdividing reflected geometry: conforming splits, attributes carried, limits met."""

import numpy as np

from addon.core.reflected import ReflectedMesh, straddling, subdivide


def _one(limit):
    """A limit function of one probe and one layer, shaped (n, 1, 1)."""
    return lambda p: np.asarray(limit(p), float)[:, None, None]


def _edges(T):
    e = np.sort(T[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return e


def test_subdivision_is_watertight_and_meets_the_limit():
    # A floor of two triangles, limit shrinking towards one corner (like a mirror's footprint).
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0.0]])
    T = np.array([[0, 1, 2], [0, 2, 3]])
    colour = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1.0]])
    # The limit shrinks towards the origin: 0.5 there, 4 at the far corner.
    out = subdivide(ReflectedMesh(P, T, {"colour": colour}), _one(lambda p: 0.5 + 3.5 * np.linalg.norm(p, axis=1) / 14.15))
    assert len(out.triangles) > 50
    e = _edges(out.triangles)
    length = np.linalg.norm(out.positions[e[:, 0]] - out.positions[e[:, 1]], axis=1)
    ends = np.minimum(*(0.5 + 3.5 * np.linalg.norm(out.positions[e[:, k]], axis=1) / 14.15 for k in (0, 1)))
    assert np.all(length <= ends + 1e-9)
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
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2]])), _one(lambda p: np.full(len(p), np.inf)))
    assert len(out.triangles) == 1


def test_a_seen_patch_inside_an_unseen_triangle_is_found():
    """Only a disc in the middle of a big triangle is seen: refinement still reaches it."""
    P = np.array([[-10, -10, 0], [10, -10, 0], [0, 12, 0.0]])
    seen = lambda p: np.where(np.linalg.norm(p, axis=1) < 1.5, 0.4, np.inf)  # noqa: E731
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2]])), _one(seen), max_edge=2.0)
    inside = np.linalg.norm(out.positions, axis=1) < 1.5
    assert inside.sum() > 20


def test_straddling_triangles():
    T = np.array([[0, 1, 2], [1, 2, 3]])
    pix = np.array([[10, 10], [12, 10], [10, 13], [120, 40.0]])
    assert straddling(T, pix).tolist() == [False, True]
    pix[3] = np.nan
    assert straddling(T, pix).tolist() == [False, False]


def test_labels_follow_their_triangles():
    P = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0.0]])
    out = subdivide(ReflectedMesh(P, np.array([[0, 1, 2], [0, 2, 3]]), labels=np.array([7, 3])),
                    _one(lambda p: np.full(len(p), 3.0)))
    assert np.all(np.diff(out.labels) >= 0)  # contiguous per label
    c = out.positions[out.triangles].mean(axis=1)
    below = c[:, 0] > c[:, 1]  # triangle 0 (label 7) is the half below the diagonal
    assert np.all(out.labels[below] == 7) and np.all(out.labels[~below] == 3)
