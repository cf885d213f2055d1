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

A first-bounce layer's blend is then *polished*: Newton's method solves the reflection equation
again at the eye itself, from the blend's answer, on the heaviest corner's ray patches with
their reflected directions turned to the eye (projection.newton_at_eye: the mirror's points and
normals do not depend on the eye). The answer is exact up to the ray map's interpolation, and it
decides whether the eye sees the point at all: near a fold, where a point's image exists for some
corners only, blending alone shows images the eye has not (past the caustic) and misses ones it
has. So the blend is polished wherever any corner sees the point. Later bounces are blended only.

A point the polish finds no image of is *settled* instead where it lies just past a fold's
caustic: it is drawn at the mirror point whose ray passes nearest it, on the fold
(projection.settle_at_eye), so that a triangle with a vertex on each side is drawn up to the
fold, not dropped (the bands along the wavy sheet's folds). It needs a start: a point settles
only where some corner of the cell sees it. A triangle of settled vertices only is not drawn:
past the fold the point has no image.
"""

from __future__ import annotations

import numpy as np

from .projection import LocationProjector, Projection, newton_at_eye, settle_at_eye, trivial_distance

# A point is shown when the corners where it is valid hold at least this share of the weight.
MIN_WEIGHT = 0.5
# Every corner counts when the valid ones hold this share of the weight (float32 round-off
# below 1): then half steps, else whole ones.
FULL_WEIGHT = 1 - 1e-6
# Corners of at most this trilinear weight take no part (an eye on a cell's face or node).
NEGLIGIBLE_WEIGHT = 1e-12
# Corners show the same image of a point when their predictions for the eye lie within this
# many rays of the map apart (seen from the eye); distinct images of a point lie further apart.
AGREE_PIXELS = 8.0
# A first-bounce blend is polished where corners of this share of the weight see the point: the
# polish decides whether the eye sees it.
POLISH_WEIGHT = 1e-3


def agreement_angle(camera) -> float:
    """agreeing()'s tolerance in radians, in the rays of a map (the heaviest corner's)."""
    return AGREE_PIXELS * camera.pixel_angle


def path_after(p: Projection, eye) -> np.ndarray:
    """Path length from the reflection point to the point itself."""
    return p.depth - np.sqrt(_sum_squares(p.reflection_point - eye))


def guesses_from(known: dict[tuple, np.ndarray], projector) -> dict[tuple, np.ndarray]:
    """Ray-map coordinates at another location from known reflection points (NaN = unknown),
    per (layer, image).

    Reflection points move little between neighbouring locations, so their pixels in the new
    location's map are starting points a Newton step or two from the answer.
    """
    out = {}
    for key, A in known.items():
        layer = key[0]
        if layer not in projector.layers:
            continue
        cam = projector.rays.cameras[layer[0]]
        ci, cj, front = cam.project(np.nan_to_num(A))
        ok = np.isfinite(A[:, 0]) & front
        out[key] = np.stack([np.where(ok, ci, np.nan), np.where(ok, cj, np.nan)], axis=1)
    return out


def remember(known: dict[tuple, np.ndarray], projections: list[Projection]):
    """Fold valid reflection points into ``known`` (the latest valid answer per point wins)."""
    for p in projections:
        A = known.setdefault(p.key, np.full(p.reflection_point.shape, np.nan))
        A[p.valid] = p.reflection_point[p.valid]


def combine(per_corner: list[tuple[float, LocationProjector, list[Projection]]], eye, points, owner=None,
            min_weight: float = MIN_WEIGHT) -> list[Projection]:
    """Trilinear blend of corner projections ``(weight, location, projections)`` of ``points``
    for ``eye``, heaviest corner first, polished at the eye (first-bounce layers). ``owner``
    (N,): the reflector each point lies on (-1: none), as LocationProjector.project takes it."""
    eye = np.asarray(eye, np.float64)
    points = np.asarray(points, np.float64)
    total = sum(w for w, _, _ in per_corner)
    keys = list(dict.fromkeys(p.key for _, _, projections in per_corner for p in projections))
    heaviest = per_corner[0][1].rays
    out = []
    for layer, image in keys:
        corners = [(w, q.rays.eye, p.dense()) for w, q, ps in per_corner for p in ps if p.key == (layer, image)]
        # Values where a corner does not see the point are NaN or meaningless: masked by ``valid``.
        step = np.stack([np.zeros_like(p.reflection_point) if p.eye_jacobian is None else
                         np.einsum("nij,j->ni", p.eye_jacobian, eye - e) for _, e, p in corners])
        after_step = np.stack([np.zeros(len(p.valid)) if p.path_gradient is None else p.path_gradient @ (eye - e)
                               for _, e, p in corners])
        cam = heaviest.cameras[layer[0]]
        shown, A_eye, after = blend_corners(
            np.array([c[0] for c in corners]), np.stack([p.valid for _, _, p in corners]),
            np.stack([p.reflection_point for _, _, p in corners]), step,
            np.stack([path_after(p, e) for _, e, p in corners]), after_step, eye, agreement_angle(cam), total,
            POLISH_WEIGHT if len(layer) == 1 else min_weight)
        settled = settled_point = None
        if len(layer) == 1:
            shown, A_eye, after, settled, settled_point = polish(
                [q for w, q, _ in per_corner if w > NEGLIGIBLE_WEIGHT and layer in q.layers],
                layer, image, points, shown, A_eye, eye, owner)
        drawn = shown if settled is None else shown | settled
        to_A = A_eye - eye
        dist = np.linalg.norm(to_A, axis=1)
        depth = np.where(drawn, dist + after, np.nan)
        virtual = eye + to_A / np.where(drawn, dist, 1.0)[:, None] * depth[:, None]
        # Where the heaviest corner's map shows the blended point: all of a triangle's vertices
        # in one map let the caller find triangles torn across a fold, a silhouette or two images.
        ci, cj, front = cam.project(np.nan_to_num(A_eye))
        pixel = np.where((drawn & front)[:, None], np.stack([ci, cj], axis=1), np.nan)
        out.append(Projection(layer, shown, A_eye, depth, virtual, pixel, image=image, settled=settled,
                              settled_point=settled_point))
    return out


def polish(locations: list[LocationProjector], layer, image: int, points, shown, A, eye, owner=None):
    """The blend of a first-bounce ``layer`` made exact at the eye (the module docstring), from
    the blended reflection points ``A`` where ``shown``, moved into a location's map: the
    heaviest corner's, and for the points it does not solve the next corner's, and so on (near
    a silhouette the corners see different rims). An answer counts when it converges on a valid
    patch, to the same ``image``, and is not a point of a reflector trivially reflecting itself.
    A point no corner solves is settled (projection.settle_at_eye) from the first corner whose
    map has its blend in front. Returns shown, A, the path after A, settled and the settled
    points (NaN where not settled)."""
    n = len(shown)
    out = np.zeros(n, bool), np.full((n, 3), np.nan), np.full(n, np.nan), np.zeros(n, bool), np.full((n, 3), np.nan)
    rows = np.nonzero(shown)[0]
    starts = []
    for location in locations:
        l = location.layers.index(layer)
        ci, cj, front = location.rays.cameras[layer[0]].project(A[rows])
        run, start = rows[front], np.stack([ci[front], cj[front]], axis=1)
        starts.append((location, l, run, start))
        valid, A_eye, after, turned = newton_at_eye(location.patches, l, points[run], start, location.rays.eye, eye)
        valid &= (turned == image) & _not_trivial(location, owner, run, after)
        done = run[valid]
        out[0][done], out[1][done], out[2][done] = True, A_eye[valid], after[valid]
        rows = rows[~out[0][rows]]
        if len(rows) == 0:
            break
    unsettled = ~out[0]
    for location, l, run, start in starts:
        first = unsettled[run]
        run, start = run[first], start[first]
        unsettled[run] = False
        settled, A_near, after, X = settle_at_eye(location.patches, l, points[run], start, location.rays.eye, eye, image)
        settled &= _not_trivial(location, owner, run, after)
        done = run[settled]
        out[1][done], out[2][done], out[3][done], out[4][done] = A_near[settled], after[settled], True, X[settled]
    return out


def _not_trivial(location: LocationProjector, owner, rows, after) -> np.ndarray:
    """Not a point of a reflector reflecting itself (no distance after the mirror)."""
    if owner is None:
        return np.ones(len(rows), bool)
    return ~((np.asarray(owner)[rows] >= 0) & (after < trivial_distance(location.octree.lo, location.octree.hi)))


def blend_corners(weight, valid, A, step, after, after_step, eye, tolerance: float, total: float,
                  min_weight: float = MIN_WEIGHT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The blend of C corners' answers for N points, heaviest corner first: ``weight`` (C,),
    ``valid`` (C, N), reflection points ``A`` and their eye steps ``step`` (C, N, 3), the path
    after A and its step (C, N). Corners that show another image than the heavier one
    (agreeing(), within ``tolerance`` radians) are left out; a point is shown where the rest hold
    ``min_weight`` of ``total``. Returns shown (N,), the blended A (N, 3; NaN where not shown)
    and the path after it (N,)."""
    valid = valid & agreeing(valid, A + step, weight, eye, tolerance)
    wsum = weight @ valid
    shown = wsum >= min_weight * total
    safe = np.where(wsum > 0, wsum, 1.0)
    # Half steps cancel the blend's second-order error when every corner counts; over a
    # subset of corners the blend is lopsided and whole (first-order) steps are better.
    half = np.where(wsum >= total * FULL_WEIGHT, 0.5, 1.0)
    A_eye = (_blend(weight, valid, A) + half[:, None] * _blend(weight, valid, step)) / safe[:, None]
    after_eye = (_blend(weight, valid, after) + half * _blend(weight, valid, after_step)) / safe
    return shown, np.where(shown[:, None], A_eye, np.nan), np.where(shown, after_eye, np.nan)


