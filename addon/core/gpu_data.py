"""Data laid out for the GPU as gpu_layout.py declares it (numpy only).

Per location, layer and image (GpuLayer; GpuLocations computes them once per location and
keeps them):
- ``segments`` (TEXELS_PER_RAY_SEGMENT, W, W, 4): the layer's ray map as RaySegment texels,
  one array-texture layer per texel of the record: the halo-grown texels of patches.py, the
  length flagged (flag_invalid) where the patch cell that starts at the texel is not valid
  (PatchTable.valid: outside the layer, or torn). Values outside the layer are still finite,
  padded from the neighbours, so a Newton step that strays stays finite;
- ``seeds`` (2, G, G, G, TEXELS_PER_SEED_CELL, 4): SeedCell records of two grids [grid, z, y,
  x], over the scene box and a finer one around the reflectors (where reflected rays crowd); a
  point uses the finer one when it is inside. Per cell: where Newton starts for a point in it,
  the cell centre's own solution with its gradient (SEED_SOLVED: a point starts at the centre's
  answer moved to first order, a Newton step or two from its own), else its closest seed ray
  (SEED_CLOSEST), else nothing (SEED_NONE).
Per cell and (layer, image) (CellLayer, cell_layers), the 8 corners' maps and seeds stacked for
one texture each, made in the background before a viewport's eye enters the cell.
Per frame, the eye's cell (cell_values, gpu_layout.CELL) and the corners' ray-map cameras
(camera_values, gpu_layout.MAP_CAMERA); per static vertex and corner, its projection
(corner_projections, gpu_layout.CORNER_PROJECTION).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import morph, projection
from .gpu_layout import CORNER_PROJECTION, MORPH_PARAMS, RAY_SEGMENT, SEED_CELL
from .grid import CELL_CORNERS
from .lru import Lru
from .patches import PatchTable
from .projection import LocationProjector, pixel_gradient

SEED_GRID = 32
# The fine seed grid covers the reflectors' bounds grown by this share of their size per side.
FINE_MARGIN = 0.25
# SeedCell.status values.
SEED_SOLVED, SEED_CLOSEST, SEED_NONE = 1.0, 0.5, 0.0
# The first-order move from a seed cell's centre is clamped to this many ray-map pixels: further
# out the linearisation is no guide, and Newton's trust region takes over.
SEED_STEP_PIXELS = 16.0
# CornerProjection.path_after of a corner that does not see the point (no path is this long).
UNSEEN = -1.0e30
# MorphedVertex.seen of a vertex settled on the edge of an image (Projection.settled): 1 where seen.
SETTLED = 0.5


def fine_box(reflector_box, scene_box):
    """The fine seed grid's box: around the reflectors, inside the scene box."""
    lo, hi = (np.asarray(b, np.float64) for b in reflector_box)
    pad = FINE_MARGIN * (hi - lo) + 1e-6
    return np.maximum(lo - pad, scene_box[0]), np.minimum(hi + pad, scene_box[1])


