"""Diffuse geometry prepared for reflection: subdivided where a mirror bends it, and the
triangles that straddle a fold or silhouette of the reflection found, so they can be dropped.

A reflected triangle is rasterised with straight edges, but a curved mirror maps straight
lines to curves: a floor of two triangles must be split until each piece spans only a few
rays of the ray map, where the mapping is nearly linear. Splits are per edge, so neighbouring
triangles stay watertight (no T-junction cracks).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# After subdivision an edge spans at most this many ray-map pixels (BOUNDARY_PIXELS of the ray
# spacing where it crosses the edge of what a mirror shows); a triangle whose vertices lie
# further apart than STRADDLE_PIXELS in the map is torn across a discontinuity.
EDGE_PIXELS = 8.0
BOUNDARY_PIXELS = 1.5
STRADDLE_PIXELS = 4 * EDGE_PIXELS
_MAX_ROUNDS = 12
EDGE_CHUNK = 200_000
# Views kept per point (map_views): a point is seen by each probe in its chart's layer, a
# neighbour's margin or two and a bounce or two; beyond this many the first ones judge.
MAX_SLOTS = 12


@dataclass
class ReflectedMesh:
    """Triangles with per-vertex attributes (each attribute an (n, k) array) in world space."""

    positions: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (m, 3) int
    attributes: dict[str, np.ndarray] = field(default_factory=dict)  # interpolated at splits
    labels: np.ndarray | None = None  # (m,) int per triangle (e.g. its material group), inherited by splits

    def __post_init__(self):
        if self.labels is None:
            self.labels = np.zeros(len(self.triangles), np.int64)


def subdivide(mesh: ReflectedMesh, views, max_edge: float, min_edge: float = 0.0, least=None) -> ReflectedMesh:
    """Split edges until each spans at most EDGE_PIXELS rays wherever a mirror shows it.

    ``views(points, attributes)`` says where a few probe eyes see each point in each layer, as
    up to M *slots* per point: the view's id (n, M; -1: an empty slot), its ray-map pixel
    coordinates (n, M, 2) and the rays' spacing there (n, M) (map_views). A point is seen in
    few of the views (a chart's layer and its neighbours' margins), so slots, not a column
    per view, keep memory flat in the number of charts. It is asked for new vertices too, so
    refinement follows what the mirrors actually see, and measures an edge in the map itself
    (a reflection squeezed one way is not refined the other). An edge with one end seen in a
    view and the other not straddles the edge of that reflection: it is refined to
    BOUNDARY_PIXELS of the seen end's spacing, so that the band of triangles dropped there stays
    thin. An edge no view shows is split down to ``max_edge``, so that a big triangle whose
    corners are all unseen (a floor around a mirror standing on it) still gets vertices where it
    is seen; no edge shorter than ``min_edge`` is split (at a caustic the rays' spacing goes to
    zero).

    ``least(points)``: a lower bound on the rays' spacing at each point in any view (spacing.py;
    0 where rays may cross). An edge shorter than BOUNDARY_PIXELS of it at both ends (and than
    ``max_edge``) is split by no test, so its ends are not asked for: points are projected only
    when an edge that reaches them needs judging.
    """
    P = np.asarray(mesh.positions, np.float64)
    T = np.asarray(mesh.triangles, np.int64)
    labels = np.asarray(mesh.labels, np.int64)
    attrs = {k: np.asarray(v, np.float64) for k, v in mesh.attributes.items()}
    bound = np.zeros(len(P)) if least is None else least(P)
    known = np.zeros(len(P), bool)  # projected: its slots below are its views
    view, pixel, spacing = _slots(_none(len(P)))
    first_new = 0  # vertices from here on are new: only edges that reach one are judged again
    for _ in range(_MAX_ROUNDS):
        # An edge between old vertices was judged short before, and still is: only the
        # triangles with a new vertex can split (each edge's verdict is its own).
        active = np.nonzero((T >= first_new).any(axis=1))[0]
        start, end = T[active].ravel(), T[active][:, [1, 2, 0]].ravel()  # edges v0v1, v1v2, v2v0
        lo_end, hi_end = np.minimum(start, end), np.maximum(start, end)
        del start, end
        # Only edges that reach a new vertex and that the bound does not clear are judged (an
        # edge's two halves agree): the others are not even made unique.
        half = np.nonzero(hi_end >= first_new)[0]
        d = P[lo_end[half]] - P[hi_end[half]]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))  # 6x faster than np.linalg.norm on millions
        del d
        keep = length > np.minimum(max_edge, BOUNDARY_PIXELS * np.minimum(bound[lo_end[half]], bound[hi_end[half]]))
        half, length = half[keep], length[keep]
        uniq, first, inv = np.unique(lo_end[half] * len(P) + hi_end[half], return_index=True, return_inverse=True)
        ja, jb, length = uniq // len(P), uniq % len(P), length[first]
        need = np.unique(np.concatenate([ja, jb]))
        need = need[~known[need]]
        if len(need):
            seen = _slots(views(P[need], {k: v[need] for k, v in attrs.items()}))
            width = max(view.shape[1], seen[0].shape[1])
            view, pixel, spacing = _slots((view, pixel, spacing), width)
            seen = _slots(seen, width)
            view[need], pixel[need], spacing[need] = seen
            known[need] = True
        long = _verdicts((view, pixel, spacing), ja, jb, length, max_edge) & (length > min_edge)
        if not long.any():
            break
        first_new = len(P)
        mid = np.full(len(lo_end), -1, np.int64)
        mid[half] = np.where(long, len(P) + np.cumsum(long) - 1, -1)[inv]
        ea, eb = ja[long], jb[long]
        new = (P[ea] + P[eb]) / 2
        new_attrs = {k: (v[ea] + v[eb]) / 2 for k, v in attrs.items()}
        P = np.concatenate([P, new])
        attrs = {k: np.concatenate([v, new_attrs[k]]) for k, v in attrs.items()}
        bound = np.concatenate([bound, np.zeros(len(new)) if least is None else least(new)])
        known = np.concatenate([known, np.zeros(len(new), bool)])
        blank = _slots(_none(len(new)), view.shape[1])
        view, pixel, spacing = (np.concatenate(x) for x in zip((view, pixel, spacing), blank))
        split, parent = _split(T[active], mid.reshape(-1, 3))
        still = np.ones(len(T), bool)
        still[active] = False
        T = np.concatenate([T[still], split])
        labels = np.concatenate([labels[still], labels[active][parent]])
    order = np.argsort(labels, kind="stable")  # each label's triangles contiguous again
    return ReflectedMesh(P, T[order], attrs, labels[order])


def chunked(views, size: int = 50_000):
    """``views`` asked for at most ``size`` points at a time: the projections behind an answer
    take ~200 bytes per point, probe and layer, so a million vertices at nine probes would hold
    ~2 GB at once (50k: ~100 MB, and no slower)."""

    def ask(points, attributes):
        if len(points) <= size:
            return views(points, attributes)
        parts = [_slots(views(points[i:i + size], {k: v[i:i + size] for k, v in attributes.items()}))
                 for i in range(0, len(points), size)]
        width = max(p[0].shape[1] for p in parts)
        return tuple(np.concatenate(x) for x in zip(*(_slots(p, width) for p in parts)))

    return ask


def _none(n: int):
    """Slots for n points not projected yet: one empty slot each."""
    return np.full((n, 1), -1), np.full((n, 1, 2), np.nan), np.full((n, 1), np.nan)


def _slots(views, width: int | None = None):
    """A views() answer as (view int32, pixel float32, spacing float32), widened to ``width`` slots."""
    view, pixel, spacing = (np.asarray(views[0], np.int32), np.asarray(views[1], np.float32),
                            np.asarray(views[2], np.float32))
    if width is not None and view.shape[1] != width:
        pad = width - view.shape[1]
        view = np.pad(view, ((0, 0), (0, pad)), constant_values=-1)
        pixel = np.pad(pixel, ((0, 0), (0, pad), (0, 0)), constant_values=np.nan)
        spacing = np.pad(spacing, ((0, 0), (0, pad)), constant_values=np.nan)
    return view, pixel, spacing


def _verdicts(slots, ja, jb, length, max_edge: float) -> np.ndarray:
    """(E,) bool: the edges ja-jb to split, judged EDGE_CHUNK at a time: their ends' slots
    gathered (E, M) and compared (E, M, M) would hold ~1 kB per edge at once."""
    view, pixel, spacing = slots
    out = np.zeros(len(ja), bool)
    for i in range(0, len(ja), EDGE_CHUNK):
        a, b, d = ja[i:i + EDGE_CHUNK], jb[i:i + EDGE_CHUNK], length[i:i + EDGE_CHUNK]
        va, vb = view[a], view[b]
        out[i:i + EDGE_CHUNK] = _long_edges(va, pixel[a], spacing[a], vb, pixel[b], spacing[b], d) | (
            (va < 0).all(axis=1) & (vb < 0).all(axis=1) & (d > max_edge))
    return out


def _long_edges(va, pa, sa, vb, pb, sb, length) -> np.ndarray:
    """(E,) bool: edges to split, from both ends' slots (E, M): over EDGE_PIXELS in a view both
    ends are seen in (unless a fold), or across the edge of a view one end is seen in. Most
    edges have both ends in the same views, slot for slot (map_views fills slots in view
    order): those compare slot i with slot i only, the others every slot with every slot."""
    long = np.zeros(len(length), bool)
    alike = (va == vb).all(axis=1)
    i = np.nonzero(alike)[0]
    with np.errstate(invalid="ignore"):
        span = np.sqrt(np.sum(np.square(pa[i] - pb[i]), axis=2))
        long[i] = ((va[i] >= 0) & (span > EDGE_PIXELS) & ~_fold(length[i, None], sa[i], sb[i])).any(axis=1)
    j = np.nonzero(~alike)[0]
    long[j] = _long_edges_across(va[j], pa[j], sa[j], vb[j], pb[j], sb[j], length[j])
    return long


def _fold(length, sa, sb) -> np.ndarray:
    """Far apart in the map but short for the rays at its ends: a fold, which splitting does
    not mend (straddling() drops such triangles)."""
    return length < 0.5 * EDGE_PIXELS * np.fmin(sa, sb)


def _long_edges_across(va, pa, sa, vb, pb, sb, length) -> np.ndarray:
    """_long_edges for edges whose ends have different slots: every pair of slots compared."""
    same = (va[:, :, None] == vb[:, None, :]) & (va >= 0)[:, :, None]  # (E, M, M): slot i of a is slot j of b
    with np.errstate(invalid="ignore"):
        span = np.sqrt(np.sum(np.square(pa[:, :, None] - pb[:, None, :]), axis=3))
        fold = _fold(length[:, None, None], sa[:, :, None], sb[:, None, :])
        long = (same & (span > EDGE_PIXELS) & ~fold).any(axis=(1, 2))
        only_a = (va >= 0) & ~same.any(axis=2)
        only_b = (vb >= 0) & ~same.any(axis=1)
        long |= (only_a & (length[:, None] > BOUNDARY_PIXELS * sa)).any(axis=1)
        long |= (only_b & (length[:, None] > BOUNDARY_PIXELS * sb)).any(axis=1)
    return long


def _split(T, m):
    """Re-triangulate each triangle (v0, v1, v2) whose edges (v0v1, v1v2, v2v0) have midpoints
    m (-1 = not split), keeping the winding. Returns the triangles and each one's parent."""
    s = m >= 0
    code = s[:, 0] * 1 + s[:, 1] * 2 + s[:, 2] * 4
    keep = np.nonzero(code == 0)[0]
    out, parent = [T[keep]], [keep]
    # Rotate each triangle so its pattern becomes one canonical case.
    for count in (1, 2):
        sel = np.nonzero(np.sum(s, axis=1) == count)[0]
        if len(sel) == 0:
            continue
        # One split: rotate the split edge to v0v1. Two: rotate the unsplit edge to v2v0.
        key = s[sel] if count == 1 else ~s[sel]
        r = np.argmax(key, axis=1) if count == 1 else (np.argmax(key, axis=1) + 1) % 3
        idx = (np.arange(3)[None, :] + r[:, None]) % 3
        v = np.take_along_axis(T[sel], idx, axis=1)
        mm = np.take_along_axis(m[sel], idx, axis=1)
        if count == 1:
            new = [(v[:, 0], mm[:, 0], v[:, 2]), (mm[:, 0], v[:, 1], v[:, 2])]
        else:
            new = [(mm[:, 0], v[:, 1], mm[:, 1]), (v[:, 0], mm[:, 0], mm[:, 1]), (v[:, 0], mm[:, 1], v[:, 2])]
        out += [np.stack(t, 1) for t in new]
        parent += [sel] * len(new)
    full = np.nonzero(code == 7)[0]
    if len(full):
        v, mm = T[full], m[full]
        new = [(v[:, 0], mm[:, 0], mm[:, 2]), (mm[:, 0], v[:, 1], mm[:, 1]), (mm[:, 2], mm[:, 1], v[:, 2]),
               (mm[:, 0], mm[:, 1], mm[:, 2])]
        out += [np.stack(t, 1) for t in new]
        parent += [full] * len(new)
    return np.concatenate(out), np.concatenate(parent)


