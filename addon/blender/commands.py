"""The command line's Blender side: open a .blend, apply overrides, build or render.

Overrides are checked by the engine's own validation (Grid, BuildSettings) before anything is
set in Blender, and given to the build directly: Blender's property limits would clamp them.
They are not saved into the .blend; the panel reads a cache's grid and settings from the cache.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import bpy

from ..core import BuildSettings, Grid, InputError, load_cache
from ..core.refinement import make_grids
from . import register_standalone
from . import scene as scn
from .jobs import GRIDS
from .notice import outside_text

# A .blend starts with "BLENDER", or is gzip- or zstd-compressed.
_BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")
# Offscreen renders larger than this per side exceed what GPUs allocate.
MAX_RESOLUTION = 16384


def _ready(blend: str | None):
    if blend:
        _open(Path(blend))
    register_standalone()  # the bpy module: register the add-on ourselves
    return bpy.context


def _open(path: Path):
    try:
        mode = os.stat(path).st_mode
    except OSError as e:
        raise InputError(f"cannot open {path}: {e.strerror or e}") from None
    if not stat.S_ISREG(mode):
        raise InputError(f"{path} is {'a folder' if stat.S_ISDIR(mode) else 'not a file'}, not a .blend file")
    try:
        with open(path, "rb") as f:
            head = f.read(7)
    except OSError as e:
        raise InputError(f"cannot read {path}: {e.strerror or e}") from None
    if not head.startswith(_BLEND_MAGIC):
        raise InputError(f"{path} is not a .blend file")
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
    except RuntimeError as e:  # truncated or from a newer Blender: Blender's own words
        reason = str(e).strip().removeprefix("Error:").strip().splitlines()[0]
        raise InputError(f"cannot open {path}: {reason}") from None


def _tag_reflectors(context, names_text: str):
    scene = context.scene
    names = [n.strip() for n in names_text.split(",") if n.strip()]
    missing = [n for n in names if n not in scene.objects]
    if missing:
        raise InputError(f"no object named {', '.join(missing)} in scene '{scene.name}'")
    for n in names:
        why = scn.why_not_reflector(scene.objects[n])
        if why:
            raise InputError(why)
    for ob in scene.objects:
        ob.reflmorph.reflector = ob.name in names


def _settings_given(args) -> dict:
    return {prop: getattr(args, key) for key, prop in (("ray_map", "ray_map"), ("depth", "octree_depth"),
                                                       ("bounces", "bounces"), ("seed_stride", "seed_stride"))
            if getattr(args, key, None) is not None}


def _grid_given(args) -> Grid | None:
    vectors = [getattr(args, k, None) for k in ("grid_lo", "grid_hi", "grid_shape")]
    if all(v is None for v in vectors):
        return None
    if not all(v is not None for v in vectors):
        raise InputError("--grid-lo, --grid-hi and --grid-shape go together")
    return Grid(*vectors)


def _check_build_args(args):
    """Overrides out of range are refused before Blender opens the file (by the engine's own
    checks: Blender's property limits would clamp them)."""
    BuildSettings(**_settings_given(args))
    _grid_given(args)
    if args.out is not None and not args.out.strip():
        raise InputError("--out is empty: name the cache folder, or leave --out out for the default")


def run(args, progress=None) -> str:
    """``progress(done, total, eta)``: called as the build goes (the command line's progress line)."""
    (_check_build_args if args.command == "build" else _check_render_args)(args)
    context = _ready(args.blend)
    if args.command == "build":
        return build(context, args, progress)
    return render(context, args)


def build(context, args, progress=None) -> str:
    from ..core import build_cache

    settings = BuildSettings(**{**scn.build_settings(context.scene).to_json(), **_settings_given(args)})
    if args.reflectors:
        _tag_reflectors(context, args.reflectors)
    inputs = scn.build_inputs(context, _grid_given(args), settings)
    path = Path(args.out) if args.out is not None else scn.cache_path()
    n = inputs.grid.count
    print(f"building {n} locations ({', '.join(m.name for m in inputs.reflectors)}) into {path}")
    cache = build_cache(inputs.reflectors, [], inputs.grid, inputs.settings, path, workers=args.workers,
                        progress=progress, shard=args.shard, box=inputs.box,
                        notice=lambda text: print(f"\n{text}", file=sys.stderr))
    if cache is None:
        return f"shard {args.shard[0]}/{args.shard[1]} built in {path}; run 'merge' once every shard is done"
    print(GRIDS)
    skipped = make_grids(path)
    if skipped is not None:
        print(skipped, file=sys.stderr)
    st = cache.stats
    return f"cache ready: {n} locations, {st['bytes_per_location'] * n / 1e6:.1f} MB in {path}"


def _check_render_args(args):
    """What can be refused before Blender opens the file."""
    if args.resolution is not None and not all(1 <= v <= MAX_RESOLUTION for v in args.resolution):
        w, h = args.resolution
        raise InputError(f"--resolution must be WxH with each from 1 to {MAX_RESOLUTION} pixels, got {w}x{h}")
    out = Path(args.out)
    if out.is_dir():
        raise InputError(f"--out {out} is a folder; name the PNG file to write")
    if not out.parent.is_dir():
        raise InputError(f"--out {out}: the folder {out.parent} does not exist")


def render(context, args) -> str:
    from .render import render_camera, write_png

    scene = context.scene
    camera = scene.objects.get(args.camera) if args.camera else scene.camera
    if camera is None or camera.type != "CAMERA":
        raise InputError(f"no camera {'named ' + args.camera if args.camera else 'in the scene'}")
    if args.reflectors:
        _tag_reflectors(context, args.reflectors)
    cache = load_cache(Path(args.cache) if args.cache else scn.cache_path())
    note = scn.adopt_reflectors(context, cache)
    if note:
        print(f"note: {note}")
    scn.check_current(context, cache)
    warning = outside_text(cache.grid, camera.matrix_world.translation)
    if warning:
        print(f"warning: camera '{camera.name}' is {warning}", file=sys.stderr)
    frame = render_camera(context, cache, camera, args.resolution)
    try:
        write_png(args.out, frame)
    except OSError as e:
        raise InputError(f"cannot write {args.out}: {e.strerror or e}") from None
    h, w = frame.colour.shape[:2]
    return f"wrote {args.out} ({w}x{h}, camera '{camera.name}')"