def flag_invalid(length: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Segment lengths (>= 0) stored as -1 - length where ``valid`` is false (glsl/patch.glsl
    undoes it)."""
    return np.where(valid, length, -1.0 - length)


@dataclass
class GpuLayer:
    key: tuple[tuple[int, ...], int]  # (layer, image)
    segments: np.ndarray
    seeds: np.ndarray


def seed_centres(box, grid: int = SEED_GRID) -> np.ndarray:
    """Cell centres of the seed grid, (G^3, 3), x fastest (matches seeds[z, y, x])."""
    lo, hi = (np.asarray(b, np.float64) for b in box)
    c = (np.arange(grid) + 0.5) / grid
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return lo + np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1) * (hi - lo)


def gpu_layers(projector: LocationProjector, fine, grid: int = SEED_GRID) -> list[GpuLayer]:
    """One GpuLayer per (layer, image) key (projection.image_keys order) but for an image other
    than the first that no seed cell's centre has (a convex mirror's: a dispatch per frame
    saved): the images of a layer share its ray maps. ``fine``: the box of the fine seed grid
    (fine_box)."""
    boxes = [(projector.octree.lo, projector.octree.hi), fine]
    centres = np.concatenate([seed_centres(b, grid) for b in boxes])
    table = projector.patches
    segments = {}
    out = []
    for p in projector.project(centres):
        l = projector.layers.index(p.layer)
        if l not in segments:
            segments[l] = ray_segments(table, l)
        status = np.full(len(centres), SEED_NONE, np.float32)
        start = np.zeros((len(centres), 2), np.float32)
        gradient = np.zeros((len(centres), 2, 3), np.float32)
        v = p.valid
        if p.image > 0 and not v.any():
            continue
        start[v], status[v] = p.pixel[v], SEED_SOLVED
        gradient[v] = pixel_gradient(table, l, centres[v], p.pixel[v])
        rest = np.nonzero(~v)[0]
        seed, _ = projector.closest_seeds(centres[rest], l, image=p.image)
        has = seed >= 0
        start[rest[has]], status[rest[has]] = projector.seed_pixel[seed[has]], SEED_CLOSEST
        seeds = SEED_CELL.pack(pixel=start, status=status, pixel_gradient=gradient)
        out.append(GpuLayer(p.key, segments[l], seeds.reshape((2,) + (grid,) * 3 + seeds.shape[1:])))
    return out


def blank_segments(w: int) -> np.ndarray:
    """A ray map with no valid cell, as ray_segments lays it out: a corner without the layer."""
    records = RAY_SEGMENT.pack(start=np.zeros((w * w, 3)), path_before=np.zeros(w * w),
                               direction=np.zeros((w * w, 3)), length=flag_invalid(np.zeros(w * w), False))
    return np.moveaxis(records.reshape(w, w, -1, 4), 2, 0)


def corner_maps(projectors: list, layer) -> np.ndarray:
    """A first-bounce layer's ray map at each of a cell's corners (LocationProjectors, corner
    order), stacked as the polish reads them (map c: corner c; glsl/polish.glsl)."""
    w = projectors[0].patches.size
    return np.concatenate([ray_segments(q.patches, q.layers.index(layer)) if layer in q.layers else blank_segments(w)
                           for q in projectors])


def ray_segments(table: PatchTable, l: int) -> np.ndarray:
    """Layer ``l``'s ray map as RaySegment records, (TEXELS_PER_RAY_SEGMENT, W, W, 4)."""
    tex = np.nan_to_num(table.texels[l])
    n = table.size - 1
    cell_valid = np.zeros(tex.shape[:2], bool)
    cell_valid[:n, :n] = table.valid[l * n * n:(l + 1) * n * n].reshape(n, n)
    records = RAY_SEGMENT.pack(start=tex[..., 0:3].reshape(-1, 3), path_before=tex[..., 6].ravel(),
                               direction=tex[..., 3:6].reshape(-1, 3), length=flag_invalid(tex[..., 7], cell_valid).ravel())
    return np.ascontiguousarray(np.moveaxis(records.reshape(tex.shape[0], tex.shape[1], -1, 4), 2, 0))


class GpuLocations:
    """Each location's GpuLayers (by (layer, image)), computed on first use, or in the
    background ahead of the eye, and kept for the ``capacity`` most recently used locations."""

    def __init__(self, cache, capacity: int = 32):
        self.cache = cache
        self.fine = fine_box(cache.reflector_box, cache.box)
        self._done = Lru(capacity)

    def at(self, index: int) -> dict[tuple, GpuLayer]:
        return self._done.get(int(index), self._make)

    def _make(self, index: int) -> dict[tuple, GpuLayer]:
        return {g.key: g for g in gpu_layers(self.cache.location(index), self.fine)}

    def prefetch(self, indices):
        """Compute ``indices``' layers on the background thread; returns its future."""
        return self.cache.background(lambda: [self.at(i) for i in indices])


@dataclass
class CellLayer:
    """What the compute morph reads of one (layer, image) in a cell, packed for its textures."""

    # (8 * bounces * TEXELS_PER_RAY_SEGMENT, W, W, 4): per corner, its path's ray maps, first bounce first
    maps: np.ndarray
    # (2 * 8 * G, G, G * TEXELS_PER_SEED_CELL, 4): the corners' coarse seed grids along z, then their fine ones
    seeds: np.ndarray
    params: np.ndarray  # MORPH_PARAMS packed with what stays in the cell (the frame sets the rest)


