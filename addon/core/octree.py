"""The ray octree of one sampling location.

Leaves list the *seed* rays (every ``stride``-th ray of each map, one per stride x stride block
and layer) whose tolerance tube passes through them. The tube of a seed is its segment
thickened by the distance to its neighbouring seeds, so a point that lies among the map's
rays anywhere finds at least one seed in its leaf; projection then refines from the closest
seed on the full-resolution map (see projection.py). The tree is built top-down: a node splits
while it holds more than ``max_leaf`` seeds, so sparse space stays coarse and the cells at the
mirror, where every reflected ray starts, get fine.

Flat arrays only (they go to disk and, later, to the GPU):
    node[n]    >= 0: first of 8 children (octant bits x=1, y=2, z=4); -1: empty leaf;
               <= -2: leaf number -2 - node[n]
    offsets    CSR over (leaf, layer): entries of leaf f, layer l are
               entries[offsets[f * L + l] : offsets[f * L + l + 1]]
    entries    seed ordinals, sorted by (leaf, layer, seed)
    seeds      global texel of each seed: plane * W * W + i * W + j
    tubes      (seeds, 2) tube radius of each seed, r0 + r1 t along its segment
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import ragged
from .location import LocationRays

# Tube radius = this times the largest distance to a neighbouring seed: a point among four
# seeds is at most ~0.71 spacings from the nearest one.
_TUBE = 0.75
# A crowded node splits when its seeds enter at most this many of its 8 children on average.
_SPLIT_GAIN = 2.0
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], np.float64)


@dataclass(eq=False)
class RayOctree:
    lo: np.ndarray
    hi: np.ndarray
    n_layers: int
    node: np.ndarray
    offsets: np.ndarray
    entries: np.ndarray
    seeds: np.ndarray
    tubes: np.ndarray
    _top: np.ndarray | None = field(default=None, repr=False)

    ARRAYS = ("node", "offsets", "entries", "seeds", "tubes")

    # -- build ---------------------------------------------------------------------------------

    @classmethod
    def build(cls, rays: LocationRays, box, stride: int, depth: int, extra_depth: int, max_leaf: int) -> "RayOctree":
        """Crowded nodes always split down to ``depth``; below it, up to ``extra_depth`` more
        levels, only where a split separates the seeds."""
        lo, hi = (np.asarray(b, np.float64) for b in box)
        # Near a silhouette neighbouring rays diverge fast; a thicker tube than two cells of the
        # uniform level would copy such a seed into a large part of the tree.
        cap = 2.0 * float((hi - lo).min()) / 2 ** depth
        seeds, layer, S, R, L, r0, r1 = _pick_seeds(rays, stride, cap)
        max_depth = depth + extra_depth
        n_layers = max(len(rays.layers), 1)
        # Work list of (node, seed) pairs, level by level; nodes of one level share their size.
        node_lo = lo[None, :]
        node = np.full(1, -1, np.int64)
        pair_node = np.zeros(len(seeds), np.int64)
        pair_seed = np.arange(len(seeds))
        finals_node, finals_seed = [], []
        size = hi - lo
        for level in range(max_depth + 1):
            counts = np.bincount(pair_node, minlength=len(node))
            crowded = np.nonzero(counts > max_leaf)[0] if level < max_depth else np.zeros(0, np.int64)
            go = np.isin(pair_node, crowded)
            pn, ps = pair_node[go], pair_seed[go]
            mask = _child_masks(node_lo[pn], size, S[ps], R[ps], L[ps], r0[ps], r1[ps])
            # Split only where it separates the seeds: thick tubes that enter every child
            # would otherwise be copied down to the last level.
            spread = np.bincount(pn, weights=_POPCOUNT[mask], minlength=len(node))
            split = crowded if level < depth else crowded[spread[crowded] <= _SPLIT_GAIN * counts[crowded]]
            go[go] = np.isin(pn, split)
            keep = np.isin(pn, split)
            pn, ps, mask = pn[keep], ps[keep], mask[keep]
            finals_node.append(pair_node[~go])
            finals_seed.append(pair_seed[~go])
            if len(split) == 0:
                break
            node[split] = len(node) + 8 * np.arange(len(split))
            half = size / 2
            child_lo = node_lo[split][:, None, :] + _OCTANTS[None, :, :] * half
            node_lo = np.concatenate([node_lo, child_lo.reshape(-1, 3)])
            node = np.concatenate([node, np.full(8 * len(split), -1, np.int64)])
            pi, ci = np.nonzero((mask[:, None] >> np.arange(8, dtype=np.uint8)) & 1)
            pair_node = node[pn[pi]] + ci
            pair_seed = ps[pi]
            size = half
        leaf_node = np.concatenate(finals_node)
        leaf_seed = np.concatenate(finals_seed)
        occupied = np.unique(leaf_node)
        leaf_no = np.full(len(node), -1, np.int64)
        leaf_no[occupied] = np.arange(len(occupied))
        node[occupied] = -2 - leaf_no[occupied]
        key = leaf_no[leaf_node] * n_layers + layer[leaf_seed]
        order = np.lexsort((leaf_seed, key))
        offsets = np.zeros(len(occupied) * n_layers + 1, np.int64)
        np.cumsum(np.bincount(key, minlength=len(occupied) * n_layers), out=offsets[1:])
        entry_type = np.uint16 if len(seeds) < 1 << 16 else np.uint32
        return cls(lo, hi, n_layers, node.astype(np.int32), offsets.astype(np.uint32),
                   leaf_seed[order].astype(entry_type), seeds.astype(np.uint32),
                   np.stack([r0, r1], axis=1).astype(np.float32))

    # -- query ---------------------------------------------------------------------------------

    def locate(self, points: np.ndarray) -> np.ndarray:
        """Leaf number of each point, -1 for empty leaves and points outside the box."""
        p = np.asarray(points, np.float64)
        inside = np.all((p >= self.lo) & (p <= self.hi), axis=1)
        idx = np.nonzero(inside)[0]
        top, level = self._top_table()
        g = 1 << level
        size = (self.hi - self.lo) / g
        ijk = np.minimum(((p[idx] - self.lo) / size).astype(np.int64), g - 1)
        cur = top[(ijk[:, 2] * g + ijk[:, 1]) * g + ijk[:, 0]]
        cur = self._descend(p[idx], cur, self.lo + ijk * size, size)
        out = np.full(len(p), -1, np.int64)
        v = self.node[cur]
        out[idx] = np.where(v <= -2, -2 - v, -1)
        return out

    def _descend(self, q, cur, lo, size, max_levels: int = 64):
        """Walk points from nodes ``cur`` (boxes lo, size) down to their leaves."""
        lo = lo.copy()
        for _ in range(max_levels):
            v = self.node[cur]
            inner = np.nonzero(v >= 0)[0]
            if len(inner) == 0:
                break
            size = size / 2
            bits = q[inner] >= lo[inner] + size
            lo[inner] += bits * size
            cur[inner] = v[inner] + bits @ np.array([1, 2, 4])
        return cur

    def _top_table(self, level: int = 5):
        """Node holding each cell of a uniform 2^level grid: skips the tree's first levels."""
        if self._top is None:
            g = 1 << level
            size = (self.hi - self.lo) / g
            k, j, i = np.meshgrid(np.arange(g), np.arange(g), np.arange(g), indexing="ij")
            ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
            centres = self.lo + (ijk + 0.5) * size
            self._top = self._descend(centres, np.zeros(len(ijk), np.int64), np.broadcast_to(self.lo, centres.shape),
                                      self.hi - self.lo, max_levels=level)
        return self._top, level

    def candidates(self, leaves: np.ndarray, layer: int) -> tuple[np.ndarray, np.ndarray]:
        """Ragged candidate lists: (owner index into ``leaves``, seed ordinal) pairs."""
        ok = leaves >= 0
        base = np.where(ok, leaves, 0) * self.n_layers + layer
        start = np.where(ok, self.offsets[base], 0).astype(np.int64)
        count = np.where(ok, self.offsets[base + 1] - self.offsets[base], 0).astype(np.int64)
        owner, place = ragged.expand(count)
        return owner, self.entries[start[owner] + place].astype(np.int64)

    def leaf_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """(leaves, 3) lower corner and size of each leaf's box, by leaf number."""
        leaves = (len(self.offsets) - 1) // self.n_layers
        lo_out, size_out = np.zeros((leaves, 3)), np.zeros((leaves, 3))
        node = self.node.astype(np.int64)
        nodes, lo, size = np.zeros(1, np.int64), self.lo[None, :].astype(np.float64), self.hi - self.lo
        while len(nodes):
            code = node[nodes]
            leaf = code <= -2
            lo_out[-2 - code[leaf]], size_out[-2 - code[leaf]] = lo[leaf], size
            inner = code >= 0
            size = size / 2
            nodes = (code[inner][:, None] + np.arange(8)).ravel()
            lo = (lo[inner][:, None, :] + _OCTANTS[None, :, :] * size).reshape(-1, 3)
        return lo_out, size_out

    # -- storage and stats ---------------------------------------------------------------------

    def to_arrays(self, prefix: str = "oct_") -> dict[str, np.ndarray]:
        out = {prefix + k: getattr(self, k) for k in self.ARRAYS}
        out[prefix + "box"] = np.stack([self.lo, self.hi])
        out[prefix + "layers"] = np.array(self.n_layers)
        return out

    @classmethod
    def from_arrays(cls, a, prefix: str = "oct_") -> "RayOctree":
        box = np.asarray(a[prefix + "box"], np.float64)
        return cls(box[0], box[1], int(a[prefix + "layers"]), *(np.asarray(a[prefix + k]) for k in cls.ARRAYS))

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, k).nbytes for k in self.ARRAYS)

    def stats(self) -> dict:
        per_leaf = np.diff(self.offsets.astype(np.int64)).reshape(-1, self.n_layers).sum(axis=1)
        depth = self._leaf_depths()
        return {
            "nodes": int(len(self.node)),
            "leaves": int(len(per_leaf)),
            "seeds": int(len(self.seeds)),
            "entries": int(len(self.entries)),
            "rays_per_leaf_avg": float(per_leaf.mean()) if len(per_leaf) else 0.0,
            "rays_per_leaf_max": int(per_leaf.max()) if len(per_leaf) else 0,
            "max_depth": int(depth.max()) if len(depth) else 0,
            "bytes": int(self.nbytes),
        }

    def _leaf_depths(self) -> np.ndarray:
        depth = np.zeros(len(self.node), np.int64)
        frontier, level = np.zeros(1, np.int64), 0
        while len(frontier):
            depth[frontier] = level
            inner = frontier[self.node[frontier] >= 0]
            frontier = (self.node[inner][:, None] + np.arange(8)).reshape(-1)
            level += 1
        return depth[self.node <= -2]


