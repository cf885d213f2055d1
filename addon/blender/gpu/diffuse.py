"""Ordinary (diffuse) objects drawn simply shaded: the offscreen render's scene pass, and the
faces of the environment-map baseline."""

from __future__ import annotations

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import shaders
from .draw_items import as_matrix


class DiffusePass:
    def __init__(self, mesh, surfaces):
        sh = shaders.diffuse()
        attrs = {"pos": mesh.positions.astype(np.float32), "nor": mesh.attributes["normal"].astype(np.float32),
                 "uv": mesh.attributes["uv"].astype(np.float32)}
        self.batches = []
        for g, surface in enumerate(surfaces):
            tris = mesh.triangles[mesh.labels == g]
            if len(tris):
                self.batches.append((batch_for_shader(sh, "TRIS", attrs, indices=tris.astype(np.int32)), surface))
        self._white = gpu.types.GPUTexture((1, 1), format="RGBA32F", data=gpu.types.Buffer("FLOAT", 4, [1.0] * 4))

    def draw(self, view_proj, mode):
        """Into the bound framebuffer, depth-tested."""
        sh = shaders.diffuse()
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(True)
        sh.bind()
        sh.uniform_float("view_proj", as_matrix(view_proj))
        for batch, surface in self.batches:
            shaders.set_surface(sh, surface, mode, self._white)
            batch.draw(sh)
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
