"""How far apart reflected rays are at least, per voxel of the scene box: a lower bound on the
rays' spacing at any point of the voxel, in any view of the refinement's probes, so that
refinement (subdivision.py) need not project the ends of an edge shorter than BOUNDARY_PIXELS
of it: such an edge is split by no test (it spans under 1.5 rays, so it is neither long in a
view nor across the edge of one, and where its ends are far apart in a map it is a fold).
A fine mesh (a scanned or sculpted floor) then costs a projection only where rays crowd.

The spacing is the one projection.py reports: at a point X = S(u, v) + t R(u, v) of a cell's
bilinear patch (patches.py), the shorter of |J_u| and |J_v|, J_u = S_u + t R_u. Along one map
axis, |J_u|^2 = alpha + 2 beta t + gamma t^2 with alpha = |S_u|^2, beta = S_u . R_u,
gamma = |R_u|^2, and S_u, R_u linear across the cell (S_u = b + d v), so each coefficient has
an exact least over the cell (beta a greatest too, for t < 0), and
    |J_u|^2 >= alpha_min + 2 beta_min t + gamma_min t^2      for t >= 0
at every point of the cell. Its least is kept per cell over *bins* of t (geometric: a ray's
spacing grows about linearly along it), and per seed of a probe's ray octree (octree.py) the
least over its *window*, the cells within half a seed stride (its block, where the seed is central).
The window's rays lie within rho(t) = rho_0 + rho_1 t of the seed's ray (their largest start
and direction offsets), nearly square to it, so a point of a box seen through the window has
its t where the seed's ray comes within rho(t) of the box, and within rho_0 of where the box
projects onto the ray. A voxel's bound is the least, over the entries of the leaves it meets,
of the seed's window's bins at the t of the part of the leaf in the voxel, over every probe.
A cell whose rays crowd far closer than its layer's typically do (SPECIAL: a caustic, where the
spacing goes to 0, or a halo's crossing rays) is left out of the windows and marks only the
voxels its own rays pass, piece by piece of t, so that it does not lower a whole window's
reach; so does a cell in no window. The bound holds where a point's cell lies in the window of
a seed its leaf lists (the octree's tubes, capped, cover the map's rays: assumed, as reach.py
assumes it); SAFETY allows for float32 round-off.
A voxel no leaf with seeds meets holds no ray (reach.py): infinite, since no edge there is seen.

Voxels: RESOLUTION per side of the scene box, [x, y, z] indexing. Kept beside the cache like
the reach grid (derived.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import ragged
from .errors import stop_if_cancelled
from .projection import dot
from .workers import WORKERS

# Voxels per side: a 10 m box in 31 cm voxels, about the octree's fixed depth (2^5 per side).
LEVEL = 5
RESOLUTION = 2 ** LEVEL
# The share of the bound taken as the voxel's (see the docstring): on the bench's floor the
# bound reaches at most 0.96 of the footprint projection finds (18k points seen in the sphere).
SAFETY = 0.9
# The bins of t along a ray the bound is kept per (_bin_edges): the first ends at this share
# of the scene box diagonal, each next one is this much longer (a ray's spacing grows about
# linearly with t, so a bin's least is within ~25% of the spacing anywhere in it); 34 bins.
FIRST_BIN = 1e-3
BIN_RATIO = 1.25
# A cell whose rays crowd this much closer (in some bin) than its layer's median cell's is
# marked on its own (_special).
SPECIAL = 0.25
# Voxel marks (or seed and voxel pairs) made at a time: memory stays ~100 MB where a shallow
# leaf meets thousands of voxels or a caustic's fanning rays cross many.
PAIRS = 1_000_000
# Probes whose bounds are made at once: each holds its per-cell bins and voxel marks while it
# runs (the bowl's whole build peaked at 2.3 GB with two at once, on 2 cores), so the peak does
# not grow with the cores.
PROBES_AT_ONCE = 2
# Rows of PatchTable.hot: per axis of the map, the derivative's value at the cell's near edge
# and its change across the cell, for S then R (patches.py: X = a + b u + c v + d u v).
_AXES = (((3, 6), (9, 12), (15, 18), (21, 24)),  # d/du = b + d v
         ((6, 9), (9, 12), (18, 21), (21, 24)))  # d/dv = c + d u


@dataclass(frozen=True)
class Spacing:
    """Per voxel of the scene box (lo, hi), a lower bound on the reflected rays' spacing."""

    lo: np.ndarray
    hi: np.ndarray
    least: np.ndarray  # (R, R, R) float32, metres; 0 where rays may cross, inf: no ray passes

    @classmethod
    def of(cls, box, projectors, stride: int, enough: float = np.inf, cancel=None) -> "Spacing":
        """From the probes' LocationProjectors (their patches and octrees), one at a time on
        the engine's threads; ``stride``: the octrees' seed stride (windows of half of it).
        ``enough``: a spacing at which no edge refinement keeps is split any more (its longest
        over BOUNDARY_PIXELS): rays no closer than it are not marked (inf), which bounds the
        work where rays fan out. ``cancel`` (an Event) stops it between chunks of work
        (BuildCancelled)."""
        lo, hi = (np.asarray(b, np.float64) for b in box)
        per_probe = WORKERS.each(lambda projector: _location_least(projector, lo, hi, -(-stride // 2), enough, cancel),
                                 projectors, at_once=PROBES_AT_ONCE)
        least = np.minimum.reduce(per_probe) if per_probe else np.full((RESOLUTION,) * 3, np.inf)
        return cls(lo, hi, (SAFETY * least).astype(np.float32))

    def at(self, points: np.ndarray) -> np.ndarray:
        """(n,) the bound at each point (a point beyond the box: its nearest voxel's)."""
        R = RESOLUTION
        f = (np.asarray(points, np.float64) - self.lo) / ((self.hi - self.lo) / R)
        v = np.clip(np.floor(f).astype(np.int64), 0, R - 1)
        return self.least[v[:, 0], v[:, 1], v[:, 2]].astype(np.float64)


def _location_least(projector, lo, hi, half: int, enough: float, cancel=None) -> np.ndarray:
    """(R, R, R) one location's bound on the spacing (unscaled; inf where no ray passes, or
    none closer than ``enough``). ``half``: the windows' half width in cells."""
    patches = projector.patches
    out = np.full((RESOLUTION,) * 3, np.inf)
    edges = _bin_edges(lo, hi)
    n = patches.size - 1
    bounds = [_cell_bounds(patches.hot, patches.valid, axis) for axis in (0, 1)]
    per_cell = np.minimum(*(_binned(*b, edges) for b in bounds))
    per_cell[per_cell >= enough ** 2] = np.inf  # as good as no ray (Spacing.of)
    windows = _windows(projector, half)
    # A cell in no seed's window (a block whose seed is off its centre, at a layer's edge) is
    # marked on its own too.
    layer, _, wi, wj = windows
    covered = np.zeros((len(per_cell) // (n * n), n, n), bool)
    covered[layer[:, None, None], wi[:, :, None], wj[:, None, :]] = True
    special = _special(per_cell, n) | (np.isfinite(per_cell[:, 1]) & ~covered.reshape(-1))
    stop_if_cancelled(cancel)
    _seeded(out, lo, hi, projector, np.where(special[:, None], np.inf, per_cell), edges, windows, cancel)
    _rasterized(out, lo, hi, patches, np.nonzero(special & np.isfinite(per_cell).any(axis=1))[0], bounds,
                float(((hi - lo) / RESOLUTION).min()), enough, cancel)
    return out


def _special(per_cell, n: int) -> np.ndarray:
    """(cells,) bool: cells whose rays crowd SPECIAL times closer in some bin than the layer's
    median (a caustic, a halo's crossing rays): each marks only where its own rays pass, so it
    does not lower the bound over its whole window."""
    by_layer = per_cell.reshape(-1, n * n, per_cell.shape[1])
    low = by_layer <= 0
    for l, cells in enumerate(by_layer):
        valid = np.isfinite(cells).all(axis=1)
        if valid.any():
            low[l] |= cells < SPECIAL ** 2 * np.median(cells[valid], axis=0)
    return low.any(axis=2).reshape(-1)


def _windows(projector, half: int):
    """Per seed of the octree: its layer, its cell's column j, and its window's rows and
    columns (half cells either side, clipped to the map)."""
    n, w = projector.patches.size - 1, projector.patches.size
    texel = projector.octree.seeds.astype(np.int64)
    plane, i, j = texel // (w * w), (texel % (w * w)) // w, texel % w
    layer = np.stack([p.layer for p in projector.rays.planes])[plane, i, j].astype(np.int64) \
        if projector.rays.planes else np.zeros(0, np.int64)
    span = np.arange(-half, half + 1)
    i, j = np.minimum(i, n - 1), np.minimum(j, n - 1)
    return layer, j, np.clip(i[:, None] + span, 0, n - 1), np.clip(j[:, None] + span, 0, n - 1)


def _seeded(out, lo, hi, projector, per_cell, edges, windows, cancel=None):
    """out lowered per voxel to the least, over the entries of the leaves it meets, of the
    seed's window's bound over the t where the seed's ray nears the leaf in it (docstring)."""
    octree, patches = projector.octree, projector.patches
    n = patches.size - 1
    if len(octree.entries) == 0:
        return
    layer, j, wi, wj = windows
    rows = _sliding_min(per_cell.reshape(-1, n, n, per_cell.shape[1]), wj.shape[1] // 2)  # least over j's window
    per_seed = rows[layer[:, None], wi, j[:, None]].min(axis=1)  # (seeds, bins)
    rho0, rho1 = _window_spread(projector, layer, wi, wj)
    # Per leaf, the voxels it meets; per (voxel, entry of the leaf) the part of the leaf's box
    # in the voxel, and the t at which the seed's window may pass it (_window_t). Only entries
    # whose window bounds anything (below ``enough``), a bounded number of pairs at a time.
    useful = np.isfinite(per_seed).any(axis=1)
    counts = np.diff(octree.offsets.astype(np.int64)).reshape(-1, octree.n_layers).sum(axis=1)
    starts = octree.offsets.astype(np.int64)[np.arange(len(counts)) * octree.n_layers]
    owner, k = ragged.expand(counts)
    entry = octree.entries.astype(np.int64)[starts[owner] + k]
    keep = useful[entry]
    owner, entry = owner[keep], entry[keep]  # (leaf, seed) of the useful entries, by leaf
    leaf, first_entry, per_leaf = np.unique(owner, return_index=True, return_counts=True)
    if len(leaf) == 0:
        return
    leaf_lo, leaf_size = octree.leaf_boxes()
    leaf_lo, leaf_hi = leaf_lo[leaf], leaf_lo[leaf] + leaf_size[leaf]
    size = (hi - lo) / RESOLUTION
    first, last = _voxel_range(lo, size, leaf_lo, leaf_hi)
    work = (last - first).prod(axis=1) * per_leaf  # pairs per leaf
    table = projector.seed_table.astype(np.float64)  # S.xyz, length, R.xyz per seed
    bins = len(edges) - 1
    for part in _chunks(work, PAIRS):
        stop_if_cancelled(cancel)
        pair, ijk = _expand(first[part], last[part] - first[part])
        pair = part[pair]
        box_lo = np.maximum(leaf_lo[pair], lo + ijk * size)
        box_hi = np.minimum(leaf_hi[pair], lo + (ijk + 1) * size)
        at, k = ragged.expand(per_leaf[pair])
        seed = entry[first_entry[pair][at] + k]
        t0, t1 = _window_t(table[0:3, seed].T, table[4:7, seed].T, rho0[seed], rho1[seed], box_lo[at], box_hi[at])
        # The bins the t range meets (the first, behind the rays' starts, where it reaches t = 0).
        first_bin = np.clip(np.searchsorted(edges, t0, "left") - 1, 0, bins - 1)
        last_bin = np.clip(np.searchsorted(edges, t1, "right") - 1, 0, bins - 1)
        value = np.where(t1 >= t0, _range_min(per_seed, seed, first_bin, last_bin), np.inf)
        voxel = ijk[at]
        np.minimum.at(out, (voxel[:, 0], voxel[:, 1], voxel[:, 2]), np.sqrt(np.maximum(value, 0.0)))


def _chunks(work, most: int):
    """Consecutive index ranges of ``work`` (per item) summing to about ``most`` each (an item
    above it alone)."""
    if len(work) == 0:
        return []
    total = np.cumsum(work)
    cut = np.searchsorted(total, np.arange(most, int(total[-1]), most), "right")
    bounds = np.unique(np.concatenate([[0], cut, [len(work)]]))
    return [np.arange(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def _range_min(values, row, first, last):
    """min of values[row, first..last] (inclusive, first <= last), by a sparse table over the
    columns: two lookups per query."""
    tables = [values]
    while 2 ** len(tables) <= values.shape[1]:
        prev, h = tables[-1], 2 ** (len(tables) - 1)
        tables.append(np.minimum(prev[:, :-h], prev[:, h:]))
    last = np.maximum(last, first)
    level = np.floor(np.log2(last - first + 1)).astype(np.int64)
    out = np.full(len(row), np.inf)
    for l in np.unique(level):
        q = np.nonzero(level == l)[0]
        table = tables[l]
        out[q] = np.minimum(table[row[q], first[q]], table[row[q], last[q] - 2 ** l + 1])
    return out


def _voxel_range(lo, size, box_lo, box_hi):
    """Per box, the first and one-past-last voxel (ijk) it meets."""
    a = np.clip(np.floor((box_lo - lo) / size + 1e-6).astype(np.int64), 0, RESOLUTION - 1)
    b = np.clip(np.ceil((box_hi - lo) / size - 1e-6).astype(np.int64), a + 1, RESOLUTION)
    return a, b


def _expand(first, extent):
    """Per box of voxels (first ijk, extent), its voxels: (box of each, ijk)."""
    owner, k = ragged.expand(extent.prod(axis=1))
    ex = extent[owner]
    return owner, first[owner] + np.stack([k // (ex[:, 1] * ex[:, 2]), (k // ex[:, 2]) % ex[:, 1], k % ex[:, 2]], axis=1)


def _rasterized(out, lo, hi, patches, cells, bounds, h: float, enough: float, cancel=None):
    """out lowered by single cells: per cell, its rays cut into pieces of t ``h`` long (a
    voxel's side), each the box around its four corner rays over the piece (the bilinear patch
    lies within their hull) with the cell's least bound over it (those below ``enough``)."""
    n = patches.size - 1
    for part in _chunks(np.ones(len(cells), np.int64), PAIRS // 64):
        stop_if_cancelled(cancel)
        c_all = cells[part]
        layer, ij = c_all // (n * n), c_all % (n * n)
        i, j = ij // n, ij % n
        corners = np.stack([patches.texels[layer, i + di, j + dj] for di in (0, 1) for dj in (0, 1)], axis=1)
        S, R = corners[..., 0:3].astype(np.float64), corners[..., 3:6].astype(np.float64)
        step = np.maximum(bounds[0][4][c_all], bounds[1][4][c_all])
        span = corners[..., 7].astype(np.float64).max(axis=1) + 2 * step  # from -step to the longest + step
        c, k = ragged.expand(np.ceil(span / h).astype(np.int64))
        ta = -step[c] + k * h
        tb = ta + h
        value = np.minimum(*(_least_on(*(x[c_all][c] for x in b[:4]), ta, tb) for b in bounds))
        low = np.nonzero(value < enough ** 2)[0]
        c, ta, tb, value = c[low], ta[low], tb[low], value[low]
        points = np.concatenate([S[c] + t[:, None, None] * R[c] for t in (ta, tb)], axis=1)  # (m, 8, 3)
        _mark(out, lo, hi, points.min(axis=1), points.max(axis=1), value)


def _least_on(alpha, beta_min, beta_max, gamma, t0, t1):
    """min over t in [t0, t1] of the bound alpha + 2 beta t + gamma t^2, beta = beta_min for
    t >= 0 and beta_max below (each piece convex)."""
    ahead = _least_of(alpha, beta_min, gamma, np.maximum(t0, 0.0), np.maximum(t1, 0.0))
    behind = _least_of(alpha, beta_max, gamma, np.minimum(t0, 0.0), np.minimum(t1, 0.0))
    return np.minimum(np.where(t1 >= 0, ahead, np.inf), np.where(t0 < 0, behind, np.inf))


def _mark(out, lo, hi, box_lo, box_hi, values):
    """out (R, R, R) lowered to sqrt(value) on every voxel each box [box_lo, box_hi] meets."""
    if len(values) == 0:
        return
    first, last = _voxel_range(lo, (hi - lo) / RESOLUTION, box_lo, box_hi)
    root = np.sqrt(np.maximum(values, 0.0))
    for part in _chunks((last - first).prod(axis=1), PAIRS):
        owner, ijk = _expand(first[part], last[part] - first[part])
        np.minimum.at(out, (ijk[:, 0], ijk[:, 1], ijk[:, 2]), root[part][owner])


def _bin_edges(lo, hi) -> np.ndarray:
    """Edges of the bins of t the bound is taken over: behind the rays' starts (from -inf, see
    _binned), then from 0 geometrically, FIRST_BIN of the scene box diagonal first, BIN_RATIO
    apart, to beyond the diagonal (no ray in the box is longer)."""
    diagonal = float(np.linalg.norm(hi - lo))
    count = int(np.ceil(np.log(1.0 / FIRST_BIN) / np.log(BIN_RATIO))) + 1
    return np.concatenate([[-np.inf, 0.0], FIRST_BIN * diagonal * BIN_RATIO ** np.arange(count), [np.inf]])


def _binned(alpha, beta_min, beta_max, gamma, step, edges):
    """(cells, bins): per cell the least of its bound on |J|^2 over each bin of t; the first
    bin is t from -step (the cell's largest start step: projection.py sees a point up to a
    footprint behind a ray's start) to 0."""
    out = np.empty((len(alpha), len(edges) - 1), np.float32)  # cells x 34 bins: float32 halves it
    for k in range(len(edges) - 1):
        out[:, k] = _least_on(alpha, beta_min, beta_max, gamma, -step if k == 0 else edges[k], edges[k + 1])
    return out


def _sliding_min(a, half: int):
    """Least over j - half .. j + half (clipped) along axis 2 of (L, n, n, bins)."""
    out = a.copy()
    for s in range(1, half + 1):
        np.minimum(out[:, :, s:], a[:, :, :-s], out=out[:, :, s:])
        np.minimum(out[:, :, :-s], a[:, :, s:], out=out[:, :, :-s])
    return out


def _cell_bounds(hot, valid, axis: int):
    """Per cell, bounds over the cell on |J|^2's coefficients along one map axis (the module
    docstring): alpha_min, beta_min, beta_max, gamma_min, and the largest |S_u| (invalid cells
    never bound: alpha inf)."""
    (s0, s1), (ds0, ds1), (r0, r1), (dr0, dr1) = _AXES[axis]
    S, dS, R, dR = (hot[a:b].astype(np.float64) for a, b in ((s0, s1), (ds0, ds1), (r0, r1), (dr0, dr1)))
    alpha, gamma = _least_square(S, dS), _least_square(R, dR)
    # beta(s) = (S + s dS) . (R + s dR) = p + q s + r s^2 on s in [0, 1].
    p, q, r = dot(S, R), dot(S, dR) + dot(dS, R), dot(dS, dR)
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(r != 0, np.clip(-q / (2 * r), 0.0, 1.0), 0.0)
    values = np.stack([p, p + q + r, p + q * vertex + r * vertex ** 2])
    ok = valid & np.isfinite(values).all(axis=0) & np.isfinite(alpha) & np.isfinite(gamma)
    step = np.maximum(np.sqrt(dot(S, S)), np.sqrt(dot(S + dS, S + dS)))
    return (np.where(ok, alpha, np.inf), np.where(ok, values.min(axis=0), 0.0),
            np.where(ok, values.max(axis=0), 0.0), np.where(ok, gamma, 0.0), np.where(ok, step, 0.0))


def _least_square(x, dx):
    """min over s in [0, 1] of |x + s dx|^2 (vectors (3, n))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(np.nan_to_num(-dot(x, dx) / dot(dx, dx)), 0.0, 1.0)
    y = x + s * dx
    return dot(y, y)


def _window_spread(projector, layer, wi, wj):
    """Per seed, rho_0 and rho_1: the largest start and direction offsets from the seed's ray
    of the texels of its window's cells (the window and one texel more)."""
    texels, ok = projector.patches.texels, projector.patches.texel_valid
    w = texels.shape[1]
    ti = np.clip(np.concatenate([wi, wi[:, -1:] + 1], axis=1), 0, w - 1)
    tj = np.clip(np.concatenate([wj, wj[:, -1:] + 1], axis=1), 0, w - 1)
    x = texels[layer[:, None, None], ti[:, :, None], tj[:, None, :]].astype(np.float64)  # (seeds, k, k, 8)
    good = ok[layer[:, None, None], ti[:, :, None], tj[:, None, :]]
    S = projector.seed_table[0:3].T.astype(np.float64)[:, None, None]
    R = projector.seed_table[4:7].T.astype(np.float64)[:, None, None]
    far = lambda d: np.where(good, np.linalg.norm(d, axis=3), 0.0).max(axis=(1, 2))
    return far(x[..., 0:3] - S), far(x[..., 3:6] - R)


def _window_t(S, R, rho0, rho1, lo, hi):
    """(t0, t1): the t at which a window's ray (within rho0 + rho1 t of the seed's ray S + t R,
    R a unit vector, and its own direction within rho1 of R) may pass a point of the box
    [lo, hi]: where the seed's ray comes within rho(t) of the box, and, since the offset is
    nearly square to R, within rho0 (and rho1^2 t) of where the box projects onto the ray."""
    t0, t1 = _near_box(S, R, rho0, rho1, lo, hi)
    a, b = (lo - S) * R, (hi - S) * R  # the box's corners projected, axis by axis
    near, far = np.minimum(a, b).sum(axis=1), np.maximum(a, b).sum(axis=1)
    shrink = np.maximum(1.0 - rho1 ** 2, 0.0)
    with np.errstate(divide="ignore"):
        top = np.where(shrink > 0, (far + rho0) / shrink, np.inf)
    return np.maximum(t0, near - rho0), np.minimum(t1, top)


def _near_box(S, R, rho0, rho1, lo, hi):
    """(t0, t1): where S + t R (t >= 0, rows) lies within rho0 + rho1 t of the box [lo, hi] on
    every axis; empty when t1 < t0."""
    t0 = np.zeros(len(S))
    t1 = np.full(len(S), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            # lo - rho(t) <= S + t R  and  S + t R <= hi + rho(t): a t >= b each.
            for a, b in ((R[:, k] + rho1, lo[:, k] - rho0 - S[:, k]), (-(R[:, k] - rho1), S[:, k] - hi[:, k] - rho0)):
                bound = b / a
                t0 = np.where(a > 0, np.maximum(t0, bound), t0)
                t1 = np.where(a < 0, np.minimum(t1, bound), t1)
                t1 = np.where((a == 0) & (b > 0), -np.inf, t1)
    return t0, t1


def _least_of(alpha, beta, gamma, t0, t1):
    """min over t in [t0, t1] of alpha + 2 beta t + gamma t^2 (gamma >= 0; where it is 0, a
    line: least at the end it falls towards, -inf if that end is infinite)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        vertex = np.where(gamma > 0, -beta / np.where(gamma > 0, gamma, 1.0), np.where(beta < 0, np.inf, -np.inf))
        t = np.clip(vertex, t0, np.maximum(t0, t1))
        return np.where(np.isinf(t), -np.inf, alpha + t * (2 * beta + gamma * t))
