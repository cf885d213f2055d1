"""The command line's Blender side: open a .blend, apply overrides, build or render."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core import Grid, InputError
from . import register_standalone
from . import scene as scn


def _ready(blend: str | None):
    if blend:
        path = Path(blend)
        if not path.exists():
            raise InputError(f"no such file: {blend}")
        bpy.ops.wm.open_mainfile(filepath=str(path.resolve()))
    register_standalone()  # the bpy module: register the add-on ourselves
    return bpy.context


def _overrides(context, args):
    scene = context.scene
    if args.reflectors:
        names = [n.strip() for n in args.reflectors.split(",") if n.strip()]
        missing = [n for n in names if n not in scene.objects]
        if missing:
            raise InputError(f"no object named {', '.join(missing)} in scene '{scene.name}'")
        for ob in scene.objects:
            ob.reflmorph.reflector = ob.name in names
    for key, prop in (("ray_map", "ray_map"), ("depth", "octree_depth"), ("bounces", "bounces")):
        value = getattr(args, key, None)
        if value is not None:
            setattr(scene.reflmorph, prop, value)
    given = [getattr(args, k, None) for k in ("grid_lo", "grid_hi", "grid_shape")]
    if any(g is not None for g in given):
        if not all(g is not None for g in given):
            raise InputError("--grid-lo, --grid-hi and --grid-shape go together")
        return Grid(args.grid_lo, args.grid_hi, args.grid_shape)
    return None


def run(args) -> str:
    context = _ready(args.blend)
    if args.command == "build":
        return build(context, args)
    return render(context, args)


def build(context, args) -> str:
    from ..cli import progress_line
    from ..core import build_cache

    grid = _overrides(context, args)
    inputs = scn.build_inputs(context, grid)
    path = Path(args.out) if args.out else scn.cache_path()
    n = inputs.grid.count
    print(f"building {n} locations ({', '.join(m.name for m in inputs.reflectors)}) into {path}")
    cache = build_cache(inputs.reflectors, [], inputs.grid, inputs.settings, path, workers=args.workers,
                        progress=progress_line, shard=args.shard, box=inputs.box)
    if cache is None:
        return f"shard {args.shard[0]}/{args.shard[1]} built in {path}; run 'merge' once every shard is done"
    st = cache.stats
    return f"cache ready: {n} locations, {st['bytes_per_location'] * n / 1e6:.1f} MB in {path}"


def render(context, args) -> str:
    from .render import render_camera, write_png

    scene = context.scene
    camera = scene.objects.get(args.camera) if args.camera else scene.camera
    if camera is None or camera.type != "CAMERA":
        raise InputError(f"no camera {'named ' + args.camera if args.camera else 'in the scene'}")
    _overrides(context, args)
    # The cache's own grid and settings: it may have been built with command-line overrides.
    cache = scn.open_current_cache(context, Path(args.cache) if args.cache else None, use_scene_grid=False)
    frame = render_camera(context, cache, camera, args.resolution)
    write_png(args.out, frame)
    h, w = frame.colour.shape[:2]
    return f"wrote {args.out} ({w}x{h}, camera '{camera.name}')"
