"""Ragged groups held flat: group g is a run of ``count[g]`` consecutive items, ``owner``
(ascending) names each item's group.

The two operations here, expanding groups into their items and taking a least per group, serve
the octree's candidate lists, the projection's seeds and mates and the spacing bound's boxes of
voxels and pieces of rays.
"""

from __future__ import annotations

import numpy as np


def expand(count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For groups of ``count`` items: each item's group and its place in the group."""
    count = np.asarray(count, np.int64)
    owner = np.repeat(np.arange(len(count)), count)
    return owner, np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


def argmin(values: np.ndarray, owner: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Of ``n`` groups, the index of each one's least value (the first, on ties; -1 where the
    group is empty) and that value (inf)."""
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
