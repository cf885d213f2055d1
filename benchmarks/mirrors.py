"""General mirrors (issue 11, sample_scenes/{bowl,wavy_sheet,vase,knot}.blend): per scene what a
sampling location costs and how well the mirror is shown at one frame between locations (CPU path,
validation.measure's size): charts per location, rays per location (ray-map texels holding a
ray, over all planes), MB per location, build seconds per location (one core), recall and
precision at 1 px against Cycles. A chart is a part of the mirror on which a point has one
image (charts.py); the column counts those a location's ray maps see (its first-bounce
layers)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from validation.measure import GENERAL_SCENES, SIZE, measure_scene


def _charts(entry: dict) -> int:
    """Charts one location sees, from its manifest entry: its first-bounce layers."""
    return sum(len(layer) == 1 for layer in entry["layers"])


def _rays(cache) -> float:
    """Rays stored per location, on average over the cache's locations."""
    return float(np.mean([sum(int(p.valid.sum()) for p in cache.location(i).rays.planes)
                          for i in range(cache.grid.count)]))


def run():
    from addon.core import load_cache

    print(f"\nGeneral mirrors: per sampling location, and against Cycles at {SIZE[0]}x{SIZE[1]} (one frame, CPU path)")
    print(f"  {'scene':<12} {'locations':>9} {'charts':>7} {'rays':>8} {'MB':>6} {'build s':>8} {'recall':>8} "
          f"{'precision':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in GENERAL_SCENES:
            m = measure_scene(name, Path(tmp) / name, count=1)
            cache = load_cache(m.cache_folder)
            e = m.errors[m.frames[0], "CPU"]
            stats = m.manifest["stats"]
            charts = np.mean([_charts(entry) for entry in m.manifest["locations"]])
            print(f"  {name:<12} {m.locations:>9} {charts:>7.1f} {_rays(cache):>8,.0f} "
                  f"{stats['bytes_per_location'] / 1e6:>6.2f} {stats['seconds_per_location']:>8.2f} "
                  f"{100 * e.recall():>7.1f}% {100 * e.precision():>9.1f}%")