def _blend(weight, valid, x):
    """Sum over corners of weight * x where valid (x: (C, N) or (C, N, 3))."""
    mask = valid.reshape(valid.shape + (1,) * (x.ndim - 2))
    return np.einsum("c,c...->...", weight, np.where(mask, x, 0.0))


def agreeing(valid: np.ndarray, predicted: np.ndarray, weight: np.ndarray, eye, tolerance: float) -> np.ndarray:
    """(C, N) bool: the corners that show a point's reflection where most of the weight does.

    A mirror can show a point in several places (a concave part, a torus' hole), and neighbouring
    locations' projections may have found different ones; blending two images puts the point
    between them, on a part of the mirror that shows something else. Each corner's predicted
    reflection point for ``eye`` (``predicted`` (C, N, 3), corners heaviest first) is seen in a
    direction from the eye. The heaviest corner that sees the point leads one image, the first
    corner more than ``tolerance`` (radians) away from it another; each corner joins the image
    it is within ``tolerance`` of (a third image is left out), and the heavier image wins. The
    shaders do the same, corner by corner (glsl/corner_blend.glsl).
    """
    d = predicted - np.asarray(eye, np.float64)
    d /= np.maximum(np.sqrt(_sum_squares(d)), 1e-300)[..., None]
    # The common case, quickly: every corner within the tolerance of the heaviest (one image).
    first = d[np.argmax(valid, axis=0), np.arange(valid.shape[1])]
    one_image = ((_sum_squares(d - first) <= tolerance ** 2) | ~valid).all(axis=0)
    out = valid.copy()
    rest = np.nonzero(~one_image)[0]
    if len(rest):
        out[:, rest] = _two_images(valid[:, rest], d[:, rest], weight, tolerance)
    return out


def _two_images(valid, d, weight, tolerance):
    """agreeing() corner by corner: which image each corner joins, then the heavier image."""
    leads = [np.full((valid.shape[1], 3), np.nan) for _ in range(2)]
    members = np.zeros((2,) + valid.shape, bool)
    for c in range(len(d)):
        candidate = valid[c].copy()
        for k, lead in enumerate(leads):
            new = candidate & np.isnan(lead[:, 0])
            lead[new] = d[c, new]
            members[k, c] = candidate & (_sum_squares(d[c] - lead) <= tolerance ** 2)
            candidate &= ~members[k, c]
    return np.where(weight @ members[1] > weight @ members[0], members[1], members[0])


def _sum_squares(x):
    return np.einsum("...k,...k->...", x, x)
