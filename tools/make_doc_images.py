"""`make docs`: the README's images. figure1.png comes from `make demo`; panel.png draws what
the sidebar panel's draw() lays out (recorded headless: there is no Blender window here),
with the sample scene's cache built and live reflections on."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROW, WIDTH, PAD = 28, 380, 10


def panel_image(rows) -> np.ndarray:
    import gpu
    from gpu_extras.batch import batch_for_shader

    from validation.figure import draw_2d, text

    H = (len(rows) + 1) * ROW + 2 * PAD
    sh = gpu.shader.from_builtin("UNIFORM_COLOR")

    def rect(x0, y0, x1, y1, colour):
        batch = batch_for_shader(sh, "TRIS", {"pos": [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]}, indices=[(0, 1, 2), (0, 2, 3)])
        sh.bind()
        sh.uniform_float("color", colour)
        batch.draw(sh)

    def draw():
        y = H - PAD - ROW
        rect(0, y, WIDTH, y + ROW, (0.22, 0.22, 0.22, 1))
        text("Reflection Morphing", PAD, y + 8, 15, (1, 1, 1))
        for kind, _, words, depth in rows:
            y -= ROW
            x = PAD + 12 * depth
            if depth:
                rect(x - 6, y, WIDTH - PAD + 4, y + ROW, (0.19, 0.19, 0.19, 1))
            if kind == "operator":
                rect(x, y + 3, WIDTH - PAD, y + ROW - 3, (0.33, 0.33, 0.33, 1))
                text(words, x + (WIDTH - PAD - x) / 2 - 3.6 * len(words), y + 9, 13)
            elif kind in {"prop", "progress"}:
                rect(x, y + 3, WIDTH - PAD, y + ROW - 3, (0.11, 0.11, 0.11, 1))
                text(words, x + 8, y + 9, 13, (0.9, 0.9, 0.9))
            else:
                text(words, x, y + 9, 13, (0.8, 0.8, 0.8))

    return draw_2d(WIDTH, H, draw, background=(0.16, 0.16, 0.16, 1.0))


def main() -> int:
    import bpy

    from addon.blender import live, panel
    from addon.core.png import write_png
    from validation.layout import draw_panel
    from validation.session import open_copy
    from validation.shipped import scene_file

    out = ROOT / "out"
    context = open_copy(scene_file("sphere_mirror"), out)
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    context.view_layer.objects.active = context.scene.objects["Chrome Sphere"]
    live.start(context)
    write_png(ROOT / "docs" / "panel.png", panel_image(draw_panel(panel.REFLMORPH_PT_sidebar, context)))
    live.stop(context)
    figure = out / "figure1.png"
    if not figure.exists():
        from validation import demo

        demo.main(out)
    shutil.copy(figure, ROOT / "docs" / "figure1.png")
    print("wrote docs/panel.png and docs/figure1.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
