"""Morphing: the reflection seen from any eye, from the projections at its cell's corners.

Each corner location gives, per layer, the reflection point A_c on the first reflector and the
path length from A_c on to the point. Both vary smoothly with the eye, so they are
interpolated trilinearly (renormalised over the corners where the point is valid), and the
virtual point is put on the eye's ray through A at the interpolated path length: the ordinary
camera at the eye then draws it at the right pixel with a depth that orders reflections.

Where the corners know how A moves with the eye (J = dA/dE, first-order layers), each corner
contributes A_c + J_c (D - E_c) / 2 instead of A_c: trilinear interpolation errs by
+1/2 sum w_c (D - E_c)^T H (D - E_c) on a quadratic, a first-order Taylor step from each
corner by exactly minus that, so the half step cancels the second-order error everywhere in
the cell (a 3-5x smaller error for the same grid). Where only some corners see the point
(near a silhouette) whole steps are used: they remove the first-order bias of the lopsided
blend.
"""

from __future__ import annotations

import numpy as np

from .projection import Projection

# A point is shown when the corners where it is valid hold at least this share of the weight.
MIN_WEIGHT = 0.5


def path_after(p: Projection, eye) -> np.ndarray:
    """Path length from the reflection point to the point itself."""
    return p.depth - np.linalg.norm(p.reflection_point - eye, axis=1)


def guesses_from(known: dict[tuple, np.ndarray], projector) -> dict[tuple, np.ndarray]:
    """Ray-map coordinates at another location from known reflection points (NaN = unknown).

    Reflection points move little between neighbouring locations, so their pixels in the new
    location's map are starting points a Newton step or two from the answer.
    """
    out = {}
    for layer, A in known.items():
        if layer not in projector.layers:
            continue
        cam = projector.rays.cameras[layer[0]]
        ci, cj, front = cam.project(np.nan_to_num(A))
        ok = np.isfinite(A[:, 0]) & front
        out[layer] = np.stack([np.where(ok, ci, np.nan), np.where(ok, cj, np.nan)], axis=1)
    return out


def remember(known: dict[tuple, np.ndarray], projections: list[Projection]):
    """Fold valid reflection points into ``known`` (the latest valid answer per point wins)."""
    for p in projections:
        A = known.setdefault(p.layer, np.full(p.reflection_point.shape, np.nan))
        A[p.valid] = p.reflection_point[p.valid]


def combine(per_corner: list[tuple[float, np.ndarray, list[Projection]]], eye, min_weight: float = MIN_WEIGHT,
            ) -> list[Projection]:
    """Trilinear blend of corner projections ``(weight, location, projections)`` for ``eye``."""
    eye = np.asarray(eye, np.float64)
    total = sum(w for w, _, _ in per_corner)
    acc: dict[tuple, list] = {}
    for w, location, projections in per_corner:
        for p in projections:
            a = acc.get(p.layer)
            if a is None:
                n = len(p.valid)
                a = acc[p.layer] = [np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n)]
            wv = np.where(p.valid, w, 0.0)
            offset = eye - location
            a[0] += wv
            a[1] += wv[:, None] * np.where(p.valid[:, None], p.reflection_point, 0.0)
            a[2] += wv * np.where(p.valid, path_after(p, location), 0.0)
            if p.eye_jacobian is not None:
                a[3] += wv[:, None] * np.where(p.valid[:, None], p.eye_jacobian @ offset, 0.0)
                a[4] += wv * np.where(p.valid, p.path_gradient @ offset, 0.0)
    # Ray-map pixels at the heaviest corner (all of a triangle's vertices in one map) let the
    # caller find triangles that straddle a fold or a silhouette.
    pixels = {p.layer: np.where(p.valid[:, None], p.pixel, np.nan) for p in per_corner[0][2] if p.pixel is not None}
    out = []
    for layer, (wsum, A, after, step, after_step) in acc.items():
        valid = wsum >= min_weight * total
        safe = np.where(wsum > 0, wsum, 1.0)
        # Half steps cancel the blend's second-order error when every corner counts; over a
        # subset of corners the blend is lopsided and whole (first-order) steps are better.
        half = np.where(wsum >= total * (1 - 1e-9), 0.5, 1.0)
        A = np.where(valid[:, None], (A + half[:, None] * step) / safe[:, None], np.nan)
        to_A = A - eye
        dist = np.linalg.norm(to_A, axis=1)
        depth = np.where(valid, dist + (after + half * after_step) / safe, np.nan)
        virtual = eye + to_A / np.where(valid, dist, 1.0)[:, None] * depth[:, None]
        out.append(Projection(layer, valid, A, depth, virtual, pixels.get(layer)))
    return out
