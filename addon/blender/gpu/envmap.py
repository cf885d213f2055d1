"""The environment-map baseline (what EEVEE's sphere probes do): the scene seen from one point,
the probe, in six cube faces, and each mirror pixel showing the face texel in its reflected
direction, as if everything were infinitely far. Exact only for objects far from the mirror;
the parallax it misses is what reflection morphing fixes."""

from __future__ import annotations

from functools import lru_cache

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import shaders, sources
from .draw_items import as_matrix

# Each face: forward, up (right = forward x up). The lookup below uses the same table.
FACES = (((1, 0, 0), (0, 0, 1)), ((-1, 0, 0), (0, 0, 1)), ((0, 1, 0), (0, 0, 1)),
         ((0, -1, 0), (0, 0, 1)), ((0, 0, 1), (0, 1, 0)), ((0, 0, -1), (0, 1, 0)))


def face_view_proj(centre, forward, up, near=0.01, far=1000.0) -> np.ndarray:
    f, u = np.asarray(forward, float), np.asarray(up, float)
    r = np.cross(f, u)
    c = np.asarray(centre, float)
    view = np.array([[*r, -r @ c], [*u, -u @ c], [*(-f), f @ c], [0, 0, 0, 1.0]])
    proj = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                     [0, 0, -1, 0.0]])
    return proj @ view


def render_faces(diffuse_pass, centre, size: int, mode: int, background) -> object:
    """The six faces as a 2D array texture (RGBA32F)."""
    faces = []
    offscreen = gpu.types.GPUOffScreen(size, size, format="RGBA32F")
    try:
        for forward, up in FACES:
            with offscreen.bind():
                fb = gpu.state.active_framebuffer_get()
                fb.clear(color=tuple(background), depth=1.0)
                diffuse_pass.draw(face_view_proj(centre, forward, up), mode)
                data = np.empty(size * size * 4, np.float32)
                fb.read_color(0, 0, size, size, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", data.size, data))
            faces.append(data)
    finally:
        offscreen.free()
    stacked = np.concatenate(faces)
    return gpu.types.GPUTexture((size, size), layers=6, format="RGBA32F",
                                data=gpu.types.Buffer("FLOAT", stacked.size, stacked))


@lru_cache(maxsize=None)
def mirror_shader():
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC3", "nor")
    info.push_constant("MAT4", "view_proj")
    info.push_constant("VEC3", "viewpoint")  # the eye
    info.push_constant("VEC3", "tint")
    info.push_constant("INT", "output_mode")  # shaders.SHADED: colours (filtered), POSITION: the nearest texel's
    info.sampler(0, "FLOAT_2D_ARRAY", "faces")
    iface = gpu.types.GPUStageInterfaceInfo("reflmorph_envmap_iface")
    iface.smooth("VEC3", "v_world")
    iface.smooth("VEC3", "v_normal")
    info.vertex_out(iface)
    info.fragment_out(0, "VEC4", "out_colour")
    sources.define(info, OUTPUT_POSITION=shaders.POSITION, MIRROR_DEPTH_BIAS=shaders.MIRROR_DEPTH_BIAS)
    info.vertex_source(sources.compose("envmap_vertex"))
    info.fragment_source(sources.compose("envmap_fragment"))
    return gpu.shader.create_from_info(info)


def mirror_batch(positions, normals):
    """A reflector's triangles (3 vertices each, unindexed) with their shading normals."""
    attrs = {"pos": np.asarray(positions, np.float32), "nor": np.asarray(normals, np.float32)}
    return batch_for_shader(mirror_shader(), "TRIS", attrs)


def composite(view_proj, eye, mirrors, faces, mode):
    """The mirrors, into the bound framebuffer, showing the environment map."""
    sh = mirror_shader()
    sh.bind()
    sh.uniform_float("view_proj", as_matrix(view_proj))
    sh.uniform_float("viewpoint", tuple(np.asarray(eye, float)))
    sh.uniform_int("output_mode", int(mode))
    sh.uniform_sampler("faces", faces)
    gpu.state.depth_test_set("LESS_EQUAL")
    gpu.state.depth_mask_set(True)  # the nearest mirror surface wins, not the last drawn
    for batch, tint in mirrors:
        sh.uniform_float("tint", tuple(tint[:3]))
        batch.draw(sh)
    gpu.state.depth_test_set("NONE")
    gpu.state.depth_mask_set(False)
