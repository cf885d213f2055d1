"""Projection of points at one sampling location: where the reflector shows each point.

For a point P and a layer, find continuous ray-map coordinates (ci, cj) and a distance t with
    S(ci, cj) + t R(ci, cj) = P
on the bilinear ray patches (patches.py): three equations, three unknowns, solved by Newton's
method from the closest seed ray of P's octree leaf (or from a guess, e.g. the answer at a
neighbouring location). The answer is exact up to the ray map's interpolation, not snapped to
a ray. A point is valid in a layer when the solution lies on a valid patch of that layer and
on the segment (between its start on the reflector and its end on the box or next mirror).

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
from .patches import PatchTable

# Newton iterations at most, the largest step (in ray-map pixels) one may take, and the step
# below which a point has converged and leaves the iteration.
ITERATIONS = 8
TRUST_PIXELS = 6.0
CONVERGED_PIXELS = 1e-3
# Converged when the point is this close to the solved ray, in ray-map pixels.
RESIDUAL_PIXELS = 0.01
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
    index: np.ndarray | None = None  # compact: the rows held, of ``size``
    size: int | None = None

    def _arrays(self):
        return [f.name for f in fields(self) if f.name not in ("layer", "index", "size") and getattr(self, f.name) is not None]

    def take(self, rows) -> "Projection":
        """The dense projection of the points ``rows`` only."""
        return Projection(self.layer, **{k: getattr(self, k)[rows] for k in self._arrays()})

    def compact(self) -> "Projection":
        """The valid rows only (a compact projection)."""
        if self.index is not None:
            return self
        rows = np.nonzero(self.valid)[0]
        return Projection(self.layer, **{k: getattr(self, k)[rows] for k in self._arrays()}, index=rows, size=len(self.valid))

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
        return Projection(self.layer, **out)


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

    @classmethod
    def empty(cls, n):
        return cls(np.zeros(n, bool), np.full((n, 2), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan),
                   np.zeros((n, 3, 3)), np.zeros((n, 3)), np.full(n, np.nan), np.full(n, np.nan))

    def take(self, idx) -> "_Solution":
        return _Solution(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    def assign(self, idx, other: "_Solution"):
        for f in fields(self):
            getattr(self, f.name)[idx] = getattr(other, f.name)

    def to_projection(self, layer, eye) -> Projection:
        d = self.reflection_point - eye
        unit = d / np.linalg.norm(d, axis=1, keepdims=True)
        return Projection(layer, self.valid, self.reflection_point, self.depth, eye + unit * self.depth[:, None],
                          self.pixel, self.jacobian, self.path_gradient, self.footprint, self.along)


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
        self._hit_boxes: dict[int, tuple] = {}
        # Per reflector, the first bounce's margin (charts.py); a seed of a later bounce is on it
        # where its pixel's first bounce is.
        self.margin = {p.reflector: p.margin for p in rays.planes if p.bounce == 1 and p.margin is not None and p.margin.any()}
        on = np.zeros(len(rays.planes) * w * w, bool)
        for i, p in enumerate(rays.planes):
            if p.reflector in self.margin:
                on[i * w * w:(i + 1) * w * w] = self.margin[p.reflector].ravel()
        self.seed_margin = on[t]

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

    def closest_seeds(self, points: np.ndarray, layer: int, own: bool = False, leaves=None) -> tuple[np.ndarray, np.ndarray]:
        """Per point, the closest seed segment of ``layer`` in its leaf (``own``: of those off
        the margin; ``leaves``: the points' octree leaves, when known): (seed ordinal or -1,
        distance)."""
        leaves = self.octree.locate(points) if leaves is None else leaves
        owner, seed = self.octree.candidates(leaves, layer)
        if own:
            keep = ~self.seed_margin[seed]
            owner, seed = owner[keep], seed[keep]
        rows = np.take(self.seed_table, seed, axis=1)
        w = np.take(np.ascontiguousarray(np.asarray(points).T, dtype=np.float32), owner, axis=1) - rows[0:3]
        t = np.minimum(np.maximum(_dot(w, rows[4:7]), 0.0), rows[3])
        d = w - t * rows[4:7]
        first, dist2 = segmented_argmin(_dot(d, d), owner, len(points))
        best = np.full(len(points), -1, np.int64)
        best[first >= 0] = seed[first[first >= 0]]
        return best, np.sqrt(dist2)

    def project(self, points, guesses: dict | None = None, owner=None) -> list[Projection]:
        """Project points in every layer of this location.

        ``guesses`` maps a layer tuple to (N, 2) ray-map coordinates to start from (NaN = none);
        points without a guess, or whose guess does not converge, start from the octree, and in
        a first-bounce layer, failing that, from their own place in the map (a point next to
        the mirror is nearly its own reflection). ``owner`` (N,) names the reflector each point
        lies on (-1: none); in a layer that ends on that reflector the point's trivial solution
        is not kept (the renderer draws reflectors in reflections, as portals).
        """
        P = np.asarray(points, np.float64)
        leaves = self.octree.locate(P)  # once for every layer
        out = []
        for l, layer in enumerate(self.layers):
            start = np.full((len(P), 2), np.nan, np.float32)
            if guesses is not None and layer in guesses:
                start[:] = guesses[layer]
            res = self._solve(P, l, start, leaves=leaves)
            retry = np.nonzero(~res.valid & np.isfinite(start[:, 0]))[0]
            if len(retry):
                res.assign(retry, self._solve(P[retry], l, np.full((len(retry), 2), np.nan, np.float32),
                                              leaves=leaves[retry]))
            last = np.nonzero(~res.valid)[0]
            if len(layer) == 1 and len(last):
                last = last[self._near_mirror(P[last], layer[0])]
            if len(layer) == 1 and len(last):
                ci, cj, front = self.rays.cameras[layer[0]].project(P[last])
                last = last[front]
                here = np.stack([ci[front], cj[front]], axis=1).astype(np.float32)
                res.assign(last, self._solve(P[last], l, here))
            res = self._own_images(P, l, res, leaves)
            if owner is not None:
                # Any reflector, not only the layer's last: a chart's map sees its neighbours' margins.
                trivial = trivial_distance(self.octree.lo, self.octree.hi)
                res.valid &= ~((np.asarray(owner) >= 0) & (res.along < trivial))
            out.append(res.to_projection(layer, self.rays.eye))
        return out

    def _own_images(self, P, l, res: _Solution, leaves) -> _Solution:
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
        again = self._solve(P[marg], l, np.full((len(marg), 2), np.nan, np.float32), own=True, leaves=leaves[marg])
        better = again.valid & ~self._on_margin(again.pixel, k)
        res.assign(marg[better], again.take(better))
        return res

    def _on_margin(self, pixel, reflector: int) -> np.ndarray:
        """(n,) bool: continuous ray-map coordinates whose nearest texel is on the margin."""
        margin = self.margin[reflector]
        ij = np.clip(np.rint(np.nan_to_num(pixel)).astype(np.int64), 0, margin.shape[0] - 1)
        return margin[ij[:, 0], ij[:, 1]]

    def _solve(self, P, l, start, own: bool = False, leaves=None) -> _Solution:
        need = np.nonzero(np.isnan(start[:, 0]))[0]
        if len(need):
            seed, _ = self.closest_seeds(P[need], l, own, None if leaves is None else leaves[need])
            start = start.copy()
            start[need[seed >= 0]] = self.seed_pixel[seed[seed >= 0]]
        sol = _Solution.empty(len(P))
        run = np.nonzero(np.isfinite(start[:, 0]))[0]
        if len(run):
            layer = self.layers[l]
            chain = [self.layers.index(layer[:j]) for j in range(1, len(layer) + 1)]
            sol.assign(run, newton(self.patches, chain, P[run], start[run], self.rays.eye))
        return sol


def trivial_distance(lo, hi) -> float:
    """Under this distance after its last bounce a point on the reflector a layer ends on is its
    own, trivial, image (TRIVIAL_SHARE of the scene box's diagonal)."""
    return TRIVIAL_SHARE * float(np.linalg.norm(np.asarray(hi, np.float64) - np.asarray(lo, np.float64)))


def segmented_argmin(values: np.ndarray, owner: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """For ragged groups (``owner`` ascending), the index of each group's minimum and the minimum."""
    counts = np.bincount(owner, minlength=n)
    starts = np.cumsum(counts) - counts
    has = counts > 0
    mins = np.full(n, np.inf, values.dtype if len(values) else np.float64)
    first = np.full(n, -1, np.int64)
    if has.any():
        mins[has] = np.minimum.reduceat(values, starts[has])
        idx = np.where(values <= mins[owner], np.arange(len(values)), len(values))
        first[has] = np.minimum.reduceat(idx, starts[has])
    return first, mins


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


def _dot(a, b):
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
    ci = start[:, 0].astype(np.float32)
    cj = start[:, 1].astype(np.float32)
    cell, fu, fv = _cell(table, layer, ci, cj)
    S, _, _, R, _, _ = _patch(table.hot, cell, fu, fv)
    t = _dot(P32 - S, R) / _dot(R, R)
    with np.errstate(all="ignore"):
        # Iterate on the points still moving only: from a neighbour's answer most converge in two.
        act = np.arange(len(t))
        for _ in range(ITERATIONS):
            a_ci, a_cj, a_t = ci[act], cj[act], t[act]
            cell, fu, fv = _cell(table, layer, a_ci, a_cj)
            S, Su, Sv, R, Ru, Rv = _patch(table.hot, cell, fu, fv)
            F = np.take(P32, act, axis=1) - S - a_t * R  # right-hand side: J x = P - (S + t R)
            du, dv, dt = _solve3(Su + a_t * Ru, Sv + a_t * Rv, R, F)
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
        pt = patch_point(table, layer, ci, cj)
        F = P32 - pt.S - t * pt.R
        Ju, Jv = pt.Su + t * pt.Ru, pt.Sv + t * pt.Rv
        footprint = np.sqrt(np.minimum(_dot(Ju, Ju), _dot(Jv, Jv)))
        along = t * np.sqrt(_dot(pt.R, pt.R))
        valid = (pt.ok & (np.sqrt(_dot(F, F)) <= RESIDUAL_PIXELS * footprint)
                 & (along >= -footprint) & (along <= pt.length + footprint))
        local = pt.cell - layer * table.cells_per_layer
        segments = [_patch(table.hot, local + l * table.cells_per_layer, pt.fu, pt.fv) for l in chain]
        A = segments[0][0]
        jac, grad = _eye_derivatives(segments, Ju, Jv, pt.R, t, eye)
        depth = pt.before + along
        valid &= np.isfinite(depth) & np.isfinite(A).all(axis=0) & np.isfinite(jac).all(axis=(0, 1))
    return _Solution(valid, np.stack([ci, cj], axis=1).astype(np.float64), A.T.astype(np.float64),
                     depth.astype(np.float64), np.nan_to_num(jac.transpose(2, 0, 1)).astype(np.float64),
                     np.nan_to_num(grad.T).astype(np.float64), footprint.astype(np.float64), along.astype(np.float64))


def pixel_gradient(table: PatchTable, layer: int, P, pixel) -> np.ndarray:
    """d (ci, cj) / d P at solved points, (n, 2, 3): how the ray-map coordinates of a point's
    reflection move with the point (rows of the inverse Newton Jacobian)."""
    P32 = np.ascontiguousarray(np.asarray(P).T, dtype=np.float32)
    cell, fu, fv = _cell(table, layer, pixel[:, 0].astype(np.float32), pixel[:, 1].astype(np.float32))
    S, Su, Sv, R, Ru, Rv = _patch(table.hot, cell, fu, fv)
    t = _dot(P32 - S, R) / _dot(R, R)
    Ju, Jv = Su + t * Ru, Sv + t * Rv
    with np.errstate(all="ignore"):
        det = _dot(Ju, _cross(Jv, R))
        rows = np.stack([_cross(Jv, R) / det, _cross(R, Ju) / det])  # (2, 3, n)
    return np.nan_to_num(rows.transpose(2, 0, 1)).astype(np.float32)


def _solve3(a, b, c, y):
    """x with x0 a + x1 b + x2 c = y, by Cramer's rule (columns (3, n))."""
    bc = _cross(b, c)
    det = _dot(a, bc)
    return _dot(y, bc) / det, _dot(a, _cross(y, c)) / det, _dot(a, _cross(b, y)) / det


def _unit(x):
    return x / np.sqrt(_dot(x, x))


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
    dist = np.sqrt(_dot(to, to))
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
        m_len = np.sqrt(_dot(m, m))
        n = m / m_len
        q = dS + np.sqrt(_dot(S - previous[0], S - previous[0])) * dR
        dS = q - r_prev[:, None, :] * (_dot_k(n, q) / _dot(n, r_prev))[None]
        # Shape operator: (du, dv) of the tangent move, then the normal's change along them.
        a, b, c = _dot(Su, Su), _dot(Su, Sv), _dot(Sv, Sv)
        gu, gv = _dot_k(Su, dS), _dot_k(Sv, dS)
        det = a * c - b * b
        du, dv = (c * gu - b * gv) / det, (a * gv - b * gu) / det
        normal_change = []
        for k in (4, 5):  # d/du and d/dv of the bisector of this and the previous direction
            dr = (segment[k] - r * _dot(r, segment[k])) / np.sqrt(_dot(Rj, Rj))
            dp = (previous[k] - r_prev * _dot(r_prev, previous[k])) / np.sqrt(_dot(previous[3], previous[3]))
            dm = dr - dp
            normal_change.append((dm - n * _dot(n, dm)) / m_len)
        dN = normal_change[0][:, None, :] * du[None] + normal_change[1][:, None, :] * dv[None]
        dR = (dR - 2 * n[:, None, :] * _dot_k(n, dR)[None]
              - 2 * (n[:, None, :] * _dot_k(r_prev, dN)[None] + _dot(r_prev, n)[None, None, :] * dN))
        r_prev, previous = r, segment
    rhs = -(dS + t[None, None, :] * dR)
    jac = np.empty((3, 3, len(t)), np.float32)
    for k in range(3):
        du, dv, _ = _solve3(Ju, Jv, R, rhs[:, k])
        jac[:, k] = S1u * du + S1v * dv
    return jac, -_dot_k(d, jac)
