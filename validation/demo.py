"""`make demo`: build a cache for a sphere mirror and compare its reflections with the exact ones.

Prints, for eyes between sampling locations, where reflection morphing and an environment map
put reflected points, in pixels of a 1080p camera, against the analytic reflection.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from addon.core import BuildSettings, build_cache
from validation.exact import PixelCamera, environment_map_reflection, sphere_reflection
from validation.scenes import SphereScene


def main(out: Path = Path("out")) -> int:
    start = time.perf_counter()
    scene = SphereScene()
    path = out / "demo_sphere.reflmorph"
    print(f"Building the cache of a unit sphere mirror (27 sampling locations, 256^2 ray maps) in {path} ...")

    def progress(done, total, eta):
        print(f"\r  {done}/{total} locations" + ("" if np.isnan(eta) else f", {eta:4.1f} s left"), end="", flush=True)

    cache = build_cache([scene.mirror()], [], scene.grid(), BuildSettings(), path, box=scene.box, progress=progress)
    s = cache.stats
    timing = "kept from an earlier run" if s["seconds_per_location"] is None else f"{s['seconds_per_location']:.2f} s"
    print(f"\n  {timing}, {s['bytes_per_location'] / 1e6:.2f} MB per location, "
          f"{s['rays_per_leaf_avg']:.1f} rays per leaf on average (max {s['rays_per_leaf_max']})")
    points = scene.points(50_000)
    print(f"\nReflection error of {len(points)} points 1.5-4 radii from the mirror, pixels at 1920x1080:")
    print(f"  {'eye':>22}  {'morphing median':>15} {'p95':>6}  {'env. map median':>15} {'p95':>6}  {'morph pts/s':>11}")
    for eye in ([4.75, -0.25, 0.25], [5.25, 0.25, 0.75], [4.6, -0.1, 0.9]):
        cache.morph(points, eye)  # load the cell's locations first
        t = time.perf_counter()
        (proj,) = cache.morph(points, eye)
        rate = len(points) / (time.perf_counter() - t)
        exact, seen = sphere_reflection(scene.centre, scene.radius, eye, points)
        env, env_seen = environment_map_reflection(scene.centre, scene.radius, eye, points)
        cam = PixelCamera(eye, scene.centre)
        ok = proj.valid & seen & env_seen
        m = cam.error(proj.reflection_point[ok], exact[ok])
        e = cam.error(env[ok], exact[ok])
        print(f"  {str(eye):>22}  {np.median(m):15.3f} {np.percentile(m, 95):6.2f}  {np.median(e):15.1f} "
              f"{np.percentile(e, 95):6.1f}  {rate:11,.0f}")
    print(f"\nDone in {time.perf_counter() - start:.1f} s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
