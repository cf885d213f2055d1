"""Where a scene's missed mirror pixels are lost, with the eye on a sampling location (bpy module).

    python validation/losses.py SCENE FRAME [FOLDER]

The camera of ``FRAME`` is moved onto the heaviest corner of its cell, so that no blend between
corners takes part, and its CPU-path view is compared with Cycles (measure.py's way). Each
mirror pixel where Cycles shows an object and we show nothing of it within the tolerance is
put in the first class that explains it:

- ``later path, image near`` / ``later path, no image near``: Cycles shows the point only
  after more than one bounce (a one-bounce Cycles render shows another object or none there),
  and a later-bounce image of it lies within 1.5 px of the pixel / none does;
- ``no image``: no layer of that location has an image of Cycles' point there;
- ``later bounce``: only a later-bounce layer's image lies within 1.5 px;
- ``image elsewhere``: images exist, none within 1.5 px (the projection or the ray field);
- with a first-bounce image within 1.5 px (``first bounce, moving`` for a moving object), why
  the triangle of the object's refined mesh that holds the point is not drawn: ``vertex
  unseen`` (a vertex has no image in that layer at some corner of the cell), ``torn at a corner`` or ``torn at the centre`` (its vertices lie
  further apart than subdivision.STRADDLE_PIXELS in a corner's map, or in the blend at the
  cell's centre: cpu_path's plan), or ``kept, not drawn`` (the mirror's id pass or the depth
  test took it).

Printed per class and object, after the recall of the pixels seen after one bounce and of
those seen only after more; the pixels are saved in FOLDER/losses.npz.
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import numpy as np

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# A first-bounce image this close to the pixel (pixels) explains it as far as projection goes.
NEAR_PX = 1.5
# Candidate triangles per point when finding the one that holds it: those whose bounding circle
# (about the centroid) comes nearest the point, so a large triangle among small ones is one.
CANDIDATES = 16


def losses(name: str, frame: int, folder: Path, size=(320, 180)) -> Counter:
    import bpy
    from mathutils import Vector

    from addon.blender import scene as scn
    from addon.blender.gpu import shaders
    from addon.blender.groundtruth import render_positions
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView
    from addon.core.compare import TOLERANCE_PX
    from validation.session import open_copy
    from validation.shipped import scene_file

    context = open_copy(scene_file(name), folder)
    if bpy.ops.reflmorph.build_cache() != {"FINISHED"}:
        raise RuntimeError(f"{name}: Build Cache did not finish")
    cache = scn.open_current_cache(context)
    scene = context.scene
    scene.frame_set(frame)
    cam = scene.camera
    framed = cache.locate(np.array(cam.matrix_world.translation))
    node = int(framed.corners[np.argmax(framed.weights)])
    cam.animation_data_clear()
    cam.location = Vector(cache.grid.locations()[node].tolist())
    context.view_layer.update()
    eye = np.array(cam.matrix_world.translation)
    view = ReflectionView(context, cache, path="CPU")
    truth = render_positions(scene, size=size, reflections=scene.reflmorph.bounces)
    # With one bounce in all, the one-bounce render would be this one again.
    one_bounce = render_positions(scene, size=size, reflections=1) if scene.reflmorph.bounces > 1 else truth
    ours = render_camera(context, cache, size=size, view=view, mode=shaders.POSITION, reflections="morph")
    err = truth.error_of(ours.colour)
    ys, xs = np.nonzero(err.mask & np.isinf(err.pixels))
    objects = np.array([truth.objects[k] for k in truth.object_index[ys, xs]])
    Q = truth.position[ys, xs].astype(np.float64)
    cls = np.array(["image elsewhere"] * len(Q), dtype=object)
    near = _nearest_images(cache.project(Q, node), Q, ys, xs, scene, cam, size)
    cls[~near["any"]] = "no image"
    cls[~near[1] & near[2]] = "later bounce"
    cls[near[1]] = "first bounce, moving"  # replaced below for static objects
    names = np.array(truth.objects + [None], dtype=object)
    one_names = np.array(one_bounce.objects + [None], dtype=object)  # index -1: the background
    later = err.mask & (one_names[one_bounce.object_index] != names[truth.object_index])
    later_here = later[ys, xs]
    cls[later_here] = np.where(near[2], "later path, image near", "later path, no image near")[later_here]
    parts = {str(key): part for key, part in view.scene.parts.items()}
    cell = cache.locate(eye)
    for obj in np.unique(objects):
        part = next((p for k, p in parts.items() if obj in k), None)
        rows = np.nonzero((objects == obj) & near[1] & ~later_here)[0]
        if part is None or len(rows) == 0:
            continue
        cls[rows] = _why_not_drawn(cache, part, cell, Q[rows], near["key"][rows])
    print(f"{name} frame {frame} at location {node}: recall {100 * err.recall():.1f}%, precision "
          f"{100 * err.precision():.1f}%, {len(Q)} object pixels missed of {int(err.mask.sum())}")
    for label, sel in (("seen after one bounce", err.mask & ~later), ("seen only after more", later)):
        if sel.any():
            print(f"  {label}: {int(sel.sum())} pixels, recall {100 * (err.pixels[sel] <= TOLERANCE_PX).mean():.1f}%")
    out = Counter(zip(cls, objects))
    for (c, o), n in sorted(out.items(), key=lambda x: -x[1]):
        print(f"  {c:<26} {o:<14} {n}")
    np.savez(folder / "losses.npz", ys=ys, xs=xs, cls=cls.astype(str), objects=objects)
    view.close()
    return out


def _nearest_images(projections, Q, ys, xs, scene, cam, size) -> dict:
    """Per point: whether any layer has an image (``any``), whether a first (1) or later (2)
    bounce image lies within NEAR_PX of its pixel, and the first such first-bounce key."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    w, h = size
    out = {"any": np.zeros(len(Q), bool), 1: np.zeros(len(Q), bool), 2: np.zeros(len(Q), bool),
           "key": np.full(len(Q), None, dtype=object)}
    for p in projections:
        idx = np.nonzero(p.valid)[0]
        out["any"][idx] = True
        if not len(idx):
            continue
        px = np.array([world_to_camera_view(scene, cam, Vector(a.tolist()))[:2] for a in p.reflection_point[idx]])
        close = idx[np.hypot(px[:, 0] * w - 0.5 - xs[idx], px[:, 1] * h - 0.5 - ys[idx]) <= NEAR_PX]
        bounce = min(len(p.layer), 2)
        if bounce == 1:
            new = close[out["key"][close] == None]  # noqa: E711 (an object array)
            out["key"][new] = [p.key] * len(new)
        out[bounce][close] = True
    return out


