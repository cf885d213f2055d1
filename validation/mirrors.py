"""`make mirrors`: reflection morphing against Cycles on issue 11's general mirrors.

For each of sample_scenes/{bowl,wavy_sheet,vase,knot}.blend (or the scenes named), builds its
cache (a copy in out/mirrors/<scene>/) and compares the CPU and GPU paths with Cycles at three
frames between sampling locations (validation/measure.py), printing `make demo`'s table per
scene, with the frame's heaviest corner weight (1 at a sampling location, 1/8 mid-cell), and
writing each frame's heat map (out/mirrors/<scene>_<frame>_<path>.png: blue 0 px .. red 8+ px,
magenta missed, yellow shown on the sky). The aim (issue 11): recall and precision >= 97%.

    python -m validation.mirrors [SCENE ...] [--paths CPU,GPU] [--size 480x270]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .measure import GENERAL_SCENES, SIZE, measure_scene, table_header, table_row

ROOT = Path(__file__).resolve().parents[1]
TARGET = 0.97


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", default=list(GENERAL_SCENES), help="sample scenes to measure")
    ap.add_argument("--paths", default="CPU,GPU", help="draw paths, comma-separated")
    ap.add_argument("--size", default=f"{SIZE[0]}x{SIZE[1]}", help="render size WxH")
    ap.add_argument("--out", default=str(ROOT / "out" / "mirrors"), help="folder for the caches and heat maps")
    args = ap.parse_args(argv)
    paths = tuple(args.paths.split(","))
    size = tuple(int(v) for v in args.size.split("x"))
    out = Path(args.out)
    start = time.perf_counter()

    from addon.core.compare import heat_map
    from addon.core.png import write_png

    worst = {}
    for name in args.scenes:
        m = measure_scene(name, out / name, size=size, methods=paths)
        stats = m.manifest["stats"]
        per = stats["seconds_per_location"]  # None: every location was kept from an earlier build
        print(f"\n{name}: {m.locations} sampling locations, cache built in {m.build_seconds:.1f} s "
              f"({'-' if per is None else f'{per:.2f}'} s and {stats['bytes_per_location'] / 1e6:.1f} MB per location), "
              f"live path prepared in {m.view_seconds:.1f} s")
        print(f"Reflections against Cycles at {size[0]}x{size[1]}, per frame (heaviest corner weight):")
        print(table_header("frame"))
        for frame in m.frames:
            for path in paths:
                e = m.errors[frame, path]
                print(table_row(f"morphing, {path} path", f"{frame} ({m.corner_weight[frame]:.2f})", e))
                write_png(out / f"{name}_{frame}_{path}.png", heat_map(e))
        worst[name] = (min(e.recall() for e in m.errors.values()), min(e.precision() for e in m.errors.values()))
    print(f"\nLeast over frames and paths (aim: both >= {100 * TARGET:.0f}%):")
    for name, (r, p) in worst.items():
        print(f"  {name:<18} recall {100 * r:5.1f}%  precision {100 * p:5.1f}%")
    print(f"\nheat maps in {out}; done in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
