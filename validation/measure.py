"""Reflection morphing against Cycles on a shipped scene (bpy module).

``measure_scene`` opens a copy of ``sample_scenes/<name>.blend`` (on a Blender older than the
shipped files, the same scene built by it: validation/shipped.py), builds its cache with the
panel's Build Cache operator, and at each frame asked for (by default, ``FRAMES_PER_SCENE``
frames between sampling locations) renders the camera's view in POSITION mode with each method
and Cycles' position-coded truth at the same size, compared per mirror pixel by
``addon/core/compare.py`` (recall, precision, misses, spurious). The tests, ``make mirrors``,
``make demo`` (its table) and ``make bench`` use it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# The general mirrors of issue 11 (sample_scenes/make_scenes.py).
GENERAL_SCENES = ("bowl", "wavy_sheet", "vase", "knot")
# Half the scenes' 960 x 540: a mirror spans 150-300 pixels, a ball's image a few to tens.
SIZE = (480, 270)
FRAMES_PER_SCENE = 3


@dataclass
class SceneMeasure:
    name: str
    build_seconds: float  # wall clock of Build Cache, all locations
    cache_folder: Path
    manifest: dict  # the cache's manifest (per location: layers, bytes, seconds)
    frames: list[int]
    corner_weight: dict[int, float] = field(default_factory=dict)  # the eye's heaviest corner: 1 at a node, 1/8 mid-cell
    errors: dict = field(default_factory=dict)  # (frame, method) -> compare.MirrorError
    seen: dict = field(default_factory=dict)  # (frame, object name) -> Cycles' (direct, mirrored) pixels of it
    view_seconds: float = 0.0  # preparing the live path (refining the reflected geometry), per method

    @property
    def locations(self) -> int:
        return len(self.manifest["locations"])


def mid_cell_frames(scene, grid, count: int = FRAMES_PER_SCENE) -> list[int]:
    """``count`` frames spread over the scene's range, each the one of its stretch whose eye is
    furthest from the sampling locations (the smallest heaviest trilinear corner weight)."""
    frames = np.arange(scene.frame_start, scene.frame_end + 1)
    weight = np.array([_corner_weight(scene, grid, f) for f in frames])
    scene.frame_set(scene.frame_start)
    return [int(part[np.argmin(w)]) for part, w in zip(np.array_split(frames, count), np.array_split(weight, count))]


def _corner_weight(scene, grid, frame) -> float:
    scene.frame_set(int(frame))
    return float(grid.locate(np.array(scene.camera.matrix_world.translation)).weights.max())


def measure_scene(name: str, folder: Path, frames=None, size=SIZE, methods=("CPU",),
                  count: int = FRAMES_PER_SCENE) -> SceneMeasure:
    """Build ``name``'s cache in ``folder`` and compare ``methods`` with Cycles at ``frames``
    (default: ``count`` frames of ``mid_cell_frames``)."""
    import bpy

    from addon.blender import scene as scn
    from addon.blender.gpu import shaders
    from addon.blender.groundtruth import render_positions
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView

    from .session import open_copy
    from .shipped import scene_file

    context = open_copy(scene_file(name), Path(folder))
    scene = context.scene
    start = time.perf_counter()
    if bpy.ops.reflmorph.build_cache() != {"FINISHED"}:
        raise RuntimeError(f"{name}: Build Cache did not finish")
    build_seconds = time.perf_counter() - start
    cache = scn.open_current_cache(context)
    grid = scn.sampling_grid(scene)
    frames = list(frames) if frames is not None else mid_cell_frames(scene, grid, count)
    out = SceneMeasure(name, build_seconds, cache.folder, cache.manifest, frames)
    start = time.perf_counter()
    paths = sorted({"CPU" if m == "envmap" else m for m in methods})
    views = {path: ReflectionView(context, cache, path=path) for path in paths}
    out.view_seconds = (time.perf_counter() - start) / max(len(views), 1)  # none: Cycles alone
    for path, view in views.items():
        if view.path != path:
            raise RuntimeError(f"{name}: the {path} path is not available here (got {view.path})")
    for frame in frames:
        scene.frame_set(frame)
        out.corner_weight[frame] = _corner_weight(scene, grid, frame)
        truth = render_positions(scene, size=size, reflections=scene.reflmorph.bounces)
        for k, obj in enumerate(truth.objects):
            here = truth.object_index == k
            out.seen[frame, obj] = (int((here & ~truth.mirror).sum()), int((here & truth.mirror).sum()))
        for method in methods:
            kind = "envmap" if method == "envmap" else "morph"
            f = render_camera(context, cache, size=size, view=views["CPU" if kind == "envmap" else method],
                              mode=shaders.POSITION, reflections=kind)
            out.errors[frame, method] = truth.error_of(f.colour)
    for view in views.values():
        view.close()
    return out


# -- printing: one table format for the demo, `make mirrors` and the benchmarks --------------------

def table_header(second: str) -> str:
    return (f"  {'method':<24} {second:>12} {'recall':>8} {'precision':>10} {'recall 2px':>11} {'missed':>8} "
            f"{'on sky':>8}")


def table_row(label: str, second: str, e) -> str:
    """One method's figures against Cycles: recall and precision at 1 px, recall at 2 px, the
    share of object pixels missed and of sky pixels filled."""
    return (f"  {label:<24} {second:>12} {100 * e.recall():7.1f}% {100 * e.precision():9.1f}% "
            f"{100 * e.recall(2):10.1f}% {100 * e.misses():7.1f}% {100 * e.spurious_share():7.1f}%")
