"""One location's data laid out for a GPU projection (vertex or compute shaders).

Per layer:
- ``maps`` (2, W, W, 4) float32, two texture layers: (S.xyz, path before S) and (R.xyz,
  segment length) per texel, the length stored as -1 - length where the patch cell that starts
  at this texel is not valid (projection's PatchTable.valid: outside the layer, or torn).
  Values outside the layer are still finite, padded from the neighbours, so a Newton step that
  strays stays finite;
- ``seeds`` (2, G, G, G, 3, 4) float32, two grids [grid, z, y, x]: over the scene box, and a
  finer one around the reflectors (where reflected rays crowd); a point uses the finer one
  when it is inside. Per cell: where to start Newton for a point in it. Texel 0 = (ci, cj,
  status, 0) with status 1 = the cell centre's own solution, 0.5 = only its closest seed ray,
  0 = nothing; texels 1, 2 = d ci / dP and d cj / dP at the centre (status 1), so a point
  starts at the centre's answer moved to first order: a Newton step or two from its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .projection import LocationProjector, pixel_gradient

SEED_GRID = 32
# The fine seed grid covers the reflectors' bounds grown by this share of their size per side.
FINE_MARGIN = 0.25


def fine_box(reflector_box, scene_box):
    """The fine seed grid's box: around the reflectors, inside the scene box."""
    lo, hi = (np.asarray(b, np.float64) for b in reflector_box)
    pad = FINE_MARGIN * (hi - lo) + 1e-6
    return np.maximum(lo - pad, scene_box[0]), np.minimum(hi + pad, scene_box[1])


@dataclass
class GpuLayer:
    layer: tuple[int, ...]
    first: int  # index (among the location's layers) of this map's first-bounce layer
    maps: np.ndarray
    seeds: np.ndarray


def seed_centres(box, grid: int = SEED_GRID) -> np.ndarray:
    """Cell centres of the seed grid, (G^3, 3), x fastest (matches seeds[z, y, x])."""
    lo, hi = (np.asarray(b, np.float64) for b in box)
    c = (np.arange(grid) + 0.5) / grid
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return lo + np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1) * (hi - lo)


def gpu_layers(projector: LocationProjector, fine, grid: int = SEED_GRID) -> list[GpuLayer]:
    """``fine``: the box of the fine seed grid (fine_box)."""
    boxes = [(projector.octree.lo, projector.octree.hi), fine]
    centres = np.concatenate([seed_centres(b, grid) for b in boxes])
    projections = projector.project(centres)
    table = projector.patches
    out = []
    for l, (layer, p) in enumerate(zip(projector.layers, projections)):
        tex = np.nan_to_num(table.texels[l])
        n = table.size - 1
        cell_valid = np.zeros(tex.shape[:2], bool)
        cell_valid[:n, :n] = table.valid[l * n * n:(l + 1) * n * n].reshape(n, n)
        length = np.maximum(tex[..., 7], 0.0)  # the halo's extrapolated lengths may dip below 0
        length = np.where(cell_valid, length, -1.0 - length)
        maps = np.stack([np.concatenate([tex[..., 0:3], tex[..., 6:7]], -1),
                         np.concatenate([tex[..., 3:6], length[..., None]], -1)]).astype(np.float32)
        seeds = np.zeros((len(centres), 3, 4), np.float32)
        v = p.valid
        seeds[v, 0, :2] = p.pixel[v]
        seeds[v, 0, 2] = 1.0
        seeds[v, 1:, :3] = pixel_gradient(table, l, centres[v], p.pixel[v])
        rest = np.nonzero(~v)[0]
        seed, _ = projector.closest_seeds(centres[rest], l)
        has = seed >= 0
        seeds[rest[has], 0, :2] = projector.seed_pixel[seed[has]]
        seeds[rest[has], 0, 2] = 0.5
        first = projector.layers.index((layer[0],))
        out.append(GpuLayer(layer, first, maps, seeds.reshape(2, grid, grid, grid, 3, 4)))
    return out
