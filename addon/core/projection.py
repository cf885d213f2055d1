"""Projection of points at one sampling location: where the reflector shows each point.

For a point P and a layer, find continuous ray-map coordinates (ci, cj) and a distance t with
    S(ci, cj) + t R(ci, cj) = P
on the bilinear ray patches (patches.py): three equations, three unknowns, solved by Newton's
method from the closest seed ray of P's octree leaf (or from a guess, e.g. the answer at a
neighbouring location, or the ray of a neighbouring chart's answer on that chart's margin,
which is this chart's own piece of the mirror). The answer is exact up to the ray map's
interpolation, not snapped to a ray. A point is valid in a layer when the solution lies on a
valid patch of that layer and on the segment (between its start on the reflector and its end
on the box or next mirror).

A layer may show a point more than once: where the reflection folds (a concave part's caustic,
a saddle's rim) two images of opposite orientation meet inside one chart. Each solution has an
*image*, the sign of the Newton Jacobian's determinant det [dX/dci, dX/dcj, R] (which way the
map turns around the point): 0 where it is negative, as on a convex mirror, 1 where positive
(the other side of a fold, or a concave mirror's inverted image). A layer keeps one answer
per image, so both images of a fold are projected, and since the sign changes only where an
image vanishes, neighbouring points and neighbouring locations find an image in the same slot
(the blend pairs like with like). Seeds carry the determinant as a polynomial in the distance
along their ray, so each image is started from its closest seed of that orientation.

For first-order layers the solver also returns how the reflection point moves with the eye,
dA/dE, by implicit differentiation of the same equations (the mirror's normals are recovered
from the stored rays): morph.py uses it to make the blend between locations exact to second
order.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .location import LocationRays
from .octree import RayOctree
from . import ragged
from .patches import PatchTable

# Newton iterations at most, the largest step (in ray-map pixels) one may take, and the step
# below which a point has converged and leaves the iteration.
ITERATIONS = 8
TRUST_PIXELS = 6.0
CONVERGED_PIXELS = 1e-3
# Converged when the point is this close to the solved ray, in ray-map pixels.
RESIDUAL_PIXELS = 0.01
# A point with no image at the eye is *settled* (settle_at_eye) where the ray the eye sees passing
# nearest it passes within this many ray spacings (the wider of the two) of it: a vertex just past
# a fold's caustic, whose triangle is drawn up to the fold. Damped least squares (Levenberg-
# Marquardt, this share of the normal matrix' diagonal added) finds that ray where the equation
# has no solution; on the wavy sheet the settled vertices of triangles across a fold lie a median
# 0.1-0.25 spacings from their ray.
SETTLED_SPACINGS = 1.0
SETTLE_DAMPING = 0.01
# Not settled where the eye meets the mirror more obliquely than this cosine of incidence: near
# the mirror's own silhouette (a tube's rim) the band drawn up to it smeared (knot, GPU path:
# precision 83.7% without settling, 82.9% settling there too, 83.7% with this bound; the wavy
# sheet's folds lose nothing).
SETTLE_GRAZING = 0.3
# A solution lies on its patch cell when within this share of a cell of it (float32 round-off
# at a cell's edge); at the map's border the cell is the last one, extended, and this is the
# border's tolerance too.
EDGE_TOLERANCE = 1e-4
# A point on a reflector is trivially its own reflection in a layer that ends on that
# reflector (no distance after the last bounce); such a solution is no image of it. Share of
# the scene box diagonal under which the distance counts as none.
TRIVIAL_SHARE = 1e-3
# A point is started from its own place in a first-bounce map only within this share of the
# size of the reflector's (or chart's) hits around them: far points have octree seeds, and a
# mirror cut into many charts would otherwise solve every point in every chart.
NEAR_SHARE = 0.1
# Answers per layer and point: one per orientation of the reflection map (see the docstring).
IMAGES = 2
# A chart's ray shows another chart's reflection point A when it meets the mirror within this
# many of its ray spacings (|dS/dci|, |dS/dcj|) of A. Measured on the vase, the rays through
# such points meet the mirror either within 8 spacings (the same point, interpolated by two
# maps: 92% of the searches from there converge) or beyond 16 (another part of the mirror on
# that ray: 12% converge, and let through they filled 3.3% instead of 0.9% of the shipped
# torus' sky pixels).
CROSS_PIXELS = 8.0
# A point without an image tries the answers of this many points of its octree leaf that have
# one (the nearest of them): a neighbour's image is a Newton step or two from its own.
MATES = 8


def image_keys(layers) -> list[tuple[tuple[int, ...], int]]:
    """Every (layer, image) a location's projections can hold, layer by layer."""
    return [(layer, image) for layer in layers for image in range(IMAGES)]


