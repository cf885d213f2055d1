"""The add-on's images against Cycles on the shipped scenes, on the CPU and the GPU path: per
mirror pixel, how far (in pixels) the ray-traced image shows the point that reflection morphing
shows there (validation/measure.py: recall, precision, misses, spurious)."""

import numpy as np
import pytest

from blender_support import bpy_ready

pytestmark = pytest.mark.slow  # Cycles renders and the eight scenes' caches: make test-slow

PATHS = ("CPU", "GPU")
# The general mirrors are cut into up to 24 charts, each with up to two images (projection.py),
# each a layer the GPU path morphs per frame: held against Cycles on the CPU path here (the GPU
# path's preparation would double the suite's 20 minutes; the paths' parity is
# tests/test_gpu_parity.py's, the GPU path's figures are the README's).
GENERAL_PATHS = ("CPU",)
SIZE = (320, 180)
# (scene, frames, least recall: share of mirror pixels within 1 px of Cycles)
CASES = [
    ("sphere_mirror", (1, 30), 0.95),
    ("two_mirrors", (1, 30), 0.95),
    ("moving_object", (1, 30), 0.95),
    # The torus is cut into 18 charts (charts.py): measured 95.6% / 98.2% (CPU path), 94.8% / 98.2%
    # (GPU path) recall / precision, 2026-12-18.
    ("curved_reflectors", (1,), 0.92),
]
# Issue 11's general mirrors, at validation.measure's frames (between sampling locations) and
# size: what reflection morphing must reach on each (recall and precision at 1 px).
GENERAL_TARGET = 0.97
# With charts (charts.py), two images per layer, the polish at the eye (morph.py), the search
# across charts (projection.py) and vertices settled on an image's edge (morph.py), one frame
# mid-cell, 320x180, CPU path, recall / precision, 2026-12-22 (before settling, same caches:
# bowl 74.0 / 81.9%, wavy sheet 74.3 / 95.7%, vase 88.1 / 95.0%, knot 71.8 / 83.3%): bowl
# 74.1 / 81.0%, wavy sheet 83.0 / 91.6%, vase 88.0 / 95.0%, knot 71.9 / 82.9%; the GPU path (the
# search through its seed grid): bowl 77.1 / 86.2%, wavy sheet 81.1 / 91.4%, vase 88.0 / 95.6%, knot
# 71.2 / 83.7%; asserted ~7 points below the CPU path's: (scene, recall, precision).
GENERAL_FLOORS = [
    ("bowl", 0.67, 0.75),
    ("wavy_sheet", 0.76, 0.85),
    ("vase", 0.82, 0.87),
    ("knot", 0.64, 0.76),
]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    bpy_ready()
    from validation.measure import measure_scene

    out = {}
    for name, frames, _ in CASES:
        out[name] = measure_scene(name, tmp_path_factory.mktemp(name), frames, SIZE, methods=(*PATHS, "envmap"))
    for name, _, _ in GENERAL_FLOORS:
        # One frame mid-cell (`make mirrors` measures three): each frame is a cell's plan of ~80
        # layers and images. What the balls show is seen by Cycles alone, at all three.
        out[name] = measure_scene(name, tmp_path_factory.mktemp(name), methods=GENERAL_PATHS, count=1)
        out[name, "seen"] = measure_scene(name, tmp_path_factory.mktemp(name), methods=())
    return out


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name, frames, least", CASES)
def test_morphing_agrees_with_cycles(results, name, frames, least, path):
    for frame in frames:
        e = results[name].errors[frame, path]
        assert e.mask.sum() > 1000
        assert e.recall() >= least, (frame, e.recall())
        assert e.precision() >= least, (frame, e.precision())
        # No reflection where the mirror shows only the sky (two images blended, torn patches).
        assert e.spurious_share() <= 0.01, (frame, e.spurious_share())


@pytest.mark.parametrize("path", GENERAL_PATHS)
@pytest.mark.parametrize("name, least_recall, least_precision", GENERAL_FLOORS)
def test_general_mirrors_against_cycles(results, name, least_recall, least_precision, path):
    """Today's floors on the general mirrors; the aim is GENERAL_TARGET for both."""
    m = results[name]
    assert least_recall < GENERAL_TARGET and least_precision < GENERAL_TARGET
    for frame in m.frames:
        assert m.corner_weight[frame] <= 0.25  # between sampling locations
        e = m.errors[frame, path]
        assert e.mask.sum() > 2000
        assert e.recall() >= least_recall, (frame, e.recall())
        assert e.precision() >= least_precision, (frame, e.precision())


@pytest.mark.parametrize("name", [name for name, _, _ in GENERAL_FLOORS])
def test_general_mirrors_show_balls_only_the_mirror_sees(results, name):
    """At least two balls are seen only in the mirror (none of their pixels directly) at some
    measured frame."""
    m = results[name, "seen"]
    only_mirrored = {ball for (frame, ball), (direct, mirrored) in m.seen.items()
                     if ball.endswith(" Ball") and direct == 0 and mirrored > 0}
    assert len(only_mirrored) >= 2, only_mirrored


def _clipped_mean(e, cap=9.0):
    return float(np.minimum(e.pixels[e.mask], cap).mean())


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("name", ["sphere_mirror", "moving_object"])
def test_environment_map_is_ten_times_worse(results, name, path):
    for frame in (1, 30):
        morph, env = results[name].errors[frame, path], results[name].errors[frame, "envmap"]
        assert _clipped_mean(env) >= 10 * _clipped_mean(morph)
        assert env.recall() < 0.1
