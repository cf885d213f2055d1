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

# After subdivision an edge spans at most this many ray-map pixels (BOUNDARY_PIXELS where it
# crosses the edge of what a mirror shows); a triangle whose vertices lie further apart than
# STRADDLE_PIXELS in the map is torn across a discontinuity.
EDGE_PIXELS = 6.0
BOUNDARY_PIXELS = 1.5
STRADDLE_PIXELS = 4 * EDGE_PIXELS
_MAX_ROUNDS = 24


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


def subdivide(mesh: ReflectedMesh, limits, max_edge: float | None = None) -> ReflectedMesh:
    """Split edges until each is shorter than the limit at its ends.

    ``limits(points)`` gives, per point, the longest edge allowed there as seen from a few
    probe eyes in each layer, (n, probes, layers), inf where the layer does not show the point
    from that probe; it is asked again for every new vertex, so refinement follows what the
    mirrors actually see. An edge with one end seen in a layer and the other not straddles the
    edge of that reflection: it is refined further, to BOUNDARY_PIXELS, so that the band of
    triangles dropped there stays thin. Edges longer than ``max_edge`` (default: the longest
    limit) are split too, so that a big triangle whose corners are all unseen (a floor around
    a mirror standing on it) still gets vertices where it is seen.
    """
    P = np.asarray(mesh.positions, np.float64)
    T = np.asarray(mesh.triangles, np.int64)
    labels = np.asarray(mesh.labels, np.int64)
    attrs = {k: np.asarray(v, np.float64) for k, v in mesh.attributes.items()}
    lim = _vertex_limits(limits(P))
    finite = lim[np.isfinite(lim)]
    cap = max_edge if max_edge is not None else (float(finite.max()) if len(finite) else np.inf)
    for _ in range(_MAX_ROUNDS):
        e = T[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2)
        key = np.minimum(e[..., 0], e[..., 1]) * len(P) + np.maximum(e[..., 0], e[..., 1])
        uniq, inv = np.unique(key.ravel(), return_inverse=True)
        a, b = uniq // len(P), uniq % len(P)
        la, lb = lim[a], lim[b]  # (edges, layers)
        seen_a, seen_b = np.isfinite(la), np.isfinite(lb)
        boundary = seen_a != seen_b
        per_layer = np.fmin(la, lb) * np.where(boundary, BOUNDARY_PIXELS / EDGE_PIXELS, 1.0)
        allowed = per_layer.min(axis=1)
        allowed = np.where(np.isfinite(allowed), allowed, cap)
        long = np.linalg.norm(P[a] - P[b], axis=1) > allowed
        if not long.any():
            break
        mid = np.full(len(uniq), -1, np.int64)
        mid[long] = len(P) + np.arange(int(long.sum()))
        ea, eb = a[long], b[long]
        new = (P[ea] + P[eb]) / 2
        P = np.concatenate([P, new])
        attrs = {k: np.concatenate([v, (v[ea] + v[eb]) / 2]) for k, v in attrs.items()}
        lim = np.concatenate([lim, _vertex_limits(limits(new))])
        T, parent = _split(T, mid[inv].reshape(-1, 3))
        labels = labels[parent]
    order = np.argsort(labels, kind="stable")  # each label's triangles contiguous again
    return ReflectedMesh(P, T[order], attrs, labels[order])


def _vertex_limits(per_probe: np.ndarray) -> np.ndarray:
    """(n, probes, layers) limits -> (n, layers): the tightest over the probes that see the point."""
    return np.asarray(per_probe, np.float64).min(axis=1)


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


def edge_limits(projections, layers, pixels: float = EDGE_PIXELS) -> np.ndarray:
    """(n, len(layers)): per point and layer, the longest edge that spans ``pixels`` rays (inf
    where the layer does not show the point, or the location has no such layer)."""
    n = len(projections[0].valid) if projections else 0
    out = np.full((n, len(layers)), np.inf)
    for p in projections:
        out[:, layers.index(p.layer)] = np.where(p.valid & np.isfinite(p.footprint), pixels * p.footprint, np.inf)
    return out


def straddling(triangles: np.ndarray, pixel: np.ndarray | None, max_pixels: float = STRADDLE_PIXELS) -> np.ndarray:
    """Triangles whose vertices lie further apart than ``max_pixels`` in one ray map (pixel
    coordinates per vertex, NaN where unknown)."""
    if pixel is None:
        return np.zeros(len(triangles), bool)
    q = pixel[triangles]  # (m, 3, 2)
    span = np.max(np.abs(q - q[:, [1, 2, 0]]), axis=(1, 2))
    return span > max_pixels
