"""A line of text over the 3D view while live reflections are approximate: the eye is outside
the sampling volume, so the nearest cell's reflections are shown (Grid.clamp), without the
parallax beyond it. Drawn with blf in a POST_PIXEL handler; the same words go to the panel and
the command line."""

from __future__ import annotations

import blf
import bpy
import numpy as np

# Where the text sits: pixels from the region's left and top edges (at UI scale 1), its size.
_MARGIN = (20, 60)
_SIZE = 14
_COLOUR = (1.0, 0.75, 0.2, 1.0)


def outside_text(grid, eye) -> str:
    """What to say about reflections seen from ``eye`` ("" when they are exact)."""
    cell = grid.locate(eye)
    if cell.inside:
        return ""
    amount = f"{cell.outside:.1f}" if cell.outside >= 0.1 else f"{cell.outside:.2g}"
    return f"outside the sampling volume by {amount} m: reflections approximate"


def view_eye(rv3d):
    """The eye of a perspective 3D view, None for an orthographic one (no eye point)."""
    if rv3d is None or not rv3d.is_perspective:
        return None
    return np.array(rv3d.view_matrix.inverted().translation)


class ViewportNotice:
    """The POST_PIXEL handler of a live session over ``cache``."""

    def __init__(self, cache):
        self.cache = cache
        self.handle = bpy.types.SpaceView3D.draw_handler_add(self._draw, (), "WINDOW", "POST_PIXEL")

    def close(self):
        if self.handle is not None:
            bpy.types.SpaceView3D.draw_handler_remove(self.handle, "WINDOW")
            self.handle = None

    def _draw(self):
        region, eye = bpy.context.region, view_eye(bpy.context.region_data)
        text = outside_text(self.cache.grid, eye) if eye is not None and region is not None else ""
        if not text:
            return
        scale = bpy.context.preferences.system.ui_scale
        blf.size(0, _SIZE * scale)
        blf.color(0, *_COLOUR)
        blf.position(0, _MARGIN[0] * scale, region.height - _MARGIN[1] * scale, 0)
        blf.draw(0, text)
