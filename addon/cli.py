"""The command line: ``python -m addon <command>`` (with the bpy module) or, inside Blender,
``blender -b scene.blend --python-expr "import bl_ext.user_default.reflection_morphing.cli as c; c.main(['build'])"``.

Parsing imports no bpy: ``info`` and ``merge`` work on a cache folder without Blender.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import time


class _Parser(argparse.ArgumentParser):
    """Usage mistakes in one line on stderr (exit status 2, as argparse's)."""

    def error(self, message):
        self.exit(2, f"error: {message} (see '{self.prog} --help')\n")


def _number(text: str, kind):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a {'whole ' if kind is int else ''}number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"'{text}' is not a finite number")
    return value


def _vector(text: str, kind=float, n=3):
    parts = text.split(",")
    if len(parts) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got '{text}'")
    return tuple(_number(p, kind) for p in parts)


def _resolution(text: str):
    parts = text.lower().split("x")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 640x480), got '{text}'")
    return tuple(_number(p, int) for p in parts)


def _shard(text: str):
    try:
        i, n = (int(p) for p in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected i/n (e.g. 0/4), got '{text}'") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"shard i/n needs 0 <= i < n, got '{text}'")
    return i, n


# Options whose value may start with a minus sign ("--grid-lo -2,-7,2"): argparse would take
# the value for an option, so it is joined to its option first ("--grid-lo=-2,-7,2").
_SIGNED = ("--grid-lo", "--grid-hi", "--resolution")


def _join_signed(argv: list[str]) -> list[str]:
    out = []
    for a in argv:
        if out and out[-1] in _SIGNED and re.match(r"-[\d.]", a):
            out[-1] += "=" + a
        else:
            out.append(a)
    return out


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m addon", description="Reflection Morphing caches from the command line")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build (or resume) the cache of a .blend file, next to it")
    b.add_argument("blend", nargs="?", help="the .blend file (omit inside Blender: the open file)")
    b.add_argument("--shard", type=_shard, help="build every n-th location only, i/n (farm); join with 'merge'")
    b.add_argument("--workers", type=lambda t: _number(t, int), help="threads (default: all cores)")
    b.add_argument("--reflectors", help="comma-separated object names to tag as reflectors (else the tagged ones)")
    b.add_argument("--grid-lo", type=_vector, help="x,y,z of the sampling box (else the sampling volume)")
    b.add_argument("--grid-hi", type=_vector)
    b.add_argument("--grid-shape", type=lambda t: _vector(t, int), help="nx,ny,nz nodes")
    b.add_argument("--ray-map", type=lambda t: _number(t, int), help="pixels per side of each ray map")
    b.add_argument("--depth", type=lambda t: _number(t, int), help="octree depth")
    b.add_argument("--bounces", type=lambda t: _number(t, int))
    b.add_argument("--seed-stride", type=lambda t: _number(t, int),
                   help="one octree seed ray per k x k ray-map texels (default 8; 2 finds more of a curved "
                        "mirror's images, about twice the cache)")
    b.add_argument("--out", help="cache folder (default: <blend name>.reflmorph next to it)")
    r = sub.add_parser("render", help="render the scene camera through the add-on's drawing path (offscreen)")
    r.add_argument("blend", nargs="?")
    r.add_argument("--out", required=True, help="PNG file to write")
    r.add_argument("--camera", help="camera object name (default: the scene camera)")
    r.add_argument("--resolution", type=_resolution, help="WxH")
    r.add_argument("--cache", help="cache folder (default: next to the .blend)")
    r.add_argument("--reflectors", help="comma-separated object names to treat as reflectors (else the tagged ones)")
    m = sub.add_parser("merge", help="join a farm's shard manifests into the cache manifest")
    m.add_argument("cache", help="cache folder")
    i = sub.add_parser("info", help="describe a cache folder")
    i.add_argument("cache", help="cache folder")
    return p


_progress_shown = False


def progress_line(done: int, total: int, eta: float):
    global _progress_shown
    eta_text = "" if math.isnan(eta) else f", {eta:5.1f} s left"
    print(f"\r  {done}/{total} locations{eta_text}   ", end="", file=sys.stderr, flush=True)
    _progress_shown = True


def main(argv=None) -> int:
    global _progress_shown
    _progress_shown = False
    args = parser().parse_args(_join_signed(list(sys.argv[1:] if argv is None else argv)))
    from .core import ReflMorphError

    try:
        if args.command == "info":
            return _info(args.cache)
        if args.command == "merge":
            from .core import merge_shards

            cache = merge_shards(args.cache)
            print(f"merged {cache.grid.count} locations into {args.cache}/manifest.json")
            return 0
        from .blender import commands

        start = time.perf_counter()
        message = commands.run(args, progress_line)
        print(f"{chr(10) if _progress_shown else ''}{message} ({time.perf_counter() - start:.1f} s)")
        return 0
    except ReflMorphError as e:
        text = " ".join(str(e).split())  # one line, whatever the message holds
        print(f"{chr(10) if _progress_shown else ''}error: {text}", file=sys.stderr)
        return 2


def _info(path) -> int:
    from .core import load_cache

    cache = load_cache(path)
    s = cache.stats
    print(f"{path}: {cache.grid.count} locations, grid {cache.grid.shape} from {cache.grid.lo.round(3).tolist()} "
          f"to {cache.grid.hi.round(3).tolist()}")
    print(f"  ray map {cache.settings.ray_map}^2, octree depth {cache.settings.octree_depth}, "
          f"{cache.settings.bounces} bounce(s), seed stride {cache.settings.seed_stride}; layers {cache.layers}")
    print(f"  {s['bytes_per_location'] / 1e6:.2f} MB per location, {s['rays_per_leaf_avg']:.1f} rays per leaf "
          f"(max {s['rays_per_leaf_max']})")
    return 0