@dataclass
class Projection:
    """One layer's answers for N points seen from one eye (a sampling location, or morphed).

    *Compact* when ``index`` is set: the arrays hold only the rows ``index`` of ``size`` points
    (the valid ones). A mirror cut into charts has dozens of layers, each showing a few of the
    points: kept projections are compact, and expanded (dense()) one layer at a time.
    """

    layer: tuple[int, ...]
    valid: np.ndarray  # (N,) bool
    reflection_point: np.ndarray  # (N, 3) on the first reflector: where the eye sees the point
    depth: np.ndarray  # (N,) path length from the eye to the point via the reflectors
    virtual_point: np.ndarray  # (N, 3) eye + unit(reflection_point - eye) * depth
    pixel: np.ndarray | None = None  # (N, 2) continuous ray-map coordinates (locations only)
    eye_jacobian: np.ndarray | None = None  # (N, 3, 3) d reflection_point / d eye (locations only)
    path_gradient: np.ndarray | None = None  # (N, 3) d (depth - |reflection_point - eye|) / d eye
    footprint: np.ndarray | None = None  # (N,) distance between neighbouring rays at the point
    along: np.ndarray | None = None  # (N,) distance from the last bounce to the point
    # (N,) bool, morphed first bounces only: no image, but settled (settle_at_eye) on the edge of
    # one; reflection_point, depth, virtual_point and pixel are the settled ray's, and
    # settled_point (N, 3) is the point of that ray drawn in the point's place.
    settled: np.ndarray | None = None
    settled_point: np.ndarray | None = None
    index: np.ndarray | None = None  # compact: the rows held, of ``size``
    size: int | None = None
    image: int = 0  # which of the layer's images (the module docstring)

    @property
    def key(self) -> tuple[tuple[int, ...], int]:
        """(layer, image): what is blended and drawn as one."""
        return self.layer, self.image

    def _arrays(self):
        return [f.name for f in fields(self)
                if f.name not in ("layer", "index", "size", "image") and getattr(self, f.name) is not None]

    def take(self, rows) -> "Projection":
        """The dense projection of the points ``rows`` only."""
        return Projection(self.layer, **{k: getattr(self, k)[rows] for k in self._arrays()}, image=self.image)

    def compact(self) -> "Projection":
        """The valid rows only (a compact projection)."""
        if self.index is not None:
            return self
        rows = np.nonzero(self.valid)[0]
        return Projection(self.layer, **{k: getattr(self, k)[rows] for k in self._arrays()}, index=rows,
                          size=len(self.valid), image=self.image)

    def dense(self) -> "Projection":
        """All ``size`` rows again (invalid ones NaN, or zero for the derivatives)."""
        if self.index is None:
            return self
        out = {}
        for k in self._arrays():
            a = getattr(self, k)
            fill = False if a.dtype == bool else 0.0 if k in ("eye_jacobian", "path_gradient") else np.nan
            full = np.full((self.size,) + a.shape[1:], fill, a.dtype)
            full[self.index] = a
            out[k] = full
        return Projection(self.layer, **out, image=self.image)


@dataclass
class _Solution:
    valid: np.ndarray
    pixel: np.ndarray
    reflection_point: np.ndarray
    depth: np.ndarray
    jacobian: np.ndarray
    path_gradient: np.ndarray
    footprint: np.ndarray
    along: np.ndarray  # distance along the last segment
    image: np.ndarray  # (n,) int8: the orientation of the map at the answer (module docstring)

    @classmethod
    def empty(cls, n):
        return cls(np.zeros(n, bool), np.full((n, 2), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan),
                   np.zeros((n, 3, 3)), np.zeros((n, 3)), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, np.int8))

    def take(self, idx) -> "_Solution":
        return _Solution(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def assign(self, idx, other: "_Solution"):
        for f in fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)

    def to_projection(self, layer, eye, image: int = 0) -> Projection:
        d = self.reflection_point - eye
        unit = d / np.linalg.norm(d, axis=1, keepdims=True)
        return Projection(layer, self.valid, self.reflection_point, self.depth, eye + unit * self.depth[:, None],
                          self.pixel, self.jacobian, self.path_gradient, self.footprint, self.along, image=image)


