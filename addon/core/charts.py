"""Charts: each reflector cut into pieces on which it shows a point at most once.

A convex mirror (every vertex behind every other vertex's tangent plane) shows any point outside
it once. A concave, saddle-shaped or self-occluding one shows some points two or three times, from
parts of it whose normals differ: the two sides of a bowl, neighbouring bumps of a wavy sheet,
the near and far side of a tube. Its normal field folds where the Gaussian curvature changes sign
(a bump's top and the saddle beside it reflect the same directions), so such a mirror is first cut
into connected pieces of one curvature sign (elliptic, hyperbolic, flat), then each, recursively,
by two-means on its triangles' (position, normal), until each connected piece's normals lie
within MAX_CONE of their mean, or the piece is convex, or the mirror has MAX_CHARTS pieces (the
widest cone is cut first). Pieces of under MIN_TRIANGLES join the neighbour they share most
edges with.

Every chart is a reflector of its own for the rest of the engine: its own ray map at every
location, its own layers, its own pixels in the viewport's id pass. A point is therefore
projected once per chart and every image of it is drawn, each masked to the pixels where its
chart is the visible mirror. Layers are the same across the 8 corners of a cell (a chart is a
set of the mirror's triangles), so a blend never mixes two images.

A chart's ray maps are traced over the chart and a *margin*: the neighbouring triangles within
MARGIN of the chart's size (geodesically, over shared edges). A reflected triangle that straddles
two charts is then whole in both layers, each draws its side and the id pass cuts it at the seam:
nothing is dropped and nothing smeared. The bounces after the first hit the charts' own triangles
only (geometry id = chart).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Mesh, vertex_normals

# Largest angle between a chart's triangle normals and their mean, radians: wider, the reflected
# rays of a concave or saddle-shaped part cross within the scene (two images); narrower costs
# more charts (each a ray map and layers) for little (measured on the four general mirrors).
MAX_CONE = np.radians(40.0)
# At most this many charts per reflector: each costs a ray map per location and bounce.
MAX_CHARTS = 24
# A triangle is flat when its Gaussian curvature times the squared mesh size is below this
# (curvature radii over ~30 mesh sizes): planes are one chart, not speckled by round-off.
FLAT = 1e-3
# A piece of fewer triangles than this is not cut further (its normals are the mesh's facets),
# nor one of less than MIN_AREA_SHARE of the mirror's area (a rounded rim: its images are thin).
MIN_TRIANGLES = 32
MIN_AREA_SHARE = 0.02
# The margin traced around a chart, as a share of the chart's bounding-box diagonal.
MARGIN = 0.12
# Convexity is tested on at most this many vertices (the tangent planes) and against at most
# this many (the points behind them); a vertex this share of the mesh's size in front of a
# tangent plane makes the piece non-convex (tessellation and float round-off stay below it).
CONVEX_SAMPLES = 512
CONVEX_TOLERANCE = 1e-3
# Lloyd iterations of each two-means cut.
ITERATIONS = 6
# Ray-map pixels per side of a chart's map: an object cut into charts gets about CHART_RAYS
# times the rays of one map over all of them (each map frames its own piece, so the rays fall
# where the mirror bends), never fewer than MIN_RAY_MAP per side.
CHART_RAYS = 2.0
MIN_RAY_MAP = 64


@dataclass(frozen=True, eq=False)
class Chart:
    """A piece of reflector ``reflector``: ``own`` triangles (indices into its mesh), ``traced``
    (own triangles first, then the margin's) and ``core`` (own triangles only) as meshes."""

    reflector: int
    own: np.ndarray
    traced: Mesh
    core: Mesh

    @property
    def name(self) -> str:
        return self.traced.name


def split(meshes: list[Mesh]) -> list[Chart]:
    """Every reflector's charts, reflector by reflector (deterministic: the build and the
    viewport cut the same meshes the same way)."""
    out = []
    for r, mesh in enumerate(meshes):
        key = (mesh.name, mesh.digest())
        if key not in _CUT:
            faces = _Faces.of(mesh)
            pieces = pieces_of(mesh, faces)
            _CUT[key] = [(own, np.concatenate([own, _margin(faces, own)]) if len(pieces) > 1 else own) for own in pieces]
            while len(_CUT) > _CUT_KEPT:
                _CUT.pop(next(iter(_CUT)))
        cut = _CUT[key]
        for c, (own, traced) in enumerate(cut):
            name = mesh.name if len(cut) == 1 else f"{mesh.name}/{c + 1}"
            out.append(Chart(r, own, _submesh(mesh, traced, name), _submesh(mesh, own, name)))
    return out


# The cuts of the last few meshes (by name and content): the panel, the build and the viewport
# ask for the same ones.
_CUT: dict = {}
_CUT_KEPT = 16


def portal_ids(pieces: list[Chart]) -> np.ndarray:
    """Per chart, the chart its mirror counts as after the first bounce (its first chart): seen
    in a mirror, a mirror is one portal onto one layer (paths.trace_location's ``onto``)."""
    first: dict[int, int] = {}
    return np.array([first.setdefault(c.reflector, k) for k, c in enumerate(pieces)], np.int64)


def ray_map_size(ray_map: int, charts: int, objects: int) -> int:
    """Pixels per side of every chart's ray map, for ``charts`` charts of ``objects`` reflectors."""
    if charts <= objects:
        return int(ray_map)
    return max(min(MIN_RAY_MAP, int(ray_map)), int(round(ray_map * np.sqrt(CHART_RAYS * objects / charts))))


@dataclass(frozen=True, eq=False)
class _Faces:
    """Per triangle of a mesh: centre, unit mean corner normal, twice the area; and the pairs
    of triangles sharing an edge."""

    centre: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    pairs: np.ndarray

    @classmethod
    def of(cls, mesh: Mesh) -> "_Faces":
        v = mesh.vertices[mesh.triangles]
        normal = mesh.corner_normals.astype(np.float64).mean(axis=1)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        area = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
        return cls(v.mean(axis=1), normal, area, _adjacent(mesh.triangles))


def pieces_of(mesh: Mesh, faces: _Faces | None = None) -> list[np.ndarray]:
    """The triangle index sets of one reflector's charts, in a fixed order."""
    faces = faces or _Faces.of(mesh)
    t = mesh.triangles
    centre, normal, area, pairs = faces.centre, faces.normal, faces.area, faces.pairs
    least_area = MIN_AREA_SHARE * area.sum()
    everything = np.arange(len(t))
    if _convex(mesh, everything):
        return [everything]
    sign = _curvature_sign(mesh, area)
    parts = [p for s in (-1, 0, 1) for p in _components(everything[sign == s], pairs, len(t)) if len(p)]
    parts = _absorb_small(parts, pairs, len(t))
    final: list[np.ndarray] = []
    while parts:
        cones = [_cone(normal[p]) for p in parts]
        k = int(np.argmax(cones))
        part = parts.pop(k)
        if (cones[k] <= MAX_CONE or len(part) < 2 * MIN_TRIANGLES or area[part].sum() < 2 * least_area
                or len(final) + len(parts) + 2 > MAX_CHARTS or _convex(mesh, part)):
            final.append(part)
            continue
        left = _two_means(centre[part], normal[part])
        halves = _absorb_small([h for side in (left, ~left) for h in _components(part[side], pairs, len(t)) if len(h)],
                               pairs, len(t))
        if len(halves) < 2:
            final.append(part)
        else:
            parts += halves
    final += parts
    return sorted((np.sort(p) for p in final), key=lambda p: int(p[0]))


def _curvature_sign(mesh: Mesh, area: np.ndarray) -> np.ndarray:
    """(T,) -1, 0 or 1: the sign of the Gaussian curvature at each triangle (0: flat), from
    the change of its corner normals across it (the shape operator's determinant), averaged
    over the triangles around each corner so that round-off does not speckle it:
        K = det[dN . a, dN . b] / det[dP . a, dP . b]
    with dP, dN the edge vectors of positions and normals from corner 0 and (a, b) an
    orthonormal basis of the face's plane; ``area``: twice each triangle's area."""
    v = mesh.vertices[mesh.triangles]
    n = mesh.corner_normals.astype(np.float64)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    f = np.cross(e1, e2)
    a = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    b = np.cross(f / area[:, None], a)
    d1, d2 = n[:, 1] - n[:, 0], n[:, 2] - n[:, 0]
    dot = _rowdot
    det_p = dot(e1, a) * dot(e2, b) - dot(e2, a) * dot(e1, b)
    det_n = dot(d1, a) * dot(d2, b) - dot(d2, a) * dot(d1, b)
    k = det_n / det_p
    # Smoothed over the triangles sharing a vertex, area-weighted.
    sums = np.zeros(len(mesh.vertices))
    weights = np.zeros(len(mesh.vertices))
    np.add.at(sums, mesh.triangles.ravel(), np.repeat(k * area, 3))
    np.add.at(weights, mesh.triangles.ravel(), np.repeat(area, 3))
    k = (sums / np.maximum(weights, 1e-300))[mesh.triangles].mean(axis=1)
    size = float(np.ptp(mesh.vertices, axis=0).max())
    return np.where(np.abs(k) * size * size < FLAT, 0, np.sign(k)).astype(np.int64)


def _rowdot(x, y):
    return np.einsum("ij,ij->i", x, y)


def _absorb_small(parts: list[np.ndarray], pairs: np.ndarray, n: int) -> list[np.ndarray]:
    """Pieces of under MIN_TRIANGLES joined to the neighbour they share most edges with."""
    label = np.full(n, -1, np.int64)
    for k, p in enumerate(parts):
        label[p] = k
    sizes = np.bincount(label[label >= 0], minlength=len(parts))
    for k in np.argsort(sizes, kind="stable"):
        if sizes[k] >= MIN_TRIANGLES or sizes[k] == 0:
            continue
        a, b = label[pairs[:, 0]], label[pairs[:, 1]]
        other = np.concatenate([b[(a == k) & (b != k) & (b >= 0)], a[(b == k) & (a != k) & (a >= 0)]])
        if len(other) == 0:
            continue
        into = int(np.bincount(other).argmax())
        label[label == k] = into
        sizes[into] += sizes[k]
        sizes[k] = 0
    return [np.nonzero(label == k)[0] for k in range(len(parts)) if sizes[k] > 0]


def _cone(n: np.ndarray) -> float:
    """Largest angle between unit normals and their mean."""
    mean = n.mean(axis=0)
    length = np.linalg.norm(mean)
    if length < 1e-9:
        return np.pi
    return float(np.arccos(np.clip((n @ (mean / length)).min(), -1.0, 1.0)))


def _convex(mesh: Mesh, part: np.ndarray) -> bool:
    """Every sampled vertex of the piece behind (or on) every sampled vertex's tangent plane."""
    tri = mesh.triangles[part]
    used = np.unique(tri)
    planes = used[np.linspace(0, len(used) - 1, min(CONVEX_SAMPLES, len(used))).astype(np.int64)]
    points = used[np.linspace(0, len(used) - 1, min(8 * CONVEX_SAMPLES, len(used))).astype(np.int64)]
    n = vertex_normals(len(mesh.vertices), tri, mesh.corner_normals[part])[planes]
    v = mesh.vertices
    size = float(np.ptp(v[used], axis=0).max())
    ahead = (v[points] @ n.T) - np.einsum("ij,ij->i", v[planes], n)[None, :]
    return bool(ahead.max() <= CONVEX_TOLERANCE * size)


def _two_means(centre: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(n,) bool: one side of a two-means cut on (position / size, normal)."""
    size = max(float(np.ptp(centre, axis=0).max()), 1e-30)
    f = np.concatenate([(centre - centre.mean(axis=0)) / size, normal], axis=1)
    a = f[np.argmax(((f - f.mean(axis=0)) ** 2).sum(axis=1))]
    b = f[np.argmax(((f - a) ** 2).sum(axis=1))]
    side = np.zeros(len(f), bool)
    for _ in range(ITERATIONS):
        side = ((f - a) ** 2).sum(axis=1) <= ((f - b) ** 2).sum(axis=1)
        if side.all() or not side.any():
            break
        a, b = f[side].mean(axis=0), f[~side].mean(axis=0)
    return side


def _adjacent(triangles: np.ndarray) -> np.ndarray:
    """(E, 2) pairs of triangles sharing an edge."""
    t = np.asarray(triangles, np.int64)
    e = np.sort(t[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    key = e[:, 0] * (int(t.max()) + 1) + e[:, 1]
    owner = np.repeat(np.arange(len(t)), 3)
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = key[1:] == key[:-1]
    return np.stack([owner[:-1][same], owner[1:][same]], axis=1)


def _components(members: np.ndarray, pairs: np.ndarray, n: int) -> list[np.ndarray]:
    """Connected pieces of the triangle set ``members`` over shared edges (label propagation
    with pointer jumping: a few dozen passes on any mesh)."""
    inside = np.zeros(n, bool)
    inside[members] = True
    p = pairs[inside[pairs[:, 0]] & inside[pairs[:, 1]]]
    label = np.arange(n)
    while True:
        before = label.copy()
        low = np.minimum(label[p[:, 0]], label[p[:, 1]])
        np.minimum.at(label, p[:, 0], low)
        np.minimum.at(label, p[:, 1], low)
        label = label[label]
        if np.array_equal(label, before):
            break
    roots, inverse = np.unique(label[members], return_inverse=True)
    return [members[inverse == k] for k in range(len(roots))]


def _margin(faces: _Faces, own: np.ndarray) -> np.ndarray:
    """Triangles next to ``own`` within MARGIN of its size, by paths over shared edges."""
    centre = faces.centre
    reach = MARGIN * float(np.linalg.norm(np.ptp(centre[own], axis=0)))
    pairs = np.concatenate([faces.pairs, faces.pairs[:, ::-1]])
    step = np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=1)
    dist = np.full(len(centre), np.inf)
    dist[own] = 0.0
    while True:
        via = dist[pairs[:, 0]] + step
        before = dist.copy()
        np.minimum.at(dist, pairs[:, 1], np.where(via <= reach, via, np.inf))
        if np.array_equal(dist, before):
            break
    ring = np.isfinite(dist)
    ring[own] = False
    return np.nonzero(ring)[0]


def _submesh(mesh: Mesh, triangles: np.ndarray, name: str) -> Mesh:
    tri = mesh.triangles[triangles]
    used, inverse = np.unique(tri, return_inverse=True)
    return Mesh(mesh.vertices[used], inverse.reshape(-1, 3), mesh.corner_normals[triangles], name)