_OCTANTS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], np.float64)


def _child_masks(lo, size, S, R, L, r0, r1) -> np.ndarray:
    """8-bit mask per (node, seed) pair: the children whose box meets the seed's tube.

    The segment, clipped to the node, is cut at the three mid-planes into at most four pieces,
    each inside one octant; a piece, thickened by its tube radius (linear in t, so extreme at
    the piece's ends), marks the children it reaches on each axis. Exact for a thin tube.
    """
    f32 = np.float32
    lo, S, R = lo.astype(f32), S.astype(f32), R.astype(f32)
    L, r0, r1 = L.astype(f32), r0.astype(f32), r1.astype(f32)
    half = (size / 2).astype(f32)
    mid = lo + half
    hi = mid + half
    rmax = (r0 + r1 * L)[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = f32(1) / R
        ta = (lo - rmax - S) * inv
        tb = (hi + rmax - S) * inv
        tc = (mid - S) * inv
    flat = R == 0
    t0 = np.maximum(np.where(flat, -np.inf, np.minimum(ta, tb)).max(axis=1), 0)
    t1 = np.minimum(np.where(flat, np.inf, np.maximum(ta, tb)).min(axis=1), L)
    c = np.minimum(np.maximum(np.where(flat, t0[:, None], tc), t0[:, None]), t1[:, None])
    # Sort the three cuts with a compare-swap network (np.sort on tiny rows is slow).
    a, b, d = c[:, 0], c[:, 1], c[:, 2]
    a, b = np.minimum(a, b), np.maximum(a, b)
    b, d = np.minimum(b, d), np.maximum(b, d)
    a, b = np.minimum(a, b), np.maximum(a, b)
    ts = np.stack([t0, a, b, d, t1], axis=1)
    p = S[:, None, :] + ts[..., None] * R[:, None, :]
    rad = (r0[:, None] + r1[:, None] * ts)[..., None]
    low_end, high_end = p - rad, p + rad
    least = np.minimum(low_end[:, :-1], low_end[:, 1:])
    most = np.maximum(high_end[:, :-1], high_end[:, 1:])
    m, lo_, hi_ = mid[:, None, :], lo[:, None, :], hi[:, None, :]
    reach = [(least < m) & (most >= lo_), (most >= m) & (least <= hi_)]  # low half, high half
    mask = np.zeros(len(S), np.uint8)
    for c in range(8):
        sel = reach[c & 1][..., 0] & reach[(c >> 1) & 1][..., 1] & reach[(c >> 2) & 1][..., 2]
        mask |= sel.any(axis=1).view(np.uint8) << np.uint8(c)
    return np.where(t1 >= t0, mask, 0).astype(np.uint8)


def _pick_seeds(rays: LocationRays, stride: int, cap: float):
    """One seed per stride x stride block and layer (the valid texel nearest the block centre),
    with the tube radius r0 + r1 t from the spacing to the neighbouring seeds, r0 + r1 L <= cap."""
    w = rays.size
    nb = -(-w // stride)
    pad = nb * stride - w
    # Distance of each texel to its block centre, to prefer central seeds.
    off = (np.arange(nb * stride) % stride) - (stride - 1) / 2
    prefer = (off[:, None] ** 2 + off[None, :] ** 2)
    prefer = prefer.reshape(nb, stride, nb, stride).transpose(0, 2, 1, 3).reshape(nb, nb, -1)
    out = {k: [] for k in ("texel", "layer", "S", "R", "L", "r0", "r1")}
    for pi, plane in enumerate(rays.planes):
        lay = np.pad(plane.layer, ((0, pad), (0, pad)), constant_values=-1)
        blocks = lay.reshape(nb, stride, nb, stride).transpose(0, 2, 1, 3).reshape(nb, nb, -1)
        for l in np.unique(plane.layer[plane.valid]).tolist():
            score = np.where(blocks == l, prefer, np.inf)
            best = score.argmin(axis=2)
            has = np.isfinite(score.min(axis=2))
            bi, bj = np.meshgrid(np.arange(nb), np.arange(nb), indexing="ij")
            ti = bi * stride + best // stride
            tj = bj * stride + best % stride
            ti, tj = np.minimum(ti, w - 1), np.minimum(tj, w - 1)
            S = np.where(has[..., None], plane.start[ti, tj], np.nan).astype(np.float64)
            R = plane.direction[ti, tj].astype(np.float64)
            ds, dr = _neighbour_spacing(S, R)
            sel = has
            out["texel"].append((pi * w * w + ti * w + tj)[sel])
            out["layer"].append(np.full(int(sel.sum()), l))
            out["S"].append(S[sel])
            out["R"].append(R[sel])
            out["L"].append(plane.length[ti, tj][sel].astype(np.float64))
            out["r0"].append(_TUBE * ds[sel])
            out["r1"].append(_TUBE * dr[sel])
    cat = {k: (np.concatenate(v) if v else np.zeros((0, 3) if k in "SR" else 0)) for k, v in out.items()}
    r0 = np.minimum(cat["r0"], cap)
    r1 = np.minimum(cat["r1"], (cap - r0) / np.maximum(cat["L"], 1e-12))
    return cat["texel"].astype(np.int64), cat["layer"].astype(np.int64), cat["S"], cat["R"], cat["L"], r0, r1


def _neighbour_spacing(S, R):
    """Largest start and direction difference to the 4-neighbouring seeds (NaN = no seed)."""
    ds = np.zeros(S.shape[:2])
    dr = np.zeros(S.shape[:2])
    for axis in (0, 1):
        dS = np.linalg.norm(np.diff(S, axis=axis), axis=2)
        dR = np.linalg.norm(np.diff(R, axis=axis), axis=2)
        good = np.isfinite(dS)
        dS, dR = np.where(good, dS, 0.0), np.where(good, dR, 0.0)
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        for sl in (tuple(lo), tuple(hi)):
            ds[sl] = np.maximum(ds[sl], dS)
            dr[sl] = np.maximum(dr[sl], dR)
    # A seed without neighbours (an isolated sliver of a layer) gets the typical spacing.
    typical_s = np.median(ds[ds > 0]) if (ds > 0).any() else 0.0
    typical_r = np.median(dr[ds > 0]) if (ds > 0).any() else 0.0
    lonely = ds == 0
    return np.where(lonely, typical_s, ds), np.where(lonely, typical_r, dr)
