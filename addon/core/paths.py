"""Reflection paths of one sampling location: ray maps traced through their bounces."""

from __future__ import annotations

import numpy as np

from .location import LocationRays, Plane, first_hits
from .raymap import RayMapCamera
from .tracing import Tracer


def box_exit(origins: np.ndarray, directions: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along each ray to where it leaves the box (0 if it starts outside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        far = np.where(directions > 0, (hi - origins) / directions, (lo - origins) / directions)
    far = np.where(directions == 0, np.inf, far)
    inside = np.all((origins >= lo) & (origins <= hi), axis=1)
    return np.where(inside, far.min(axis=1), 0.0)


def trace_location(eye, reflectors, primary: list[Tracer], secondary: Tracer, box, size: int, bounces: int,
                   onto: np.ndarray | None = None, own: list[int] | None = None) -> LocationRays:
    """Shoot each reflector's ray map from ``eye`` and follow the reflections.

    ``primary[k]`` holds reflector k alone: a map's rays are kept where they hit their own
    reflector, whatever is in front (occlusion is the viewport's depth test, not the cache's),
    so the cache depends on reflectors only and diffuse objects may move freely.
    ``secondary`` holds all reflectors (geometry id = reflector index) for the bounces.

    Every segment runs to the scene box, also past a reflector it hits: a reflector in the way
    hides what lies behind it by the renderer's depth test (it is drawn in the reflection as a
    *portal* onto the next bounce's layer), so that what a layer shows does not jump where
    another mirror's outline passes. A hit still starts the next bounce's segment.

    ``onto`` (default: the identity) names the reflector a bounce off reflector k counts as in
    the layers after the first: the charts of one mirror (charts.py) all count as its first
    chart there, so that a mirror seen in a mirror is one portal and one layer, not one per
    pair of charts. ``own[k]`` (default: all) counts reflector k's leading triangles that are
    its own: a first hit on a later one is on its margin (location.Plane.margin).

    The reflectors some segment meets are its ``portals`` (also after the last bounce, where
    the portal is drawn black: the ray would need one more); no other reflector is seen in a
    reflection from this eye. Only segments that leave on the side their ray came from count:
    one that shading normals turn into the mirror (at grazing angles) sees nothing, as in
    Cycles, which bends such reflections out; a convex mirror is seen in none.
    """
    eye = np.asarray(eye, dtype=np.float64)
    lo, hi = box
    # Offset for re-launching reflected rays: far above float32 noise, far below any feature.
    eps = 1e-5 * float(np.linalg.norm(hi - lo))
    layers: list[tuple[int, ...]] = []
    cameras, planes = [], []
    met = np.zeros(len(reflectors), bool)
    for k, mesh in enumerate(reflectors):
        cam = RayMapCamera.fit(eye, mesh.vertices, size, f"reflector '{mesh.name or k}'")
        cameras.append(cam)
        d = cam.directions().reshape(-1, 3)
        hits = primary[k].intersect(np.broadcast_to(eye, d.shape), d)
        pix = np.nonzero(hits.hit)[0]
        t0 = np.full(size * size, np.nan, np.float32)
        t0[pix] = np.einsum("nd,nd->n", hits.point[pix] - eye, d[pix])
        start = first_hits(eye, cam, t0).reshape(-1, 3)[pix].astype(np.float64)
        incoming = d[pix]
        normal, geometric = hits.normal[pix], hits.geometric[pix]
        margin = np.zeros(len(pix), bool) if own is None else hits.triangle[pix] >= own[k]
        code = np.full(len(pix), k, dtype=np.int64)  # reflector sequence as a base-n number
        for b in range(1, bounces + 1):
            out = incoming - 2 * np.einsum("nd,nd->n", incoming, normal)[:, None] * normal
            out /= np.linalg.norm(out, axis=1, keepdims=True)
            exit_t = box_exit(start, out, lo, hi)
            layer_ids = _layer_ids(code, b, len(reflectors), layers)
            planes.append(Plane.from_rays(k, b, size, pix, start, out, exit_t, layer_ids, margin if b == 1 else None))
            side = np.sign(np.einsum("nd,nd->n", out, geometric))[:, None]
            nxt = secondary.intersect(start + eps * side * geometric, out)
            hit = nxt.hit & (nxt.t + eps <= exit_t)
            idx = np.nonzero(hit)[0]
            leaves = side[:, 0] != np.sign(np.einsum("nd,nd->n", incoming, geometric))
            met[nxt.mesh[hit & leaves]] = True
            if b == bounces or len(idx) == 0:
                break
            code = code[idx] * len(reflectors) + (nxt.mesh[idx] if onto is None else onto[nxt.mesh[idx]])
            pix, incoming = pix[idx], out[idx]
            start, normal, geometric = nxt.point[idx], nxt.normal[idx], nxt.geometric[idx]
    return LocationRays(eye, cameras, planes, layers, np.flatnonzero(met).tolist())


def _layer_ids(code: np.ndarray, bounce: int, n_reflectors: int, layers: list[tuple[int, ...]]) -> np.ndarray:
    """Local layer ids of base-n reflector-sequence codes, registering new layers in ``layers``."""
    distinct, inverse = np.unique(code, return_inverse=True)
    ids = []
    for c in distinct.tolist():
        seq = []
        for _ in range(bounce):
            c, m = divmod(c, n_reflectors)
            seq.append(m)
        layer = tuple(reversed(seq))
        if layer not in layers:
            layers.append(layer)
        ids.append(layers.index(layer))
    return np.asarray(ids, dtype=np.int16)[inverse]