class LocationProjector:
    """Everything needed to project points at one sampling location."""

    def __init__(self, rays: LocationRays, octree: RayOctree):
        self.rays = rays
        self.octree = octree
        self.patches = PatchTable.build(rays)
        w = rays.size
        flat = [np.concatenate([getattr(p, f).reshape(len(p.layer.ravel()), -1) for p in rays.planes])
                for f in ("start", "length", "direction")] if rays.planes else [np.zeros((0, k)) for k in (3, 1, 3)]
        t = octree.seeds.astype(np.int64)
        # Seed segments component-major, for one gather per candidate: S.xyz, length, R.xyz.
        self.seed_table = np.ascontiguousarray(np.concatenate([f[t] for f in flat], axis=1).T, dtype=np.float32)
        self.seed_pixel = np.stack([(t % (w * w)) // w, t % w], axis=1).astype(np.float32)
        self.seed_turn = self._seed_turns(t)
        self.leaf_images = self._leaf_images()
        self._hit_boxes: dict[int, tuple] = {}
        # Per reflector, the first bounce's margin (charts.py); a seed of a later bounce is on it
        # where its pixel's first bounce is.
        self.margin = {p.reflector: p.margin for p in rays.planes if p.bounce == 1 and p.margin is not None and p.margin.any()}
        on = np.zeros(len(rays.planes) * w * w, bool)
        for i, p in enumerate(rays.planes):
            if p.reflector in self.margin:
                on[i * w * w:(i + 1) * w * w] = self.margin[p.reflector].ravel()
        self.seed_margin = on[t]

    def _seed_turns(self, texel) -> np.ndarray:
        """(3, seeds) float32: the Newton determinant at each seed's texel as a polynomial in
        the distance t along its ray, det [S_u + t R_u, S_v + t R_v, R] = c0 + c1 t + c2 t^2:
        its sign at a point's foot on the seed is the orientation of the image it leads to."""
        w = self.rays.size
        if len(texel) == 0:
            return np.zeros((3, 0), np.float32)
        plane, ij = texel // (w * w), texel % (w * w)
        i, j = ij // w, ij % w
        layer = np.stack([p.layer for p in self.rays.planes])[plane, i, j].astype(np.int64)
        cell, fu, fv = _cell(self.patches, np.maximum(layer, 0), i.astype(np.float32), j.astype(np.float32))
        _, Su, Sv, R, Ru, Rv = _patch(self.patches.hot, cell, fu, fv)
        with np.errstate(invalid="ignore"):
            c = np.stack([dot(Su, _cross(Sv, R)), dot(Ru, _cross(Sv, R)) + dot(Su, _cross(Rv, R)),
                          dot(Ru, _cross(Rv, R))])
        return np.nan_to_num(c).astype(np.float32)

    def _leaf_images(self) -> np.ndarray:
        """(leaves * layers, IMAGES) bool: the (leaf, layer) lists a seed that may lead to that
        image (its determinant takes that sign somewhere on its segment): where none does, a
        point of the leaf is not searched for the image (a convex mirror's other image)."""
        c = self.seed_turn
        length = self.seed_table[3]
        with np.errstate(divide="ignore", invalid="ignore"):
            vertex = np.clip(np.nan_to_num(-c[1] / (2 * c[2])), 0.0, length)
        values = np.stack([c[0] + t * (c[1] + t * c[2]) for t in (np.zeros_like(length), length, vertex)])
        can = np.stack([(values <= 0).any(axis=0), (values > 0).any(axis=0)], axis=1)  # (seeds, IMAGES)
        offsets = self.octree.offsets.astype(np.int64)
        per_entry = can[self.octree.entries.astype(np.int64)] if len(self.octree.entries) else np.zeros((0, IMAGES), bool)
        counts = np.diff(offsets)
        out = np.zeros((len(counts), IMAGES), bool)
        has = np.nonzero(counts > 0)[0]
        if len(has):
            out[has] = np.logical_or.reduceat(per_entry, offsets[has], axis=0)
        return out

    @property
    def layers(self) -> list[tuple[int, ...]]:
        return self.rays.layers

    def _near_mirror(self, points, reflector: int) -> np.ndarray:
        """(n,) bool: points within NEAR_SHARE of the reflector's size of the box around its hits:
        only those may be their own reflection's neighbours (the last resort of project())."""
        box = self._hit_boxes.get(reflector)
        if box is None:
            plane = self.rays.planes[self.rays.plane_index(reflector, 1)]
            hits = plane.start[plane.valid].astype(np.float64)
            if len(hits) == 0:
                box = (np.full(3, np.inf), np.full(3, -np.inf))
            else:
                lo, hi = hits.min(axis=0), hits.max(axis=0)
                pad = NEAR_SHARE * float(np.linalg.norm(hi - lo))
                box = (lo - pad, hi + pad)
            self._hit_boxes[reflector] = box
        return np.all((points >= box[0]) & (points <= box[1]), axis=1)

    def _candidates(self, points, layer: int, own: bool, leaves):
        """The seeds of ``layer`` in the points' leaves (``own``: off the margin): per candidate
        its point, seed ordinal, squared distance and the image it leads to."""
        leaves = self.octree.locate(points) if leaves is None else leaves
        owner, seed = self.octree.candidates(leaves, layer)
        if own:
            keep = ~self.seed_margin[seed]
            owner, seed = owner[keep], seed[keep]
        rows = np.take(self.seed_table, seed, axis=1)
        w = np.take(np.ascontiguousarray(np.asarray(points).T, dtype=np.float32), owner, axis=1) - rows[0:3]
        t = np.minimum(np.maximum(dot(w, rows[4:7]), 0.0), rows[3])
        d = w - t * rows[4:7]
        c = np.take(self.seed_turn, seed, axis=1)
        image = ((c[0] + t * (c[1] + t * c[2])) > 0).astype(np.int8)
        return owner, seed, dot(d, d), image

    def closest_seeds(self, points: np.ndarray, layer: int, own: bool = False, leaves=None,
                      image: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per point, the closest seed segment of ``layer`` in its leaf (``own``: of those off
        the margin; ``leaves``: the points' octree leaves, when known; ``image``: of those
        leading to that image): (seed ordinal or -1, distance)."""
        owner, seed, d2, to = self._candidates(points, layer, own, leaves)
        if image is not None:
            d2 = np.where(to == image, d2, np.inf)
        first, dist2 = ragged.argmin(d2, owner, len(points))
        first = np.where(np.isfinite(dist2), first, -1)
        best = np.full(len(points), -1, np.int64)
        best[first >= 0] = seed[first[first >= 0]]
        return best, np.sqrt(dist2)

    def _seed_starts(self, points, layer: int, leaves, own: bool = False, wanted=None) -> np.ndarray:
        """(n, IMAGES, 2) ray-map starts: per point and image its closest seed of that image
        (NaN: none; ``wanted`` (n, IMAGES): only there), from one pass over the candidates."""
        wanted = np.ones((len(points), IMAGES), bool) if wanted is None else wanted
        owner, seed, d2, to = self._candidates(points, layer, own, leaves)
        out = np.full((len(points), IMAGES, 2), np.nan, np.float32)
        for image in np.nonzero(wanted.any(axis=0))[0]:
            mine = np.where((to == image) & wanted[owner, image], d2, np.inf)
            first, dist2 = ragged.argmin(mine, owner, len(points))
            has = (first >= 0) & np.isfinite(dist2)
            out[has, image] = self.seed_pixel[seed[first[has]]]
        return out

    def project(self, points, guesses: dict | None = None, owner=None) -> list[Projection]:
        """Project points in every layer of this location: IMAGES projections per layer, one
        per image (image_keys order).

        ``guesses`` maps a (layer, image) key to (N, 2) ray-map coordinates to start from (NaN =
        none); an image not found from its guess is started from the closest seed of its
        orientation in the point's octree leaf (where the leaf has seeds that may lead to it),
        or, where the leaf lists none of that orientation, from the answer of a point in the
        same leaf that has it (a seed's tube may miss a point where the rays fan out, a
        neighbour's answer lies a step away); in a first-bounce layer a point with no image,
        failing that, starts from its own place in the map (a point next to the mirror is
        nearly its own reflection); a first-bounce layer still without an image of a point
        starts from the ray that shows another chart's answer on its margin (_across_charts).
        An answer fills the slot of the image it converged to.
        ``owner`` (N,) names the reflector each point lies on (-1: none); in a layer that ends
        on that reflector the point's trivial solution is not kept (the renderer draws
        reflectors in reflections, as portals).
        """
        P = np.asarray(points, np.float64)
        n = len(P)
        leaves = self.octree.locate(P)  # once for every layer
        solved = []
        for l, layer in enumerate(self.layers):
            images = [_Solution.empty(n) for _ in range(IMAGES)]
            solved.append(images)
            for image in range(IMAGES):
                start = guesses.get((layer, image)) if guesses else None
                if start is not None:
                    run = np.nonzero(np.isfinite(start[:, 0]))[0]
                    _fill(images, run, self._solve(P[run], l, start[run].astype(np.float32)))
            # The images still missing where the point's leaf has seeds that may lead to them.
            may = self.leaf_images[np.maximum(leaves, 0) * self.octree.n_layers + l] & (leaves >= 0)[:, None]
            wanted = may & ~np.stack([s.valid for s in images], axis=1)
            missing = np.nonzero(wanted.any(axis=1))[0]
            unseeded = np.zeros_like(wanted)
            if len(missing):
                starts = self._seed_starts(P[missing], l, leaves[missing], wanted=wanted[missing])
                unseeded[missing] = wanted[missing] & np.isnan(starts[..., 0])
                for image in range(IMAGES):
                    run = np.nonzero(~images[image].valid[missing] & np.isfinite(starts[:, image, 0]))[0]
                    _fill(images, missing[run], self._solve(P[missing[run]], l, starts[run, image]))
            for image in range(IMAGES):
                start = _mate_starts(P, leaves, images[image], unseeded[:, image] & ~images[image].valid)
                run = np.nonzero(np.isfinite(start[:, 0]))[0]
                _fill(images, run, self._solve(P[run], l, start[run]))
            last = np.nonzero(~np.logical_or.reduce([s.valid for s in images]))[0]
            if len(layer) == 1 and len(last):
                last = last[self._near_mirror(P[last], layer[0])]
            if len(layer) == 1 and len(last):
                ci, cj, front = self.rays.cameras[layer[0]].project(P[last])
                last = last[front]
                here = np.stack([ci[front], cj[front]], axis=1).astype(np.float32)
                _fill(images, last, self._solve(P[last], l, here))
        self._across_charts(P, solved)
        out = []
        for l, layer in enumerate(self.layers):
            for image, res in enumerate(solved[l]):
                res = self._own_images(P, l, res, image, leaves)
                if owner is not None:
                    # Any reflector, not only the layer's last: a chart's map sees its neighbours' margins.
                    trivial = trivial_distance(self.octree.lo, self.octree.hi)
                    res.valid &= ~((np.asarray(owner) >= 0) & (res.along < trivial))
                out.append(res.to_projection(layer, self.rays.eye, image))
        return out

    def _across_charts(self, P, solved: list[list[_Solution]]):
        """First-bounce images a chart finds on its margin, looked for in each chart that
        lacks them: the margin is a neighbour's own part of the mirror, where the neighbour's
        search may have found no start (its seeds' tubes miss the point). Where a first-bounce
        layer's ray through the answer's mirror point meets the mirror within CROSS_PIXELS ray
        spacings of it (the same ray of the same eye), Newton starts from that ray, a step from
        the answer. Answers off the margins are not passed on (passed on too, they filled 1.28%
        instead of 0.84% of the shipped torus' sky pixels). ``solved``: per layer, its images."""
        first = [l for l, layer in enumerate(self.layers) if len(layer) == 1]
        passed = []  # (layer, rows, their mirror points (3, n)) answered on a margin
        for m in first:
            k = self.layers[m][0]
            for other in solved[m] if k in self.margin else ():
                rows = np.nonzero(other.valid)[0]
                rows = rows[self._on_margin(other.pixel[rows], k)]
                passed.append((m, rows, other.reflection_point[rows].T))
        for l in first:
            images = solved[l]
            lacking = ~np.logical_or.reduce([s.valid for s in images])
            cam = self.rays.cameras[self.layers[l][0]]
            start = np.full((len(P), 2), np.nan, np.float32)
            for m, rows, A in passed:
                keep = lacking[rows] & np.isnan(start[rows, 0])
                if m == l or not keep.any():
                    continue
                rows, A = rows[keep], A[:, keep]
                ci, cj, front = cam.project(A.T)
                pt = patch_point(self.patches, l, ci, cj)
                ok = front & pt.ok & meets_near(pt, A)
                start[rows[ok]] = np.stack([ci[ok], cj[ok]], axis=1)
            run = np.nonzero(np.isfinite(start[:, 0]))[0]
            _fill(images, run, self._solve(P[run], l, start[run]))

    def _own_images(self, P, l, res: _Solution, image: int, leaves) -> _Solution:
        """Answers on a chart's margin replaced by the chart's own image where it has one.

        Across a seam at a fold (a bump's rim on a wavy sheet) a point has an image on each
        side, close together: the chart's and its neighbour's. Newton may find either; the
        neighbour's is drawn by the neighbour, so here the own one is looked for from the
        closest seed off the margin."""
        k = self.layers[l][0]
        if k not in self.margin:
            return res
        marg = np.nonzero(res.valid & self._on_margin(res.pixel, k))[0]
        if len(marg) == 0:
            return res
        only = np.zeros((len(marg), IMAGES), bool)
        only[:, image] = True
        start = self._seed_starts(P[marg], l, leaves[marg], own=True, wanted=only)[:, image]
        run = np.nonzero(np.isfinite(start[:, 0]))[0]
        again = self._solve(P[marg[run]], l, start[run])
        better = again.valid & (again.image == image) & ~self._on_margin(again.pixel, k)
        res.assign(marg[run[better]], again.take(better))
        return res

    def _on_margin(self, pixel, reflector: int) -> np.ndarray:
        """(n,) bool: continuous ray-map coordinates whose nearest texel is on the margin."""
        margin = self.margin[reflector]
        ij = np.clip(np.rint(np.nan_to_num(pixel)).astype(np.int64), 0, margin.shape[0] - 1)
        return margin[ij[:, 0], ij[:, 1]]

    def _solve(self, P, l, start) -> _Solution:
        """Newton from ``start`` (n, 2) for every row (all finite)."""
        if len(P) == 0:
            return _Solution.empty(0)
        layer = self.layers[l]
        chain = [self.layers.index(layer[:j]) for j in range(1, len(layer) + 1)]
        return newton(self.patches, chain, P, start, self.rays.eye)


def _mate_starts(P, leaves, sol: _Solution, missing) -> np.ndarray:
    """(n, 2) starts for the points ``missing`` (bool): the answer in ``sol`` of the nearest of
    up to MATES points of their octree leaf that have one (NaN: none)."""
    start = np.full((len(P), 2), np.nan, np.float32)
    solved = np.nonzero(sol.valid & (leaves >= 0))[0]
    missing = np.nonzero(missing & (leaves >= 0))[0]
    if len(solved) == 0 or len(missing) == 0:
        return start
    solved = solved[np.argsort(leaves[solved], kind="stable")]
    first = np.searchsorted(leaves[solved], leaves[missing], "left")
    count = np.minimum(np.searchsorted(leaves[solved], leaves[missing], "right") - first, MATES)
    has = count > 0
    missing, first, count = missing[has], first[has], count[has]
    pair, place = ragged.expand(count)
    mate = solved[first[pair] + place]
    d = P[missing[pair]] - P[mate]
    best, _ = ragged.argmin(np.einsum("ij,ij->i", d, d), pair, len(missing))
    start[missing] = sol.pixel[mate[best]]
    return start


def _fill(images: list[_Solution], rows, sol: _Solution):
    """Put each valid answer of ``sol`` (for ``rows``) in its image's slot where that is empty."""
    for image, slot in enumerate(images):
        take = np.nonzero(sol.valid & (sol.image == image) & ~slot.valid[rows])[0]
        slot.assign(rows[take], sol.take(take))


def trivial_distance(lo, hi) -> float:
    """Under this distance after its last bounce a point on the reflector a layer ends on is its
    own, trivial, image (TRIVIAL_SHARE of the scene box's diagonal)."""
    return TRIVIAL_SHARE * float(np.linalg.norm(np.asarray(hi, np.float64) - np.asarray(lo, np.float64)))


def _patch(hot, cell, fu, fv):
    """S, dS/du, dS/dv, R, dR/du, dR/dv at offsets (fu, fv) of cells, each (3, n)."""
    c = np.take(hot, cell, axis=1)
    uv = fu * fv
    S = c[0:3] + c[3:6] * fu + c[6:9] * fv + c[9:12] * uv
    R = c[12:15] + c[15:18] * fu + c[18:21] * fv + c[21:24] * uv
    return S, c[3:6] + c[9:12] * fv, c[6:9] + c[9:12] * fu, R, c[15:18] + c[21:24] * fv, c[18:21] + c[21:24] * fu


def _scalar_patch(aux, row, cell, fu, fv):
    c = np.take(aux[row: row + 4], cell, axis=1)
    return c[0] + c[1] * fu + c[2] * fv + c[3] * (fu * fv)


def _cell(table: PatchTable, layer: int, ci, cj):
    n = table.size - 1
    i0 = np.clip(np.floor(ci), 0, n - 1)
    j0 = np.clip(np.floor(cj), 0, n - 1)
    cell = layer * n * n + i0.astype(np.int64) * n + j0.astype(np.int64)
    return cell, ci - i0, cj - j0


@dataclass
class PatchPoint:
    """A layer's patch at continuous ray-map coordinates: vectors (3, n), scalars (n,)."""

    S: np.ndarray
    Su: np.ndarray
    Sv: np.ndarray
    R: np.ndarray
    Ru: np.ndarray
    Rv: np.ndarray
    before: np.ndarray  # path length to S
    length: np.ndarray  # segment length
    ok: np.ndarray  # the cell is valid and the point on it (within EDGE_TOLERANCE)
    cell: np.ndarray  # global cell index
    fu: np.ndarray
    fv: np.ndarray


def patch_point(table: PatchTable, layer: int, ci, cj) -> PatchPoint:
    """The patch of ``layer`` at (ci, cj) (float32), with its validity there."""
    cell, fu, fv = _cell(table, layer, np.asarray(ci, np.float32), np.asarray(cj, np.float32))
    S, Su, Sv, R, Ru, Rv = _patch(table.hot, cell, fu, fv)
    with np.errstate(invalid="ignore"):
        inside = (fu >= -EDGE_TOLERANCE) & (fu <= 1 + EDGE_TOLERANCE) & (fv >= -EDGE_TOLERANCE) & (fv <= 1 + EDGE_TOLERANCE)
    return PatchPoint(S, Su, Sv, R, Ru, Rv, _scalar_patch(table.aux, 0, cell, fu, fv),
                      _scalar_patch(table.aux, 4, cell, fu, fv), table.valid[cell] & inside, cell, fu, fv)


def meets_near(pt: PatchPoint, A, spacings: float = CROSS_PIXELS) -> np.ndarray:
    """(n,) bool: the patch's mirror point lies within ``spacings`` of its ray spacings
    (|dS/dci|, |dS/dcj|) of the points ``A`` (3, n); False where the patch is not finite."""
    gap = pt.S - A
    with np.errstate(invalid="ignore"):
        return dot(gap, gap) <= spacings ** 2 * np.maximum(dot(pt.Su, pt.Su), dot(pt.Sv, pt.Sv))


def dot(a, b):
    """a . b of (3, ...) arrays, component first."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def newton(table: PatchTable, chain: list[int], P, start, eye) -> _Solution:
    """Solve S(ci, cj) + t R(ci, cj) = P on one layer's patches from ``start`` (n, 2).

    ``chain`` lists the layer and the layers of its path so far, first bounce first (for
    (k, m): [(k,), (k, m)]): the first gives the reflection point, all of them its eye
    derivative. Vectors are component-major (3, n) throughout: that layout makes the solver
    ~5x faster.
    """
    layer = chain[-1]
    P32 = np.ascontiguousarray(P.T, dtype=np.float32)
    with np.errstate(all="ignore"):
        ci, cj, t = _iterate(lambda u, v: _patch(table.hot, *_cell(table, layer, u, v)), P32, start)
        pt = patch_point(table, layer, ci, cj)
        F = P32 - pt.S - t * pt.R
        Ju, Jv = pt.Su + t * pt.Ru, pt.Sv + t * pt.Rv
        footprint = np.sqrt(np.minimum(dot(Ju, Ju), dot(Jv, Jv)))
        image = (dot(Ju, _cross(Jv, pt.R)) > 0).astype(np.int8)
        along = t * np.sqrt(dot(pt.R, pt.R))
        valid = (pt.ok & (np.sqrt(dot(F, F)) <= RESIDUAL_PIXELS * footprint)
                 & (along >= -footprint) & (along <= pt.length + footprint))
        local = pt.cell - layer * table.cells_per_layer
        segments = [_patch(table.hot, local + l * table.cells_per_layer, pt.fu, pt.fv) for l in chain]
        A = segments[0][0]
        jac, grad = _eye_derivatives(segments, Ju, Jv, pt.R, t, eye)
        depth = pt.before + along
        valid &= np.isfinite(depth) & np.isfinite(A).all(axis=0) & np.isfinite(jac).all(axis=(0, 1))
    return _Solution(valid, np.stack([ci, cj], axis=1).astype(np.float64), A.T.astype(np.float64),
                     depth.astype(np.float64), np.nan_to_num(jac.transpose(2, 0, 1)).astype(np.float64),
                     np.nan_to_num(grad.T).astype(np.float64), footprint.astype(np.float64), along.astype(np.float64),
                     image)


def _iterate(field, P32, start, damping: float = 0.0):
    """Newton's iteration on X(ci, cj, t) = S + t R = P from ``start`` (n, 2); ``field(ci, cj)``
    gives S, dS/dci, dS/dcj, R, dR/dci, dR/dcj (each (3, n)). ``damping``: else damped least
    squares (_step). Returns ci, cj, t (float32)."""
    ci = start[:, 0].astype(np.float32)
    cj = start[:, 1].astype(np.float32)
    S, _, _, R, _, _ = field(ci, cj)
    t = dot(P32 - S, R) / dot(R, R)
    # Iterate on the points still moving only: from a neighbour's answer most converge in two.
    act = np.arange(len(t))
    for _ in range(ITERATIONS):
        a_ci, a_cj, a_t = ci[act], cj[act], t[act]
        S, Su, Sv, R, Ru, Rv = field(a_ci, a_cj)
        F = np.take(P32, act, axis=1) - S - a_t * R  # right-hand side: J x = P - (S + t R)
        du, dv, dt = _step(Su + a_t * Ru, Sv + a_t * Rv, R, F, damping)
        big = np.maximum(np.abs(du), np.abs(dv))
        scale = np.minimum(1.0, TRUST_PIXELS / big)
        # A step into data that is not there (NaN), or off a singular patch (inf), leaves the
        # point where it was.
        ok = np.isfinite(du) & np.isfinite(dv) & np.isfinite(dt)
        ci[act] = np.where(ok, a_ci + du * scale, a_ci)
        cj[act] = np.where(ok, a_cj + dv * scale, a_cj)
        t[act] = np.where(ok, a_t + dt * scale, a_t)
        act = act[ok & (big > CONVERGED_PIXELS)]
        if len(act) == 0:
            break
    return ci, cj, t


def _step(a, b, c, F, damping: float):
    """The step x with J x = F, J = [a b c] (Newton), or with damping the least-squares step
    (J^T J + damping diag(J^T J)) x = J^T F (Levenberg-Marquardt: defined where J is singular,
    at a fold, and where F is out of its reach, past the fold)."""
    if damping == 0.0:
        return _solve3(a, b, c, F)
    cols = (a, b, c)
    normal = [np.stack([dot(x, y) * (1 + damping if x is y else 1) for y in cols]) for x in cols]
    return _solve3(*normal, np.stack([dot(x, F) for x in cols]))


def seen_from(S, Su, Sv, R, Ru, Rv, location, eye):
    """A first-bounce patch as the mirror reflects it for ``eye`` instead of the location it was
    traced from: S and its derivatives as they are (the mirror's points), and the reflected
    direction R_E = d - 2 N (N . d) with its derivatives, d the unit direction from ``eye`` to S,
    N the mirror's normal recovered from the stored ray (the bisector of R and the direction
    from ``location``). Vectors (3, n); R_E is a unit vector, so t is the distance after S."""
    Rlen = np.sqrt(dot(R, R))
    r = R / Rlen
    to_location = S - location[:, None]
    dl = np.sqrt(dot(to_location, to_location))
    d_location = to_location / dl
    m = r - d_location
    mlen = np.sqrt(dot(m, m))
    N = m / mlen
    to_eye = S - eye[:, None]
    de = np.sqrt(dot(to_eye, to_eye))
    d = to_eye / de
    Nd = dot(N, d)
    RE = d - 2 * N * Nd
    turned = []
    for Sx, Rx in ((Su, Ru), (Sv, Rv)):
        dm = (Rx - r * dot(r, Rx)) / Rlen - (Sx - d_location * dot(d_location, Sx)) / dl
        dN = (dm - N * dot(N, dm)) / mlen
        dd = (Sx - d * dot(d, Sx)) / de
        turned.append(dd - 2 * (dN * Nd + N * (dot(dN, d) + dot(N, dd))))
    return S, Su, Sv, RE, turned[0], turned[1]


def _field_at_eye(table: PatchTable, layer: int, location, eye):
    """A first-bounce layer's patches with the reflected directions for ``eye`` (seen_from)."""
    location = np.asarray(location, np.float32)
    eye = np.asarray(eye, np.float32)

    def field(ci, cj):
        return seen_from(*_patch(table.hot, *_cell(table, layer, ci, cj)), location, eye)

    return field


def newton_at_eye(table: PatchTable, layer: int, P, start, location, eye):
    """Solve S(ci, cj) + t R_E(ci, cj) = P on a first-bounce layer's patches, R_E the patch's
    reflected directions for ``eye`` (seen_from), from ``start`` (n, 2): the morph's answer
    made exact at the eye (morph.polish). Returns valid (n,), the reflection point (n, 3), the
    distance after it (n,) and the image (n,) int8, checked as newton() checks its answers."""
    P32 = np.ascontiguousarray(np.asarray(P).T, dtype=np.float32)
    field = _field_at_eye(table, layer, location, eye)
    with np.errstate(all="ignore"):
        ci, cj, t = _iterate(field, P32, start)
        pt = patch_point(table, layer, ci, cj)
        S, Su, Sv, R, Ru, Rv = field(ci, cj)
        F = P32 - S - t * R
        Ju, Jv = Su + t * Ru, Sv + t * Rv
        footprint = np.sqrt(np.minimum(dot(Ju, Ju), dot(Jv, Jv)))
        image = (dot(Ju, _cross(Jv, R)) > 0).astype(np.int8)
        valid = (pt.ok & (np.sqrt(dot(F, F)) <= RESIDUAL_PIXELS * footprint)
                 & (t >= -footprint) & (t <= pt.length + footprint) & np.isfinite(S).all(axis=0))
    return valid, S.T.astype(np.float64), t.astype(np.float64), image


def settle_at_eye(table: PatchTable, layer: int, P, start, location, eye, image: int):
    """Where the eye sees nearest a point that has no image at it (newton_at_eye found none):
    damped least squares on S + t R_E = P from ``start`` (n, 2) gives the mirror point whose
    reflected ray passes nearest P, and the point X = S + t R_E of that ray nearest it. Past a
    fold's caustic that ray lies on the fold: a triangle with a vertex on each side is drawn up
    to the fold with X in the vertex's place (past the mirror's edge the border cells' extension
    holds an answer, off the map: not settled). Returns settled (n,): on a valid patch, ahead of
    the mirror, within SETTLED_SPACINGS of the rays' wider spacing there, not where the eye grazes
    the mirror (SETTLE_GRAZING), and not an exact answer of the other ``image``; the reflection
    point (n, 3), the distance after it (n,) and X (n, 3)."""
    P32 = np.ascontiguousarray(np.asarray(P).T, dtype=np.float32)
    location, eye = np.asarray(location, np.float32), np.asarray(eye, np.float32)
    field = _field_at_eye(table, layer, location, eye)
    with np.errstate(all="ignore"):
        ci, cj, t = _iterate(field, P32, start, SETTLE_DAMPING)
        pt = patch_point(table, layer, ci, cj)
        S, Su, Sv, R, Ru, Rv = field(ci, cj)
        X = S + t * R
        miss = np.sqrt(dot(P32 - X, P32 - X))
        Ju, Jv = Su + t * Ru, Sv + t * Rv
        wide, narrow = np.sqrt(np.maximum(dot(Ju, Ju), dot(Jv, Jv))), np.sqrt(np.minimum(dot(Ju, Ju), dot(Jv, Jv)))
        other = (miss <= RESIDUAL_PIXELS * narrow) & ((dot(Ju, _cross(Jv, R)) > 0) != (image == 1))
        normal = _unit(_unit(pt.R) - _unit(pt.S - location[:, None]))  # the mirror's, as seen_from has it
        grazing = np.abs(dot(normal, _unit(S - eye[:, None]))) < SETTLE_GRAZING
        settled = (pt.ok & (miss <= SETTLED_SPACINGS * wide) & ~other & ~grazing & (t >= 0) & (t <= pt.length)
                   & np.isfinite(X).all(axis=0))
    return settled, S.T.astype(np.float64), t.astype(np.float64), X.T.astype(np.float64)


def pixel_gradient(table: PatchTable, layer: int, P, pixel) -> np.ndarray:
    """d (ci, cj) / d P at solved points, (n, 2, 3): how the ray-map coordinates of a point's
    reflection move with the point (rows of the inverse Newton Jacobian)."""
    P32 = np.ascontiguousarray(np.asarray(P).T, dtype=np.float32)
    cell, fu, fv = _cell(table, layer, pixel[:, 0].astype(np.float32), pixel[:, 1].astype(np.float32))
    S, Su, Sv, R, Ru, Rv = _patch(table.hot, cell, fu, fv)
    t = dot(P32 - S, R) / dot(R, R)
    Ju, Jv = Su + t * Ru, Sv + t * Rv
    with np.errstate(all="ignore"):
        det = dot(Ju, _cross(Jv, R))
        rows = np.stack([_cross(Jv, R) / det, _cross(R, Ju) / det])  # (2, 3, n)
    return np.nan_to_num(rows.transpose(2, 0, 1)).astype(np.float32)


def _solve3(a, b, c, y):
    """x with x0 a + x1 b + x2 c = y, by Cramer's rule (columns (3, n))."""
    bc = _cross(b, c)
    det = dot(a, bc)
    return dot(y, bc) / det, dot(a, _cross(y, c)) / det, dot(a, _cross(b, y)) / det


def _unit(x):
    return x / np.sqrt(dot(x, x))


def _dot_k(a, B):
    """a (3, n) dotted with each column of B (3, 3, n): (3, n)."""
    return np.einsum("in,ikn->kn", a, B)


def _eye_derivatives(segments, Ju, Jv, R, t, eye):
    """d A / d eye (3, 3, n; row i, column k = d A_i / d eye_k) and d (path after A) / d eye.

    Moving the eye by dE turns the ray arriving at the (fixed) first mirror point S1 by
    dd = -(I - d d^T) dE / |S1 - E|, so its reflection turns by dR = (I - 2 N N^T) dd. At each
    further mirror the ray's hit slides in that mirror's tangent plane,
        dS' = (I - R N'^T / (N' . R)) (dS + s dR),
    its normal turns with the mirror's curvature (shape operator from the patch: dN' = K dS'),
    and the reflection turns by dR' = (I - 2 N' N'^T) dR - 2 (N' (R . dN') + (R . N') dN').
    Keeping S + t R = P on the last segment then moves (ci, cj, t) by -J^-1 (dS + t dR), J the
    Newton Jacobian, and A = S1(ci, cj) with it. Normals come from the stored rays (the
    bisector of the incoming and outgoing directions). By Fermat's principle the path length
    from the eye changes by -d . dE, so the path after A changes by -d . dA.
    """
    S1, S1u, S1v, R1 = segments[0][:4]
    to = S1 - eye.astype(np.float32)[:, None]
    dist = np.sqrt(dot(to, to))
    d = to / dist
    r_prev = _unit(R1)
    n1 = _unit(r_prev - d)
    eye_basis = np.eye(3, dtype=np.float32)[:, :, None]
    dd = -(eye_basis - d[:, None, :] * d[None, :, :]) / dist
    dR = dd - 2 * n1[:, None, :] * _dot_k(n1, dd)[None]
    dS = np.zeros_like(dR)
    for previous, segment in zip(segments, segments[1:]):
        S, Su, Sv, Rj = segment[:4]
        r = _unit(Rj)
        m = r - r_prev
        m_len = np.sqrt(dot(m, m))
        n = m / m_len
        q = dS + np.sqrt(dot(S - previous[0], S - previous[0])) * dR
        dS = q - r_prev[:, None, :] * (_dot_k(n, q) / dot(n, r_prev))[None]
        # Shape operator: (du, dv) of the tangent move, then the normal's change along them.
        a, b, c = dot(Su, Su), dot(Su, Sv), dot(Sv, Sv)
        gu, gv = _dot_k(Su, dS), _dot_k(Sv, dS)
        det = a * c - b * b
        du, dv = (c * gu - b * gv) / det, (a * gv - b * gu) / det
        normal_change = []
        for k in (4, 5):  # d/du and d/dv of the bisector of this and the previous direction
            dr = (segment[k] - r * dot(r, segment[k])) / np.sqrt(dot(Rj, Rj))
            dp = (previous[k] - r_prev * dot(r_prev, previous[k])) / np.sqrt(dot(previous[3], previous[3]))
            dm = dr - dp
            normal_change.append((dm - n * dot(n, dm)) / m_len)
        dN = normal_change[0][:, None, :] * du[None] + normal_change[1][:, None, :] * dv[None]
        dR = (dR - 2 * n[:, None, :] * _dot_k(n, dR)[None]
              - 2 * (n[:, None, :] * _dot_k(r_prev, dN)[None] + dot(r_prev, n)[None, None, :] * dN))
        r_prev, previous = r, segment
    rhs = -(dS + t[None, None, :] * dR)
    jac = np.empty((3, 3, len(t)), np.float32)
    for k in range(3):
        du, dv, _ = _solve3(Ju, Jv, R, rhs[:, k])
        jac[:, k] = S1u * du + S1v * dv
    return jac, -_dot_k(d, jac)
