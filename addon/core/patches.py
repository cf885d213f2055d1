"""Bilinear ray patches: each ray-map cell of a layer as a smooth 2-parameter family of segments.

Cell (i, j) spans texels (i, j)..(i+1, j+1). Inside it, at fractional offsets (fu, fv),
    X(fu, fv) = a + b fu + c fv + d fu fv
for the segment start S and direction R (and, outside the hot loop, the path length before S
and the segment length). Each layer gets its own table, so a cell is valid when its four
texels belong to the layer.

Every layer is grown by a one-texel *halo* extrapolated linearly from its edge: the rays
between the last one that hits a reflector and the first that misses still hit it, so without
the halo a point whose reflection falls within a pixel of a mirror's edge, a silhouette or
another layer would be lost. The viewport's reflector mask clips whatever lands beyond.

A cell is *torn* when its rays jump, although all four belong to the layer: across a mirror's
occlusion contour (the near side of a torus in front of its hole) the hit point leaps from one
surface to another, across a crease of a flat-shaded mirror the direction does. A bilinear
patch there is a fan of segments that no mirror reflects, and points on it would be shown where
the mirror shows something else; such cells are not valid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .location import LocationRays

_SHIFTS = ((1, 0), (-1, 0), (0, 1), (0, -1))
# An edge between two texels is a jump when its start points (or directions) lie this many
# times further apart than on both neighbouring edges in line with it (near a silhouette the
# spacing grows smoothly, by under 2.5x per texel), and further than JUMP_FLOOR times the
# layer's median spacing.
JUMP = 4.0
JUMP_FLOOR = 2.0


@dataclass(eq=False)
class PatchTable:
    """All layers' cells of one location: global cell = layer * (W-1)^2 + i * (W-1) + j."""

    size: int
    hot: np.ndarray  # (24, cells) float32: a, b, c, d (3 rows each) of S then of R
    aux: np.ndarray  # (8, cells) float32: a, b, c, d of path_before then of length
    valid: np.ndarray  # (cells,) bool
    texels: np.ndarray  # (layers, W, W, 8) float32: S, R, path_before, length (halo grown, padded)
    texel_valid: np.ndarray  # (layers, W, W) bool: the layer with its halo

    @property
    def cells_per_layer(self) -> int:
        return (self.size - 1) ** 2

    @classmethod
    def build(cls, rays: LocationRays) -> "PatchTable":
        parts = []
        for l, layer in enumerate(rays.layers):
            plane = rays.planes[rays.plane_index(layer[0], len(layer))]
            parts.append(_layer_patches(plane, plane.layer == l))
        if not parts:  # the location sees no reflector at all
            w = rays.size
            return cls(w, np.zeros((24, 0), np.float32), np.zeros((8, 0), np.float32), np.zeros(0, bool),
                       np.zeros((0, w, w, 8), np.float32), np.zeros((0, w, w), bool))
        # A path is torn where any of its bounces is.
        for l, layer in enumerate(rays.layers):
            for j in range(1, len(layer)):
                parts[l][2] &= ~parts[rays.layers.index(layer[:j])][5]
        hot, aux, valid = (np.concatenate([p[i] for p in parts]) for i in range(3))
        # Component-major, so that the solver's gathers and arithmetic run on contiguous rows.
        return cls(rays.size, np.ascontiguousarray(hot.T), np.ascontiguousarray(aux.T), valid,
                   np.stack([p[3] for p in parts]), np.stack([p[4] for p in parts]))