def cell_layers(cache, locations: GpuLocations, cell) -> dict[tuple, CellLayer]:
    """The cell's CellLayers by (layer, image), first bounces first. A corner without a layer
    (a chart the location does not see) gets a blank map and no seeds: has_layer and has_map
    tell the shader."""
    box_lo, box_hi = cache.box
    fine_lo, fine_hi = locations.fine
    corners = cell.corners.tolist()
    per_location = {i: locations.at(i) for i in dict.fromkeys(corners)}
    keys = sorted({k for d in per_location.values() for k in d}, key=lambda k: (len(k[0]), k))
    empty_maps = blank_segments(cache.sizes["W"])  # a chart-cut mirror's maps are smaller than the setting
    empty_seeds = np.zeros((2,) + (SEED_GRID,) * 3 + (SEED_CELL.texels, 4), np.float32)
    out = {}
    for key in keys:
        layer, image = key
        path = [(layer[:k], 0) for k in range(1, len(layer) + 1)]  # the maps are every image's
        maps = [per_location[i][k].segments if k in per_location[i] else empty_maps for i in corners for k in path]
        seeds = [per_location[i][key].seeds if key in per_location[i] else empty_seeds for i in corners]
        s = np.stack(seeds, axis=1)  # (2, 8, G, G, G, texels, 4) as [grid, corner, z, y, x, k]
        s = s.reshape(2 * CELL_CORNERS * SEED_GRID, SEED_GRID, SEED_GRID * SEED_CELL.texels, 4)
        params = MORPH_PARAMS.pack(
            cell=cell_values(np.zeros((CELL_CORNERS, 3)), cell.weights, np.zeros(3)),
            camera=camera_values([cache.location(i).rays.cameras[layer[0]] for i in corners]),
            has_layer=np.array([float(key in per_location[i]) for i in corners]),
            has_map=np.array([float(path[-1] in per_location[i]) for i in corners]), box_lo=box_lo, box_hi=box_hi,
            fine_lo=fine_lo, fine_hi=fine_hi, vertex_count=0, bounces=len(layer),
            trivial_distance=projection.trivial_distance(box_lo, box_hi), agree_angle=0.0, image=image)
        out[key] = CellLayer(np.concatenate(maps), s, params)
    return out


def cell_values(locations: np.ndarray, weights: np.ndarray, eye) -> dict:
    """gpu_layout.CELL's values: the corners (CORNER_OFFSETS order), their weights, the order
    heaviest first (as cache._corners, ties in corner order) and the eye."""
    return {"location": np.asarray(locations), "weight": np.asarray(weights),
            "order": np.argsort(-np.asarray(weights), kind="stable"), "eye": np.asarray(eye)}


def camera_values(cameras: list) -> dict:
    """gpu_layout.MAP_CAMERA's values of one RayMapCamera per corner, stacked."""
    return {name: np.stack([getattr(c, name) for c in cameras]) for name in ("origin", "forward", "right", "up", "window")}


def agree_angle(cache, cell, layer) -> float:
    """morph.agreeing's tolerance for a layer in the eye's cell: in the heaviest corner's rays."""
    heaviest = int(cell.corners[np.argsort(-cell.weights, kind="stable")[0]])
    return morph.agreement_angle(cache.location(heaviest).rays.cameras[layer[0]])


def corner_projections(per_corner: list) -> np.ndarray:
    """CornerProjection records of N points at a cell's corners, (N * CELL_CORNERS *
    TEXELS_PER_CORNER_PROJECTION, 4): per point, per corner. ``per_corner``: (corner location,
    Projection or None) in CORNER_OFFSETS order."""
    n = len(next(p for _, p in per_corner if p is not None).valid)
    fields = {"reflection_point": np.zeros((n, CELL_CORNERS, 3)), "path_after": np.full((n, CELL_CORNERS), UNSEEN),
              "path_gradient": np.zeros((n, CELL_CORNERS, 3)), "eye_jacobian": np.zeros((n, CELL_CORNERS, 3, 3))}
    for c, (location, p) in enumerate(per_corner):
        if p is None:
            continue
        v = p.valid
        fields["reflection_point"][v, c] = p.reflection_point[v]
        fields["path_after"][v, c] = morph.path_after(p, location)[v]
        fields["path_gradient"][v, c] = p.path_gradient[v]
        fields["eye_jacobian"][v, c] = p.eye_jacobian[v]
    flat = {k: x.reshape((n * CELL_CORNERS,) + x.shape[2:]) for k, x in fields.items()}
    return CORNER_PROJECTION.pack(**flat).reshape(-1, 4)