def map_views(per_location, keys, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projections of n points at some locations (one list per location, empty where the
    location sees no reflector) as subdivide's views: per point the slots of the (location,
    layer, image) views that show it (``keys``: every (layer, image)), at most MAX_SLOTS (the
    first ones), as (view id (n, M), pixel coordinates (n, M, 2), ray spacing (n, M))."""
    seen = [(k * len(keys) + keys.index(p.key), p) for k, projections in enumerate(per_location)
            for p in projections if p.valid.any()]
    count = np.zeros(n, np.int64)
    for _, p in seen:
        count += p.valid
    width = int(min(max(count.max(initial=0), 1), MAX_SLOTS))
    view = np.full((n, width), -1, np.int64)
    pixel = np.full((n, width, 2), np.nan, np.float32)
    spacing = np.full((n, width), np.nan, np.float32)
    fill = np.zeros(n, np.int64)
    for v, p in seen:
        rows = np.nonzero(p.valid & (fill < width))[0]
        view[rows, fill[rows]] = v
        pixel[rows, fill[rows]] = p.pixel[rows]
        spacing[rows, fill[rows]] = p.footprint[rows]
        fill[rows] += 1
    return view, pixel, spacing


def straddling(triangles: np.ndarray, pixel: np.ndarray | None, max_pixels: float = STRADDLE_PIXELS) -> np.ndarray:
    """Triangles with two vertices further apart than ``max_pixels`` in one ray map (pixel
    coordinates per vertex, NaN where unknown: such a vertex is not compared)."""
    if pixel is None:
        return np.zeros(len(triangles), bool)
    q = pixel[triangles]  # (m, 3, 2)
    span = np.fmax.reduce(np.abs(q - q[:, [1, 2, 0]]).reshape(len(q), 6), axis=1, initial=0.0)
    return span > max_pixels
