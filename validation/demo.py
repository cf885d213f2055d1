"""`make demo`: the paper's Figure 1 on a shipped scene, against Cycles.

Builds the cache of sample_scenes/sphere_mirror.blend (a copy in out/), then for one camera
between sampling locations renders the mirror three ways (an environment map, Cycles ray
tracing, reflection morphing), measures each one's reflection error against Cycles pixel by
pixel, and writes out/figure1.png (the three images over their error heat maps), a flythrough
of the camera path (out/flythrough/*.png, and out/flythrough.mp4 where ffmpeg is built in)
and prints a table of frame times and errors (validation/measure.py's); out/demo.json holds
each method's recall and precision at 1 px (addon/core/compare.py).

``--quick`` (the test matrix's check of every Blender version): half the size, 16 Cycles
samples, no flythrough; the same comparison with Cycles.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENE = "sphere_mirror"
SIZE = (640, 360)
QUICK_SIZE = (320, 180)
CYCLES_SAMPLES = 64
QUICK_CYCLES_SAMPLES = 16  # the pretty image only: the errors come from render_positions
FRAME = 24  # mid-path: between sampling locations
FLY_STEP = 3


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _positions_image(truth) -> np.ndarray:
    """What each pixel sees, as a colour: position modulo 1 (the truth made visible)."""
    p = np.nan_to_num(truth.position, nan=0.0)
    img = np.where(np.isnan(truth.position[..., :1]), 0.1, 0.25 + 0.75 * np.mod(p, 1.0))
    return (np.clip(img[::-1], 0, 1) * 255).astype(np.uint8)


def main(out: Path = ROOT / "out", quick: bool = False) -> int:
    import bpy

    start = time.perf_counter()
    size, samples = (QUICK_SIZE, QUICK_CYCLES_SAMPLES) if quick else (SIZE, CYCLES_SAMPLES)
    from addon.blender import scene as scn
    from addon.blender.gpu import shaders
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView
    from addon.cli import progress_line
    from addon.core import build_cache
    from addon.core.png import write_png
    from addon.core.compare import heat_map
    from addon.blender.groundtruth import render_cycles, render_positions
    from validation.figure import compose, to_srgb8
    from validation.measure import table_header, table_row
    from validation.session import open_copy
    from validation.shipped import scene_file

    blend = scene_file(SCENE)
    print(f"Reflection Morphing demo: {blend.relative_to(ROOT) if blend.is_relative_to(ROOT) else blend} -> "
          f"{out.relative_to(ROOT) if out.is_relative_to(ROOT) else out}")
    context = open_copy(blend, out)
    scene = context.scene
    inputs = scn.build_inputs(context)
    print(f"1/5 building the cache: {inputs.grid.count} sampling locations, ray maps {inputs.settings.ray_map}^2")
    (_, seconds) = _timed(lambda: build_cache(inputs.reflectors, [], inputs.grid, inputs.settings, scn.cache_path(),
                                              progress=progress_line, box=inputs.box))
    cache = scn.open_current_cache(context)
    print(f"\n    {seconds:.1f} s, {cache.stats['bytes_per_location'] * cache.grid.count / 1e6:.0f} MB")

    print("2/5 preparing the live path (refining reflected geometry, GPU morph)")
    view, seconds = _timed(lambda: ReflectionView(context, cache))
    print(f"    {seconds:.1f} s, {view.static_triangles:,} reflected triangles, {view.description}")

    scene.frame_set(FRAME)
    bounces = scene.reflmorph.bounces
    print(f"3/5 frame {FRAME}: environment map, Cycles, reflection morphing")
    render_camera(context, cache, size=size, view=view)  # the cell's textures, once
    morph, t_morph = _timed(lambda: render_camera(context, cache, size=size, view=view))
    env, t_env = _timed(lambda: render_camera(context, cache, size=size, view=view, reflections="envmap"))
    cycles, t_cycles = _timed(lambda: render_cycles(scene, size=size, samples=samples))
    truth = render_positions(scene, size=size, reflections=bounces)
    errors = {}
    for name, kind in (("environment map", "envmap"), ("reflection morphing", "morph")):
        f = render_camera(context, cache, size=size, view=view, mode=shaders.POSITION, reflections=kind)
        errors[name] = truth.error_of(f.colour)

    print("4/5 figure")
    e_env, e_morph = errors["environment map"], errors["reflection morphing"]
    figure = compose(
        [[to_srgb8(env.colour), to_srgb8(cycles), to_srgb8(morph.colour)],
         [heat_map(e_env), _positions_image(truth), heat_map(e_morph)]],
        [["Environment map (cube map at the mirror centre)", f"Cycles, ray traced ({samples} samples)", "Reflection morphing"],
         [f"env. map vs Cycles: {100 * e_env.recall():.1f}% of mirror px within 1 px",
          "what each pixel sees (Cycles, position-coded)",
          f"morphing vs Cycles: {100 * e_morph.recall():.1f}% within 1 px"]],
        title=f"{SCENE}.blend, frame {FRAME}: heat maps blue 0 px .. red >= 8 px off, magenta missed, "
              "yellow shown on the sky")
    write_png(out / "figure1.png", figure)
    (out / "demo.json").write_text(json.dumps({
        "blender": bpy.app.version_string, "scene": SCENE, "frame": FRAME, "size": list(size), "cycles_samples": samples,
        "mirror_pixels": int(truth.judged.sum()),
        "recall": {"environment map": e_env.recall(), "reflection morphing": e_morph.recall()},
        "precision": {"environment map": e_env.precision(), "reflection morphing": e_morph.precision()},
    }, indent=1))

    if quick:
        print("5/5 flythrough: skipped (--quick)")
        times = []
    else:
        times = _flythrough(context, cache, view, size, out)

    print(f"\nFrame {FRAME} at {size[0]}x{size[1]}, reflections against Cycles ({int(truth.judged.sum()):,} mirror pixels):")
    print(table_header("per frame"))
    print(table_row("environment map", f"{t_env * 1000:.0f}ms", e_env))
    print(f"  {f'Cycles ({samples} spp)':<24} {f'{t_cycles:.1f}s':>12} {'(reference)':>12}")
    print(table_row("reflection morphing", f"{t_morph * 1000:.0f}ms", e_morph))
    if times:
        print(f"  flythrough frames: {1000 * np.median(times):.0f} ms median (offscreen, software GPU: llvmpipe here)")
    print(f"\nwrote {out / 'figure1.png'}; done in {time.perf_counter() - start:.0f} s")
    return 0


def _flythrough(context, cache, view, size, out: Path) -> list[float]:
    """The camera path as PNG frames (and a video where ffmpeg is built in); the frame times."""
    from addon.blender.render import render_camera
    from addon.core.png import write_png
    from validation.figure import to_srgb8, write_video

    scene = context.scene
    print(f"5/5 flythrough, frames {scene.frame_start}-{scene.frame_end} step {FLY_STEP}")
    frames, times = [], []
    for i, k in enumerate(range(scene.frame_start, scene.frame_end + 1, FLY_STEP)):
        scene.frame_set(k)
        f, t = _timed(lambda: render_camera(context, cache, size=size, view=view))
        times.append(t)
        path = out / "flythrough" / f"frame_{i:03d}.png"
        write_png(path, to_srgb8(f.colour))
        frames.append(path)
        print(f"\r    {i + 1} frames", end="", flush=True)
    video = write_video(frames, out / "flythrough.mp4")
    print(f"\n    {out / 'flythrough'}/ ({len(frames)} PNG frames){' and flythrough.mp4' if video else ''}")
    return times


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="half size, fewer Cycles samples, no flythrough")
    ap.add_argument("--out", type=Path, default=ROOT / "out", help="output folder (default: out/)")
    args = ap.parse_args()
    sys.exit(main(args.out.resolve(), args.quick))
