"""The add-on's shaders, declared through GPUShaderCreateInfo (the only way Blender 5 accepts,
and what the Vulkan and Metal backends need too), their GLSL composed from glsl/ (sources.py).

Reflected triangles come in three kinds:
- virtual: the vertex position is the virtual point, computed on the CPU (moving objects, CPU path);
- blend: the vertex shader blends the eye's 8 cell-corner projections, fetched by vertex index
  (static geometry, CPU path: the texture changes only when the eye changes cell);
- morphed: a compute pass (morph_compute) has morphed every vertex; the draw fetches them (GPU path).
Every reflection fragment is kept only where its first reflector is the visible one (the id
pass) and, past the first bounce, where the previous bounce shows its last reflector (a
portal), and it drops out where any vertex of its triangle is not seen in that layer (or every
one is only settled on the image's edge).
Reflectors drawn in a reflection are portals: they write their id, not a colour.
"""

from __future__ import annotations

from functools import lru_cache

import gpu

from ...core.gpu_layout import (BLEND_PARAMS, CORNER_PROJECTION, MESH_TRIANGLE, MESH_VERTEX, MORPH_PARAMS,
                                MORPHED_VERTEX, RAY_SEGMENT, SEED_CELL)
from ...core.settings import MAX_BOUNCES
from . import sources
from .textures import ROW_WIDTH

# Output modes of the colour shaders: shaded colour, or the world position of the surface point
# (for measuring against ray-traced ground truth).
SHADED, POSITION = 0, 1
LIGHT = (0.3, -0.4, 0.87, 0.35)  # towards the light, and the ambient share
# v_drop of a vertex: 0 where seen, DROP_SETTLED where settled on the edge of an image
# (projection.settle_at_eye), DROPPED where not seen. A fragment stays under DROP_BELOW: where
# every vertex of its triangle is seen or settled and not all are settled (within a thousandth
# of a seen corner's share), so a triangle across the edge of an image is drawn up to that edge.
DROPPED, DROP_SETTLED = 1.0e6, 0.25
DROP_BELOW = DROP_SETTLED * (1 - 1e-3)
# Mirrors are drawn this share of w in front of their own depth (over the viewport's mirror).
MIRROR_DEPTH_BIAS = 1.0e-5
# Samplers of every reflected-triangle shader; kind-specific ones start at FIRST_EXTRA_SAMPLER.
FIRST_EXTRA_SAMPLER = 3
LOCAL_SIZE = 64  # the compute morph's work group


def _colour(info):
    """The uniforms of shading.glsl (set_surface sets them)."""
    info.push_constant("VEC4", "colour")
    info.push_constant("VEC4", "light_dir")  # xyz: towards the light, w: ambient share
    info.push_constant("INT", "output_mode")
    info.push_constant("INT", "use_image")
    info.sampler(0, "FLOAT_2D", "image")
    info.fragment_out(0, "VEC4", "out_colour")


def set_surface(sh, surface, mode: int, white):
    sh.uniform_float("colour", tuple(surface.colour))
    sh.uniform_float("light_dir", LIGHT)
    sh.uniform_int("output_mode", int(mode))
    sh.uniform_int("use_image", int(surface.image is not None))
    sh.uniform_sampler("image", surface.image if surface.image is not None else white)


def _interface(name, extra=()):
    iface = gpu.types.GPUStageInterfaceInfo(name)
    iface.smooth("VEC3", "v_normal")
    iface.smooth("VEC2", "v_uv")
    iface.smooth("VEC3", "v_world")
    for kind, n in extra:
        getattr(iface, kind)("FLOAT", n)
    return iface


def _inputs(info, *names):
    """Vertex inputs by name, in this order: exactly what the vertex stage reads."""
    kinds = {"pos": "VEC3", "nor": "VEC3", "uv": "VEC2", "owner": "FLOAT", "world": "VEC3", "drop": "FLOAT",
             "corner": "FLOAT"}
    for slot, name in enumerate(names):
        info.vertex_in(slot, kinds[name], name)


@lru_cache(maxsize=None)
def diffuse() -> gpu.types.GPUShader:
    """Ordinary objects, simply shaded (the offscreen render's own scene pass)."""
    info = gpu.types.GPUShaderCreateInfo()
    _inputs(info, "pos", "nor", "uv")
    info.push_constant("MAT4", "view_proj")
    _colour(info)
    info.vertex_out(_interface("reflmorph_diffuse_iface"))
    sources.define(info, OUTPUT_POSITION=POSITION)
    info.vertex_source(sources.compose("diffuse_vertex"))
    info.fragment_source(sources.compose("shading", "diffuse_fragment"))
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def reflector_id() -> gpu.types.GPUShader:
    """Reflector meshes into the id buffer: which reflector each pixel shows."""
    info = gpu.types.GPUShaderCreateInfo()
    _inputs(info, "pos")
    info.push_constant("MAT4", "view_proj")
    info.push_constant("INT", "reflector")
    info.fragment_out(0, "VEC4", "out_id")
    info.vertex_source(sources.compose("reflector_id_vertex"))
    info.fragment_source(sources.compose("reflector_id_fragment"))
    return gpu.shader.create_from_info(info)


