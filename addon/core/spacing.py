"""How far apart reflected rays are at least, per voxel of the scene box: a lower bound on the
rays' spacing at any point of the voxel, in any view of the refinement's probes, so that
refinement (subdivision.py) need not project the ends of an edge shorter than BOUNDARY_PIXELS
of it: such an edge is split by no test (it spans under 1.5 rays, so it is neither long in a
view nor across the edge of one, and where its ends are far apart in a map it is a fold).
A fine mesh (a scanned or sculpted floor) then costs a projection only where rays crowd. The
answer is refinement's without the bound (up to a projection's start, which may come from
another point of the same batch: projection.py), where the bound holds.

The bound is sampled, not proved: SAFETY times the least spacing seen at the voxel's 8 corners
over every probe view; 0 (unknown: its points are projected) where the corners disagree on
which views see them (a chart's edge, a fold, a silhouette crosses the voxel), where a probe's
layer has rays through the voxel (its octree's leaves) but no corner sees it (a narrow bundle
passing between them), where the least spacing differs between corners by more than
VARIATION (rays converge towards a caustic), or where no corner is seen though rays pass;
infinite where no ray passes (reach.py), since no edge there is seen at all.

Voxels: RESOLUTION per side of the scene box, [x, y, z] indexing; corners are the (R+1)^3
lattice of their vertices. Kept beside the cache like the reach grid (derived.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .projection import IMAGES
from .reach import OCTANTS, Reach, dilated

# Voxels per side: a 10 m box in 31 cm voxels; the lattice's 35,937 corners cost about as much
# to project as a 70k-triangle object does, once per cache.
LEVEL = 5
RESOLUTION = 2 ** LEVEL
CORNERS = (RESOLUTION + 1) ** 3
# The share of the corners' least spacing taken as the voxel's: within a voxel whose corners
# agree, the spacing of a smooth ray field varies by less than VARIATION.
SAFETY = 0.5
VARIATION = 2.0


@dataclass(frozen=True)
class Spacing:
    """Per voxel of the scene box (lo, hi), a lower bound on the reflected rays' spacing."""

    lo: np.ndarray
    hi: np.ndarray
    least: np.ndarray  # (R, R, R) float32, metres; 0: unknown, inf: no ray passes

    @classmethod
    def of(cls, reach: Reach, views, passing: np.ndarray) -> "Spacing":
        """From ``views(points)``, the probes' views of points as subdivide asks for them (view
        ids (n, M), -1 empty; pixels; spacing (n, M)), asked at the corners of voxels rays pass;
        ``passing`` (P, R, R, R) bool: where each probe's layer has rays, P = probes x layers,
        the index of view v's being v // IMAGES (map_views numbers a probe's views layer by
        layer, IMAGES each)."""
        R = RESOLUTION
        lo, hi = reach.lo, reach.hi
        passed = _coarse(reach.voxels, R)
        vox = np.argwhere(passed)
        corner_of = (vox[:, None, :] + OCTANTS).reshape(-1, 3)  # (V*8, 3) lattice ijk
        flat = (corner_of[:, 0] * (R + 1) + corner_of[:, 1]) * (R + 1) + corner_of[:, 2]
        used, inverse = np.unique(flat, return_inverse=True)
        ijk = np.stack(np.unravel_index(used, (R + 1,) * 3), axis=1)
        points = lo + ijk * ((hi - lo) / R)
        view, _, spacing = views(points)
        with np.errstate(invalid="ignore"):
            corner_least = np.where(view >= 0, spacing, np.inf).min(axis=1, initial=np.inf)
        signature = np.sort(view, axis=1)
        c = inverse.reshape(-1, 8)
        agree = (signature[c] == signature[c[:, :1]]).all(axis=(1, 2))
        seen = np.zeros((len(vox), len(passing)), bool)  # the corners' (probe, layer) pairs
        rows, slots = np.nonzero(view[c[:, 0]] >= 0)
        seen[rows, view[c[:, 0]][rows, slots] // IMAGES] = True
        agree &= ~(passing[:, vox[:, 0], vox[:, 1], vox[:, 2]].T & ~seen).any(axis=1)
        least = corner_least[c].min(axis=1)
        most = corner_least[c].max(axis=1)
        with np.errstate(invalid="ignore"):
            smooth = np.isfinite(most) & (most <= VARIATION * least)
        bound = np.where(agree & smooth, SAFETY * least, 0.0)
        out = np.full((R,) * 3, np.inf, np.float32)
        out[vox[:, 0], vox[:, 1], vox[:, 2]] = bound
        return cls(lo, hi, out)

    def at(self, points: np.ndarray) -> np.ndarray:
        """(n,) the bound at each point (a point beyond the box: its nearest voxel's)."""
        R = RESOLUTION
        f = (np.asarray(points, np.float64) - self.lo) / ((self.hi - self.lo) / R)
        v = np.clip(np.floor(f).astype(np.int64), 0, R - 1)
        return self.least[v[:, 0], v[:, 1], v[:, 2]].astype(np.float64)


def _coarse(voxels: np.ndarray, R: int) -> np.ndarray:
    """The reach grid's voxels (or any neighbour's: reach.py culls by the neighbourhood) pooled
    to R per side."""
    k = voxels.shape[0] // R
    assert k * R == voxels.shape[0], "the reach grid's resolution is a multiple of the spacing grid's"
    return dilated(voxels).reshape(R, k, R, k, R, k).any(axis=(1, 3, 5))
