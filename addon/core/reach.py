"""Where reflected rays pass: the union, over a cache's sampling locations, of the space their
ray octrees hold seeds in, as a voxel grid over the scene box; and the triangles it culls.

A point whose leaf is empty at a location finds no seed there and projects nowhere (the
octree's tubes cover every point among the map's rays, octree.py), so a point in an empty
voxel at every location is shown by no mirror to any eye in the sampling volume: the CPU path
draws a triangle only where a corner sees all three vertices, the GPU path only where the
compute morph finds them. A triangle is culled when all three vertices lie in voxels whose
neighbourhood (one voxel around) is empty, and its vertices' voxels are at most one apart along
each axis, so every voxel it crosses is a neighbour of each vertex's; wider triangles are kept
(refinement splits them where a mirror shows them).

Voxels: RESOLUTION per side of the scene box, x fastest in ``voxels.ravel()`` order of [x, y, z]
indexing; a leaf deeper than the grid marks its whole voxel, a shallower one its whole block.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Voxels per side: a 10 m scene box in 16 cm voxels, 262,144 of them (256 kB as bytes); the
# octree's fixed depth is 5 (32 per side), so its crowded leaves are finer than this already.
LEVEL = 6
RESOLUTION = 2 ** LEVEL
OCTANTS = np.array([[o & 1, (o >> 1) & 1, (o >> 2) & 1] for o in range(8)], np.int64)


def occupied(octree, level: int = LEVEL) -> np.ndarray:
    """(R, R, R) bool, R = 2**level: the voxels some leaf of ``octree`` holding seeds touches."""
    holds = np.diff(octree.offsets.astype(np.int64)).reshape(-1, octree.n_layers).sum(axis=1) > 0
    node = octree.node.astype(np.int64)
    nodes, ijk = np.zeros(1, np.int64), np.zeros((1, 3), np.int64)
    full = np.zeros((0, 3), np.int64)  # blocks of the leaves found so far, at ijk's resolution
    depth = 0  # ijk's resolution: 2**depth per side, at most 2**level (deeper nodes keep their voxel)
    while len(nodes):
        code = node[nodes]
        leaf = np.nonzero(code <= -2)[0]
        full = np.concatenate([full, ijk[leaf[holds[-2 - code[leaf]]]]])
        inner = code >= 0
        nodes = (code[inner][:, None] + np.arange(8)).ravel()
        if depth < level:
            ijk = (ijk[inner][:, None] * 2 + OCTANTS).reshape(-1, 3)
            full = (full[:, None] * 2 + OCTANTS).reshape(-1, 3)
            depth += 1
        else:
            ijk = np.repeat(ijk[inner], 8, axis=0)
    for _ in range(depth, level):  # leaves all shallower than the grid: their blocks, at its depth
        full = (full[:, None] * 2 + OCTANTS).reshape(-1, 3)
    grid = np.zeros((2 ** level,) * 3, bool)
    grid[full[:, 0], full[:, 1], full[:, 2]] = True
    return grid


@dataclass(frozen=True)
class Reach:
    """The voxels of the scene box (lo, hi) that reflected rays pass through at some location."""

    lo: np.ndarray
    hi: np.ndarray
    voxels: np.ndarray  # (R, R, R) bool

    @classmethod
    def of(cls, box, octrees) -> "Reach":
        voxels = np.zeros((RESOLUTION,) * 3, bool)
        for octree in octrees:
            voxels |= occupied(octree)
        return cls(np.asarray(box[0], np.float64), np.asarray(box[1], np.float64), voxels)

    @property
    def share(self) -> float:
        """The share of the scene box reflected rays pass through."""
        return float(self.voxels.mean())

    def shown(self, positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
        """(m,) bool: the triangles a mirror may show (see the module docstring)."""
        size = (self.hi - self.lo) / RESOLUTION
        near = dilated(self.voxels)
        # A vertex beyond the box by more than a voxel is among no rays (they end at the box):
        # its voxel index is RESOLUTION + 1 away from the box's, never reached.
        f = np.floor((np.asarray(positions, np.float64) - self.lo) / size)
        v = np.clip(f, -2, RESOLUTION + 1).astype(np.int32)
        inside = ((v >= -1) & (v <= RESOLUTION)).all(axis=1)
        w = np.clip(v, 0, RESOLUTION - 1)
        reached = inside & near[w[:, 0], w[:, 1], w[:, 2]]
        T = np.asarray(triangles)
        # Elementwise over the three corners: numpy's reductions along an axis of 3 are ~10x slower.
        a, b, c = v[T[:, 0]], v[T[:, 1]], v[T[:, 2]]
        span = np.maximum(np.maximum(a, b), c) - np.minimum(np.minimum(a, b), c)
        wide = (span[:, 0] > 1) | (span[:, 1] > 1) | (span[:, 2] > 1)
        return reached[T[:, 0]] | reached[T[:, 1]] | reached[T[:, 2]] | wide


def dilated(voxels: np.ndarray) -> np.ndarray:
    """Each voxel or any of its 26 neighbours set."""
    out = voxels.copy()
    for axis in range(3):
        grown = out.copy()
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(1, None), slice(None, -1)
        grown[tuple(lo)] |= out[tuple(hi)]
        grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out