def reflected_info(kind: str, *inputs: str):
    """What every reflected-triangle shader has: the layer (its first reflector, its last one:
    the portal the previous bounce must show in ``portals``, and its bounce, 0 for the first),
    the surface's portal (its reflector id, -1 if it is no portal), shading, the id and portal
    textures, and the fragment stage."""
    info = gpu.types.GPUShaderCreateInfo()
    _inputs(info, *inputs)
    info.push_constant("MAT4", "view_proj")
    _colour(info)
    # After the vectors: Blender pads push constants by the order they come in (128 bytes at most).
    info.push_constant("INT", "layer_first")
    info.push_constant("INT", "layer_last")
    info.push_constant("INT", "layer_bounce")
    info.push_constant("INT", "surface_portal")
    info.fragment_out(1, "VEC4", "out_portal")
    info.sampler(1, "FLOAT_2D", "ids")
    info.sampler(2, "FLOAT_2D", "portals")
    info.vertex_out(_interface(f"reflmorph_{kind}_iface", [("no_perspective", "v_drop")]))
    sources.define(info, OUTPUT_POSITION=POSITION, DROPPED=DROPPED, DROP_SETTLED=DROP_SETTLED, DROP_BELOW=DROP_BELOW,
                   ROW_WIDTH=ROW_WIDTH)
    info.fragment_source(sources.compose("shading", "reflector_ids", "reflector_mask", "reflected_fragment"))
    return info


@lru_cache(maxsize=None)
def reflected_virtual() -> gpu.types.GPUShader:
    """Reflected triangles whose vertices are virtual points already."""
    info = reflected_info("virtual", "pos", "nor", "uv", "world", "drop")
    info.vertex_source(sources.compose("virtual_vertex"))
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def reflected_blend() -> gpu.types.GPUShader:
    """Static reflected triangles (CPU path): blended in the vertex shader from ``corners``
    (gpu_data.corner_projections) with the frame's BlendParams, and polished at the eye on the
    corners' ray ``maps`` (gpu_data.corner_maps); ``owner``: the reflector a vertex lies on."""
    info = reflected_info("blend", "pos", "nor", "uv", "owner")
    info.sampler(FIRST_EXTRA_SAMPLER, "FLOAT_2D", "corners")
    info.sampler(FIRST_EXTRA_SAMPLER + 1, "FLOAT_2D_ARRAY", "maps")
    info.typedef_source(BLEND_PARAMS.glsl())
    info.uniform_buf(0, BLEND_PARAMS.name, "blend")  # a uniform buffer: push constants stay under 128 bytes
    info.vertex_source(sources.compose("rows", "ray_map", "patch", "linear", "eye_derivative", "newton",
                                       "corner_blend", "polish", "reflected_vertex", "blend_vertex",
                                       records=(CORNER_PROJECTION, RAY_SEGMENT)))
    return gpu.shader.create_from_info(info)


def morph_source() -> str:
    """The compute morph's GLSL (the parity tests compile its functions too)."""
    return sources.compose("rows", "ray_map", "patch", "linear", "eye_derivative", "newton", "corner_blend", "polish",
                           "seeds", "morph_compute", records=(RAY_SEGMENT, SEED_CELL, MESH_VERTEX, MORPHED_VERTEX))


def morph_info(source: str, constants: dict | None = None):
    """The compute morph's create-info around ``source`` (morph_source(), or a test's)."""
    info = gpu.types.GPUShaderCreateInfo()
    info.local_group_size(LOCAL_SIZE)
    info.typedef_source(MORPH_PARAMS.glsl())
    info.uniform_buf(0, MORPH_PARAMS.name, "P")
    info.push_constant("MAT4", "model")
    info.sampler(0, "FLOAT_2D_ARRAY", "maps")
    info.sampler(1, "FLOAT_3D", "seeds")
    info.sampler(2, "FLOAT_2D", "vertices")
    info.image(0, "RGBA32F", "FLOAT_2D", "morphed", qualifiers={"WRITE"})
    sources.define(info, constants, ROW_WIDTH=ROW_WIDTH)
    info.compute_source(source)
    return info


@lru_cache(maxsize=None)
def morph_compute() -> gpu.types.GPUShader:
    """GPU path: every vertex of a mesh projected and blended for one layer (glsl/morph_compute.glsl)."""
    return gpu.shader.create_from_info(morph_info(morph_source()))


@lru_cache(maxsize=None)
def reflected_morphed() -> gpu.types.GPUShader:
    """GPU path: triangles of morphed vertices, non-indexed; ``corner`` is each vertex's place
    in its triangle (0, 1, 2)."""
    info = reflected_info("morphed", "corner")
    info.sampler(FIRST_EXTRA_SAMPLER, "FLOAT_2D", "triangles")
    info.sampler(FIRST_EXTRA_SAMPLER + 1, "FLOAT_2D", "morphed")
    info.vertex_source(sources.compose("rows", "straddle", "reflected_vertex", "morphed_vertex",
                                       records=(MESH_TRIANGLE, MORPHED_VERTEX)))
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def mirror() -> gpu.types.GPUShader:
    """Reflectors in the final image, showing the reflection passes through their portals."""
    info = gpu.types.GPUShaderCreateInfo()
    _inputs(info, "pos")
    info.push_constant("MAT4", "view_proj")
    info.push_constant("VEC3", "tint")  # the mirror's colour
    info.push_constant("INT", "passthrough")  # 1: values unchanged (positions), 0: tinted
    info.push_constant("INT", "levels")
    for level in range(MAX_BOUNCES):  # glsl/mirror_fragment.glsl follows as many
        info.sampler(2 * level, "FLOAT_2D", f"colour{level}")
        info.sampler(2 * level + 1, "FLOAT_2D", f"portal{level}")
    info.fragment_out(0, "VEC4", "out_colour")
    sources.define(info, MIRROR_DEPTH_BIAS=MIRROR_DEPTH_BIAS)
    info.vertex_source(sources.compose("mirror_vertex"))
    info.fragment_source(sources.compose("reflector_ids", "mirror_fragment"))
    return gpu.shader.create_from_info(info)
