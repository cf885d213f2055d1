"""The environment-map baseline (what EEVEE's sphere probes do): the scene seen from one point,
the probe, in six cube faces, and each mirror pixel showing the face texel in its reflected
direction, as if everything were infinitely far. Exact only for objects far from the mirror;
the parallax it misses is what reflection morphing fixes."""

from __future__ import annotations

from functools import lru_cache

import gpu
import numpy as np

from . import shaders
from .renderer import as_matrix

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
    info.push_constant("VEC4", "viewpoint")  # xyz: the eye; w = 1: colours (filtered), 0: positions (nearest texel)
    info.push_constant("VEC4", "tint")
    info.sampler(0, "FLOAT_2D_ARRAY", "faces")
    iface = gpu.types.GPUStageInterfaceInfo("reflmorph_envmap_iface")
    iface.smooth("VEC3", "v_world")
    iface.smooth("VEC3", "v_normal")
    info.vertex_out(iface)
    info.fragment_out(0, "VEC4", "out_colour")
    info.vertex_source("""
void main() {
  v_world = pos; v_normal = nor;
  gl_Position = view_proj * vec4(pos, 1.0);
  gl_Position.z -= 1.0e-5 * gl_Position.w;  /* over the mirror's own depth */
}""")
    info.fragment_source("""
void main() {
  vec3 r = reflect(normalize(v_world - viewpoint.xyz), normalize(v_normal));
  vec3 a = abs(r);
  int face; vec3 f, u;
  if (a.x >= a.y && a.x >= a.z) { face = r.x > 0.0 ? 0 : 1; f = vec3(sign(r.x), 0.0, 0.0); u = vec3(0.0, 0.0, 1.0); }
  else if (a.y >= a.z) { face = r.y > 0.0 ? 2 : 3; f = vec3(0.0, sign(r.y), 0.0); u = vec3(0.0, 0.0, 1.0); }
  else { face = r.z > 0.0 ? 4 : 5; f = vec3(0.0, 0.0, sign(r.z)); u = vec3(0.0, 1.0, 0.0); }
  vec3 right = cross(f, u);
  vec2 uv = (vec2(dot(r, right), dot(r, u)) / dot(r, f) + 1.0) * 0.5;
  int size = textureSize(faces, 0).x;
  vec4 c = viewpoint.w > 0.5 ? texture(faces, vec3(uv, float(face)))
                       : texelFetch(faces, ivec3(clamp(ivec2(uv * float(size)), ivec2(0), ivec2(size - 1)), face), 0);
  out_colour = tint.w > 0.0 ? vec4(c.rgb * tint.rgb, 1.0) : c;
}""")
    return gpu.shader.create_from_info(info)


def composite(view_proj, eye, mirrors, faces, mode):
    """The mirrors, into the bound framebuffer, showing the environment map."""
    sh = mirror_shader()
    sh.bind()
    sh.uniform_float("view_proj", as_matrix(view_proj))
    sh.uniform_float("viewpoint", (*np.asarray(eye, float), 1.0 if mode == shaders.SHADED else 0.0))
    sh.uniform_sampler("faces", faces)
    gpu.state.depth_test_set("LESS_EQUAL")
    gpu.state.depth_mask_set(True)  # the nearest mirror surface wins, not the last drawn
    for batch, tint in mirrors:
        sh.uniform_float("tint", (*tint[:3], 1.0) if mode == shaders.SHADED else (0.0, 0.0, 0.0, 0.0))
        batch.draw(sh)
    gpu.state.depth_test_set("NONE")
    gpu.state.depth_mask_set(False)
