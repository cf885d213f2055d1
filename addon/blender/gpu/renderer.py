"""The passes that put morphed reflections on mirrors.

1. ids: the reflectors alone, each pixel records which one is in front (a stencil by hand:
   Blender's gpu module has none);
2. reflection: every layer's reflected triangles at their virtual points, depth-tested among
   themselves (virtual depth = path length, so nearer reflected surfaces win), kept only on
   their own reflector's pixels;
3. composite: the reflectors drawn into the target with its depth test (so objects in front of
   a mirror hide it), each pixel showing what pass 2 left there.
The caller draws the rest of the scene (Blender's viewport, or the offscreen render's pass 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader
from mathutils import Matrix

from . import shaders

LIGHT = (0.3, -0.4, 0.87, 0.35)  # towards the light, and the ambient share


def as_matrix(m: np.ndarray) -> Matrix:
    """A numpy 4x4 (row-major, column vectors) as the Matrix gpu's uniform_float takes for a MAT4."""
    return Matrix(np.asarray(m, np.float64).tolist())


@dataclass
class Surface:
    """A material's uniforms."""

    colour: tuple = (0.8, 0.8, 0.8, 1.0)
    image: object | None = None  # GPUTexture


@dataclass
class DrawItem:
    """A batch of reflected triangles of one layer and material."""

    batch: object
    reflector: int  # the layer's first reflector: where the triangles may show
    surface: Surface
    shader: str = "virtual"  # "virtual", "blend" (data: BlendUniforms) or "gpu" (data: gpu_morph.GpuDraw)
    data: object = None


@dataclass
class BlendUniforms:
    corners: object  # GPUTexture of corner projections
    params: object  # GPUUniformBuf: 8 x (corner x, y, z, weight), then (eye x, y, z, least weight share)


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


class ReflectionRenderer:
    def __init__(self):
        self._ids = None
        self._reflection = None
        self._white = None

    def _targets(self, size):
        if self._ids is None or self._ids.size != tuple(size):
            self._ids, self._reflection = _Target(size), _Target(size)
        return self._ids, self._reflection

    @staticmethod
    def reflector_batch(positions, triangles, kind="id"):
        shader = shaders.reflector_id() if kind == "id" else shaders.mirror()
        return batch_for_shader(shader, "TRIS", {"pos": np.asarray(positions, np.float32)},
                                indices=np.asarray(triangles, np.int32))

    def reflections(self, view_proj, size, reflectors: list, items: list[DrawItem], background=(0, 0, 0, 0),
                    mode: int = shaders.SHADED) -> _Target:
        """Passes 1 and 2. ``reflectors``: (index, id batch) pairs."""
        ids, target = self._targets(size)
        vp = as_matrix(view_proj)
        with ids.fb.bind():
            ids.fb.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            sh = shaders.reflector_id()
            sh.bind()
            sh.uniform_float("view_proj", vp)
            for index, batch in reflectors:
                sh.uniform_float("reflector", float(index))
                batch.draw(sh)
        with target.fb.bind():
            target.fb.clear(color=tuple(background), depth=1.0)
            gpu.state.depth_test_set("LESS")
            gpu.state.depth_mask_set(True)
            for item in items:
                self._draw_item(item, vp, ids.colour, mode)
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
        return target

    def _draw_item(self, item: DrawItem, vp, ids_texture, mode):
        from . import gpu_morph

        sh = {"blend": shaders.reflected_blend, "gpu": gpu_morph.draw_shader}.get(item.shader, shaders.reflected_virtual)()
        sh.bind()
        sh.uniform_float("view_proj", vp)
        sh.uniform_float("reflector", float(item.reflector))
        sh.uniform_sampler("ids", ids_texture)
        set_surface(sh, item.surface, mode, self._white_texture())
        if item.shader == "blend":
            sh.uniform_sampler("corners", item.data.corners)
            sh.uniform_block("blend", item.data.params)
        elif item.shader == "gpu":
            d = item.data
            sh.uniform_sampler("triangles", d.mesh.triangles)
            for name, image in d.outputs.items():
                sh.uniform_sampler(name, image)
            item.batch.draw_range(sh, elem_start=d.start, elem_count=d.count)
            return
        item.batch.draw(sh)

    def _white_texture(self):
        if self._white is None:
            self._white = gpu.types.GPUTexture((1, 1), format="RGBA32F",
                                               data=gpu.types.Buffer("FLOAT", 4, [1.0, 1.0, 1.0, 1.0]))
        return self._white

    def composite(self, view_proj, mirrors: list, reflection: _Target, passthrough: bool = False):
        """Pass 3, into the bound framebuffer. ``mirrors``: (mirror batch, tint) pairs."""
        sh = shaders.mirror()
        sh.bind()
        sh.uniform_float("view_proj", as_matrix(view_proj))
        sh.uniform_sampler("reflection", reflection.colour)
        gpu.state.depth_test_set("LESS_EQUAL")
        for batch, tint in mirrors:
            sh.uniform_float("tint", (0.0, 0.0, 0.0, 0.0) if passthrough else (*tint[:3], 1.0))
            batch.draw(sh)
        gpu.state.depth_test_set("NONE")


def set_surface(sh, surface: Surface, mode: int, white):
    sh.uniform_float("colour", tuple(surface.colour))
    sh.uniform_float("light_dir", LIGHT)
    sh.uniform_int("output_mode", int(mode))
    sh.uniform_int("use_image", int(surface.image is not None))
    sh.uniform_sampler("image", surface.image if surface.image is not None else white)
