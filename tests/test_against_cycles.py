"""The add-on's images against Cycles on the shipped scenes, on the CPU and the GPU path: per
mirror pixel, how far (in pixels) the ray-traced image shows the point that reflection morphing
shows there."""

import shutil

import numpy as np
import pytest

from blender_support import bpy_ready
from validation.shipped import scene_file

pytestmark = pytest.mark.slow  # Cycles renders and the four scenes' caches: make test-slow

PATHS = ("CPU", "GPU")
SIZE = (320, 180)
# (scene, frames, least share of mirror pixels within 1 px of Cycles)
CASES = [
    ("sphere_mirror", (1, 30), 0.95),
    ("two_mirrors", (1, 30), 0.95),
    ("moving_object", (1, 30), 0.95),
    # Concave torus parts show a point more than once; one image per layer is kept.
    ("curved_reflectors", (1,), 0.94),
]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    bpy = bpy_ready()
    from addon.blender import scene as scn
    from addon.blender.gpu import shaders
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView
    from addon.blender.groundtruth import render_positions

    out = {}
    for name, frames, _ in CASES:
        folder = tmp_path_factory.mktemp(name)
        shutil.copy(scene_file(name), folder)
        bpy.ops.wm.open_mainfile(filepath=str(folder / f"{name}.blend"))
        assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
        context = bpy.context
        cache = scn.open_current_cache(context)
        views = {path: ReflectionView(context, cache, path=path) for path in PATHS}
        assert all(view.path == path for path, view in views.items())
        for frame in frames:
            context.scene.frame_set(frame)
            truth = render_positions(context.scene, size=SIZE, reflections=context.scene.reflmorph.bounces)
            for path, view in views.items():
                f = render_camera(context, cache, size=SIZE, view=view, mode=shaders.POSITION)
                out[name, frame, path] = truth.error_of(f.colour)
            f = render_camera(context, cache, size=SIZE, view=views["CPU"], mode=shaders.POSITION, reflections="envmap")
            out[name, frame, "envmap"] = truth.error_of(f.colour)
    return out


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name, frames, least", CASES)
def test_morphing_agrees_with_cycles(results, name, frames, least, path):
    for frame in frames:
        e = results[name, frame, path]
        assert e.mask.sum() > 1000
        assert e.share_within(1.0) >= least, (frame, e.share_within(1.0))
        # No reflection where the mirror shows only the sky (two images blended, torn patches).
        assert e.spurious_share() <= 0.01, (frame, e.spurious_share())


def _clipped_mean(e, cap=9.0):
    return float(np.minimum(e.pixels[e.mask], cap).mean())


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name", ["sphere_mirror", "moving_object"])
def test_environment_map_is_ten_times_worse(results, name, path):
    for frame in (1, 30):
        morph, env = results[name, frame, path], results[name, frame, "envmap"]
        assert _clipped_mean(env) >= 10 * _clipped_mean(morph)
        assert env.share_within(1.0) < 0.1