def _layer_patches(plane, mask):
    fields = np.concatenate([plane.start, plane.direction, plane.path_before[..., None], plane.length[..., None]], axis=2)
    x = np.where(mask[..., None], fields, np.float32(0)).astype(np.float32)
    valid = _grow(x, mask, extrapolate=True)  # the halo: one ring, part of the layer
    x[..., 7] = np.maximum(x[..., 7], 0.0)  # a segment length extrapolated into the halo may dip below 0
    _grow(x, valid.copy(), extrapolate=False, passes=3)  # smooth padding beyond it, not valid
    c = _corners(valid)
    torn = _torn(x[..., 0:3], valid) | _torn(x[..., 3:6], valid)
    cell_valid = c[0] & c[1] & c[2] & c[3] & ~torn
    x00, x10, x01, x11 = _corners(x)
    a, b, cc, d = x00, x10 - x00, x01 - x00, x11 - x10 - x01 + x00
    hot = np.concatenate([a[..., 0:3], b[..., 0:3], cc[..., 0:3], d[..., 0:3],
                          a[..., 3:6], b[..., 3:6], cc[..., 3:6], d[..., 3:6]], axis=-1)
    aux = np.stack([a[..., 6], b[..., 6], cc[..., 6], d[..., 6], a[..., 7], b[..., 7], cc[..., 7], d[..., 7]], axis=-1)
    return [hot.reshape(-1, 24), aux.reshape(-1, 8), cell_valid.reshape(-1), x, valid, torn.reshape(-1)]


def _torn(field, valid):
    """(W-1, W-1) bool: cells with an edge across which ``field`` (W, W, 3) jumps."""
    torn = np.zeros((field.shape[0] - 1, field.shape[1] - 1), bool)
    for axis in (0, 1):
        both = valid[:-1] & valid[1:] if axis == 0 else valid[:, :-1] & valid[:, 1:]
        step = np.where(both, np.linalg.norm(np.diff(field, axis=axis), axis=2), np.nan)
        if not both.any():
            continue
        before = np.roll(step, 1, axis=axis)
        after = np.roll(step, -1, axis=axis)
        edge = [slice(None), slice(None)]
        edge[axis] = 0
        before[tuple(edge)] = np.nan
        edge[axis] = -1
        after[tuple(edge)] = np.nan
        with np.errstate(invalid="ignore"):
            jump = (step > JUMP * np.fmax(before, after)) & (step > JUMP_FLOOR * np.nanmedian(step))
        # Cell (i, j) has the axis-0 edges (i, j), (i, j + 1) and the axis-1 edges (i, j), (i + 1, j).
        torn |= jump[:, :-1] | jump[:, 1:] if axis == 0 else jump[:-1] | jump[1:]
    return torn


def _corners(x):
    return x[:-1, :-1], x[1:, :-1], x[:-1, 1:], x[1:, 1:]


def _grow(x, have, extrapolate: bool, passes: int = 1):
    """Fill texels next to ``have`` in place, ``passes`` rings deep; returns the grown mask.

    With ``extrapolate`` each new texel continues its valid neighbours linearly (2 x1 - x2),
    else it is their average. Only the ring is touched: a few hundred texels, not the map.
    """
    h, w = have.shape
    x[~have] = np.nan if not extrapolate else 0.0
    for _ in range(passes):
        pad = np.pad(have, 2)
        ring = ~have & (pad[1:h + 1, 2:w + 2] | pad[3:h + 3, 2:w + 2] | pad[2:h + 2, 1:w + 1] | pad[2:h + 2, 3:w + 3])
        ri, rj = np.nonzero(ring)
        if len(ri) == 0:
            break
        acc = np.zeros((len(ri), x.shape[2]), np.float32)
        cnt = np.zeros(len(ri), np.float32)
        for di, dj in _SHIFTS:
            i1, j1 = ri + di, rj + dj
            ok1 = pad[i1 + 2, j1 + 2]
            x1 = x[np.clip(i1, 0, h - 1), np.clip(j1, 0, w - 1)]
            if extrapolate:
                i2, j2 = ri + 2 * di, rj + 2 * dj
                ok2 = pad[np.clip(i2 + 2, 0, h + 3), np.clip(j2 + 2, 0, w + 3)]
                x2 = x[np.clip(i2, 0, h - 1), np.clip(j2, 0, w - 1)]
                x1 = np.where(ok2[:, None], 2 * x1 - x2, x1)
            acc += np.where(ok1[:, None], x1, 0.0)
            cnt += ok1
        x[ri, rj] = acc / cnt[:, None]
        have = have.copy()
        have[ri, rj] = True
    return have