def _why_not_drawn(cache, part, cell, Q, keys) -> np.ndarray:
    """For points with a first-bounce image in layer ``keys``: why their triangle is not drawn
    in the cell's plan (the module docstring)."""
    from addon.core.subdivision import straddling

    mesh = part.geometry.mesh
    V, T = mesh.positions, mesh.triangles
    tri = _holding_triangle(V, T, Q)
    corners = cache.grid.corners(cell.cell)
    kept = {}
    for key, _, piece, _ in part._plan(corners):
        kept.setdefault(key, set()).update(piece.tolist())
    centre = {p.key: p for p in part.points.morph(cache.grid.locations()[corners].mean(axis=0))}
    at = {i: [p.dense() for p in part.points.at(i)] for i in corners.tolist()}
    out = np.array(["no triangle"] * len(Q), dtype=object)
    for n, (t, key) in enumerate(zip(tri, keys)):
        if t < 0:
            continue
        if t in kept.get(key, ()):
            out[n] = "kept, not drawn"
            continue
        seen = np.zeros(3, bool)
        torn = False
        for projections in at.values():
            p = next((q for q in projections if q.key == key), None)
            if p is not None:
                seen |= p.valid[T[t]]
                torn |= bool(straddling(T[t:t + 1], np.where(p.valid[:, None], p.pixel, np.nan))[0])
        out[n] = ("vertex unseen" if not seen.all() else "torn at a corner" if torn else "torn at the centre"
                  if key in centre and straddling(T[t:t + 1], centre[key].pixel)[0] else "not planned")
    return out


def _holding_triangle(V, T, Q) -> np.ndarray:
    """Index of a triangle of (V, T) that holds each point of Q (-1: none among the nearest)."""
    centroids = V[T].mean(axis=1)
    radius = np.sqrt(((V[T] - centroids[:, None]) ** 2).sum(-1).max(axis=1))
    out = np.full(len(Q), -1)
    for a in range(0, len(Q), 32):
        q = Q[a:a + 32]
        gap = np.sqrt(((q[:, None] - centroids[None]) ** 2).sum(-1)) - radius
        near = np.argpartition(gap, CANDIDATES, axis=1)[:, :CANDIDATES]
        for k in range(CANDIDATES):
            tri = T[near[:, k]]
            o, u, v = V[tri[:, 0]], V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]]
            d = q - o
            uu, uv, vv, du, dv = (u * u).sum(1), (u * v).sum(1), (v * v).sum(1), (d * u).sum(1), (d * v).sum(1)
            den = uu * vv - uv ** 2
            s, t = (vv * du - uv * dv) / den, (uu * dv - uv * du) / den
            inside = (s >= -1e-4) & (t >= -1e-4) & (s + t <= 1 + 1e-4) & (out[a:a + 32] < 0)
            out[a:a + 32][inside] = near[inside, k]
    return out


if __name__ == "__main__":
    scene_name, frame_number = sys.argv[1], int(sys.argv[2])
    where = Path(sys.argv[3] if len(sys.argv) > 3 else f"/tmp/reflmorph-losses/{scene_name}")
    where.mkdir(parents=True, exist_ok=True)
    losses(scene_name, frame_number, where)
