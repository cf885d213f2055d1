"""Engine figures: build cost and size per location, octree occupancy, projection and morph
rates, static per-frame cost, accuracy, and Embree tracing the same reflections directly."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from addon.core import BuildSettings, build_cache
from addon.core.build import _Scene
from addon.core.tracing import Tracer
from addon.core.primitives import quad, uv_sphere
from validation.exact import PixelCamera, environment_map_reflection, sphere_reflection
from validation.scenes import SphereScene

from .table import header, row

PAPER_SECONDS_PER_LOCATION = 180.0
PAPER_MB_PER_LOCATION = (4.1, 5.4)
PAPER_RAYS_PER_LEAF = (10.4, 13.5)
PAPER_DYNAMIC = 20_000
PAPER_STATIC = 200_000


def _best(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run():
    scene = SphereScene()
    mirror = scene.mirror()
    settings = BuildSettings()
    header(f"Engine (unit sphere mirror, {len(mirror.triangles):,} triangles, ray map {settings.ray_map}^2, "
           f"octree depth {settings.octree_depth}, 1 bounce)")

    build = _Scene([mirror], scene.box, settings)
    eye = scene.grid().locations()[13]
    secs, (arrays, stats, _) = _best(lambda: build.build_location(eye))
    row("build per location, one core", secs, "s", PAPER_SECONDS_PER_LOCATION, "~3 min", higher_is_better=False)
    row("bytes per location", stats["bytes"] / 1e6, "MB", np.mean(PAPER_MB_PER_LOCATION), "4.1-5.4 MB",
        higher_is_better=False)
    row("rays per leaf, average (seed rays)", stats["rays_per_leaf_avg"], "", np.mean(PAPER_RAYS_PER_LEAF), "10.4-13.5",
        higher_is_better=False)
    row("rays per leaf, maximum", stats["rays_per_leaf_max"], "", 290, "227-353", higher_is_better=False)

    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        cache = build_cache([mirror], [], scene.grid(), settings, Path(tmp) / "b.reflmorph", box=scene.box)
        wall = time.perf_counter() - t
        row(f"build of {cache.grid.count} locations, all cores (wall)", wall / cache.grid.count, "s/location")
        points = scene.points(100_000)
        n = len(points)
        cache.project(points, 13)
        secs, _ = _best(lambda: cache.project(points, 13))
        row("projection at one location (points near the mirror)", n / secs, "points/s")
        mid = np.array([4.75, -0.25, 0.25])
        cache.morph(points, mid)
        secs, (morphed,) = _best(lambda: cache.morph(points, mid))
        row("dynamic morph, 8 locations", n / secs, "points/s", PAPER_DYNAMIC, "20,000/s")
        static = cache.static(points)
        t = time.perf_counter()
        static.morph(mid)
        cell_change = time.perf_counter() - t
        secs, _ = _best(lambda: static.morph(mid + 0.01))
        row("static morph per frame (CPU blend of cached corners)", n / secs, "points/s", PAPER_STATIC, "200,000/s")
        row("static cell change (8 new corners)", cell_change, "s")
        t = time.perf_counter()
        static.morph(mid + np.array([0.5, 0.0, 0.0]))  # the next cell: 4 corners are new
        row("static cell change to a neighbour (4 new corners)", time.perf_counter() - t, "s")

        exact, seen = sphere_reflection(scene.centre, scene.radius, mid, points)
        cam = PixelCamera(mid, scene.centre)
        ok = morphed.valid & seen
        err = cam.error(morphed.reflection_point[ok], exact[ok])
        env, env_seen = environment_map_reflection(scene.centre, scene.radius, mid, points)
        env_err = cam.error(env[ok & env_seen], exact[ok & env_seen])
        header("Accuracy mid-cell, 1920x1080, 40 deg (cells 1/10 of the eye-mirror distance)")
        row("morph median error", float(np.median(err)), "px", 0.15, "target 0.15 px", higher_is_better=False)
        row("morph p95 error", float(np.percentile(err, 95)), "px", 0.7, "target 0.7 px", higher_is_better=False)
        row("environment map median error", float(np.median(env_err)), "px", float(np.median(err)), "morph",
            higher_is_better=True)
        row("points shown / points the mirror shows", ok.sum() / seen.sum(), "", fmt="{:.4f}")

    header("Embree tracing the same reflections directly (one 1920x1080 frame, one core)")
    floor = quad([0, 0, -1.0], [6, 0, 0], [0, 6, 0], name="floor", subdivisions=8)
    ball = uv_sphere([1.8, 0.6, -0.6], 0.4, 64, 32, name="ball")
    diffuse = Tracer([floor, ball])
    mirror_tracer = Tracer([mirror])
    cam = PixelCamera(mid, scene.centre)
    jj, ii = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    d = (cam.forward[None] + ((jj.ravel() - cam.width / 2) / cam.focal)[:, None] * cam.right
         - ((ii.ravel() - cam.height / 2) / cam.focal)[:, None] * cam.up)
    d /= np.linalg.norm(d, axis=1, keepdims=True)

    def trace_frame():
        hits = mirror_tracer.intersect(np.broadcast_to(mid, d.shape), d)
        sel = hits.hit
        n_ = hits.normal[sel]
        r = d[sel] - 2 * np.einsum("nd,nd->n", d[sel], n_)[:, None] * n_
        return diffuse.intersect(hits.point[sel] + 1e-5 * n_, r), int(sel.sum())

    secs, (_, mirror_pixels) = _best(trace_frame, 2)
    row(f"primary + reflected rays ({mirror_pixels:,} mirror pixels)", secs * 1000, "ms/frame")
    row("rays per second", (len(d) + mirror_pixels) / secs, "rays/s")
