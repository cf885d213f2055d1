"""The passes that put morphed reflections on mirrors.

1. ids: the reflectors alone, each pixel records which one is in front (a stencil by hand:
   Blender's gpu module has none);
2. reflection, one level per bounce: the layers of that many bounces, their reflected
   triangles at their virtual points, depth-tested among themselves (virtual depth = path
   length, so nearer reflected surfaces win), kept only on their first reflector's pixels and,
   past the first bounce, where the previous level shows their last reflector as a portal;
3. composite: the reflectors drawn into the target with its depth test (so objects in front of
   a mirror hide it), each pixel showing what pass 2 left there, through its portals.
The caller draws the rest of the scene (Blender's viewport, or the offscreen render's pass 0).
"""

from __future__ import annotations

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ...core.settings import MAX_BOUNCES
from . import shaders
from .draw_items import DrawItem, as_matrix


class _Target:
    """A colour + depth framebuffer made of textures, kept while the size stays."""

    def __init__(self, size):
        self.size = tuple(size)
        self.colour = gpu.types.GPUTexture(self.size, format="RGBA32F")
        self.depth = gpu.types.GPUTexture(self.size, format="DEPTH_COMPONENT32F")
        self.fb = gpu.types.GPUFrameBuffer(depth_slot=self.depth, color_slots=(self.colour,))

    def read(self) -> np.ndarray:
        w, h = self.size
        out = np.empty(w * h * 4, np.float32)
        with self.fb.bind():
            self.fb.read_color(0, 0, w, h, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", w * h * 4, out))
        return out.reshape(h, w, 4)

    def read_depth(self) -> np.ndarray:
        w, h = self.size
        out = np.empty(w * h, np.float32)
        with self.fb.bind():
            self.fb.read_depth(0, 0, w, h, data=gpu.types.Buffer("FLOAT", w * h, out))
        return out.reshape(h, w)


class Levels:
    """A colour and a portal texture per bounce, sharing a depth buffer that each level clears:
    a bounce's surfaces are depth-tested among themselves only. Separate textures, not layers
    of one: a level reads the previous level's portals while it draws (no feedback loop)."""

    def __init__(self, size, count):
        self.size, self.count = tuple(size), count
        self.colours = [gpu.types.GPUTexture(self.size, format="RGBA32F") for _ in range(count)]
        self.portals = [gpu.types.GPUTexture(self.size, format="RGBA32F") for _ in range(count)]
        self.depth = gpu.types.GPUTexture(self.size, format="DEPTH_COMPONENT32F")
        self.fbs = [gpu.types.GPUFrameBuffer(depth_slot=self.depth, color_slots=(c, p))
                    for c, p in zip(self.colours, self.portals)]


class ReflectionRenderer:
    def __init__(self):
        self._ids = None
        self._levels = None
        self._white = None

    def _targets(self, size, levels):
        if self._ids is None or self._ids.size != tuple(size):
            self._ids = _Target(size)
        if self._levels is None or self._levels.size != tuple(size) or self._levels.count != levels:
            self._levels = Levels(size, levels)
        return self._ids, self._levels

    @staticmethod
    def reflector_batch(positions, triangles, kind="id"):
        """A reflector's triangles for the id pass (``kind`` "id") or the composite ("mirror")."""
        shader = shaders.reflector_id() if kind == "id" else shaders.mirror()
        return batch_for_shader(shader, "TRIS", {"pos": np.asarray(positions, np.float32)},
                                indices=np.asarray(triangles, np.int32))

    def reflections(self, view_proj, size, reflectors: list, items: list[DrawItem], background=(0, 0, 0, 0),
                    mode: int = shaders.SHADED, levels: int = 1) -> Levels:
        """Passes 1 and 2. ``reflectors``: (index, id batch) pairs; ``levels``: bounces."""
        ids, target = self._targets(size, levels)
        vp = as_matrix(view_proj)
        with ids.fb.bind():
            ids.fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            sh = shaders.reflector_id()
            sh.bind()
            sh.uniform_float("view_proj", vp)
            for index, batch in reflectors:
                sh.uniform_int("reflector", int(index))
                batch.draw(sh)
        for level, fb in enumerate(target.fbs):
            with fb.bind():
                fb.clear(color=tuple(background), depth=1.0)
                gpu.state.depth_test_set("LESS")
                gpu.state.depth_mask_set(True)
                previous = target.portals[level - 1] if level else ids.colour  # unread on level 0
                for item in items:
                    if len(item.layer) == level + 1:
                        self._draw_item(item, vp, ids.colour, previous, level, mode)
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
        return target

    def _draw_item(self, item: DrawItem, vp, ids_texture, portals, level, mode):
        sh = item.shader
        sh.bind()
        sh.uniform_float("view_proj", vp)
        sh.uniform_int("layer_first", int(item.layer[0]))
        sh.uniform_int("layer_last", int(item.layer[-1]))
        sh.uniform_int("layer_bounce", int(level))
        # A portal on the last level leads nowhere: it stays a portal (black), as rays that
        # would need one more bounce.
        sh.uniform_int("surface_portal", int(item.surface.portal))
        sh.uniform_sampler("ids", ids_texture)
        sh.uniform_sampler("portals", portals)
        shaders.set_surface(sh, item.surface, mode, self._white_texture())
        item.bind(sh)
        if item.elements is None:
            item.batch.draw(sh)
        else:
            item.batch.draw_range(sh, elem_start=item.elements[0], elem_count=item.elements[1])

    def visible_reflectors(self, scene_depth: np.ndarray) -> np.ndarray:
        """Which reflector each pixel shows after the last id pass, -1 where none or where the
        scene (``scene_depth``, the same frame's depth without reflectors) is in front."""
        ids = self._ids.read()[..., 0].astype(np.int64) - 1
        return np.where(self._ids.read_depth() <= scene_depth, ids, -1)

    def _white_texture(self):
        if self._white is None:
            self._white = gpu.types.GPUTexture((1, 1), format="RGBA32F",
                                               data=gpu.types.Buffer("FLOAT", 4, [1.0, 1.0, 1.0, 1.0]))
        return self._white

    def composite(self, view_proj, mirrors: list, levels: Levels, passthrough: bool = False):
        """Pass 3, into the bound framebuffer. ``mirrors``: (mirror batch, tint) pairs."""
        sh = shaders.mirror()
        sh.bind()
        sh.uniform_float("view_proj", as_matrix(view_proj))
        for level in range(MAX_BOUNCES):
            k = min(level, levels.count - 1)  # unused levels repeat the last (never read)
            sh.uniform_sampler(f"colour{level}", levels.colours[k])
            sh.uniform_sampler(f"portal{level}", levels.portals[k])
        sh.uniform_int("levels", levels.count)
        sh.uniform_int("passthrough", int(passthrough))
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(True)  # the nearest mirror surface wins, not the last drawn
        for batch, tint in mirrors:
            sh.uniform_float("tint", tuple(tint[:3]))
            batch.draw(sh)
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
