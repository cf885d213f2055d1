"""The add-on's shaders, declared through GPUShaderCreateInfo (the only way Blender 5 accepts,
and what the Vulkan and Metal backends need too).

Reflected triangles come in three kinds:
- VIRTUAL: the vertex position is the virtual point, computed on the CPU;
- BLEND: the vertex shader blends the eye's 8 cell-corner projections, fetched from a texture
  by vertex index (static geometry: the texture changes only when the eye changes cell);
- GPU (gpu_morph.py): a compute pass has morphed every vertex; the draw fetches them.
Every reflection fragment is kept only where its first reflector is the visible one (the id
pass) and, past the first bounce, where the previous bounce shows its last reflector (a
portal), and it drops out where any vertex of its triangle is not seen in that layer.
Reflectors drawn in a reflection are portals: they write their id, not a colour.
"""

from __future__ import annotations

from functools import lru_cache

import gpu

# Output modes of the colour shaders: shaded colour, or the world position of the surface point
# (for measuring against ray-traced ground truth).
SHADED, POSITION = 0, 1
# Corner data texture: this many texels per row; 4 texels per (vertex, corner).
CORNER_TEXTURE_WIDTH = 4096
TEXELS_PER_CORNER = 4

_SHADING = """
vec4 shade(vec3 normal, vec2 uv, vec3 world)
{
  if (output_mode == 1) {
    return vec4(world, 1.0);
  }
  vec4 base = colour;
  if (use_image != 0) {
    base *= texture(image, uv);
  }
  vec3 n = normalize(normal);
  float lambert = abs(dot(n, light_dir.xyz));
  return vec4(base.rgb * (light_dir.w + (1.0 - light_dir.w) * lambert), 1.0);
}
"""


def _common_colour(info):
    info.push_constant("VEC4", "colour")
    info.push_constant("VEC4", "light_dir")  # xyz: towards the light, w: ambient share
    info.push_constant("INT", "output_mode")
    info.push_constant("INT", "use_image")
    info.sampler(0, "FLOAT_2D", "image")
    info.fragment_out(0, "VEC4", "out_colour")


def _surface_inputs(info):
    """A surface's vertex attributes, for the shaders that read all three. A shader declares only
    the inputs it reads: Blender versions differ in what they report for an unused one (5.3 lists
    it, 4.5 drops it, 4.2 lists others twice), and a batch must fill every attribute reported."""
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC3", "nor")
    info.vertex_in(2, "VEC2", "uv")


def _interface(name, extra=()):
    iface = gpu.types.GPUStageInterfaceInfo(name)
    iface.smooth("VEC3", "v_normal")
    iface.smooth("VEC2", "v_uv")
    iface.smooth("VEC3", "v_world")
    for kind, n in extra:
        getattr(iface, kind)("FLOAT", n)
    return iface


@lru_cache(maxsize=None)
def diffuse() -> gpu.types.GPUShader:
    """Ordinary objects, simply shaded (the offscreen render's own scene pass)."""
    info = gpu.types.GPUShaderCreateInfo()
    _surface_inputs(info)
    info.push_constant("MAT4", "view_proj")
    _common_colour(info)
    info.vertex_out(_interface("reflmorph_diffuse_iface"))
    info.vertex_source("void main() { v_normal = nor; v_uv = uv; v_world = pos; gl_Position = view_proj * vec4(pos, 1.0); }")
    info.fragment_source(_SHADING + "void main() { out_colour = shade(v_normal, v_uv, v_world); }")
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def reflector_id() -> gpu.types.GPUShader:
    """Reflector meshes into the id buffer: which reflector each pixel shows (0 = none)."""
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC3", "pos")
    info.push_constant("MAT4", "view_proj")
    info.push_constant("FLOAT", "reflector")
    info.fragment_out(0, "VEC4", "out_id")
    info.vertex_source("void main() { gl_Position = view_proj * vec4(pos, 1.0); }")
    info.fragment_source("void main() { out_id = vec4(reflector + 1.0, 0.0, 0.0, 1.0); }")
    return gpu.shader.create_from_info(info)


_MASK = """
void keep_on_reflector()
{
  if (v_drop > 0.5) {
    discard;
  }
  ivec2 at = ivec2(gl_FragCoord.xy);
  if (abs(texelFetch(ids, at, 0).r - 1.0 - layer_info.x) > 0.25) {
    discard;  /* another reflector (or none) is in front here */
  }
  if (layer_info.w >= 0.0 && abs(texelFetch(portals, at, 0).r - 1.0 - layer_info.y) > 0.25) {
    discard;  /* the previous bounce does not show this layer's last reflector here */
  }
}

void main()
{
  keep_on_reflector();
  if (layer_info.z >= 0.0) {
    out_colour = vec4(0.0);
    out_portal = vec4(layer_info.z + 1.0, 0.0, 0.0, 1.0);
  }
  else {
    out_colour = shade(v_normal, v_uv, v_world);
    out_portal = vec4(0.0);
  }
}
"""

# Samplers of every reflected-triangle shader; kind-specific ones start at FIRST_EXTRA_SAMPLER.
FIRST_EXTRA_SAMPLER = 3


def reflected_info(kind: str):
    """layer_info: x = the layer's first reflector, y = its last one (the portal the previous
    bounce must show in ``portals``), z = this surface's reflector id if it is a portal (else
    -1), w = 1 past the first bounce (-1 on it). Vertex inputs are each shader's own."""
    info = gpu.types.GPUShaderCreateInfo()
    info.push_constant("MAT4", "view_proj")
    info.push_constant("VEC4", "layer_info")
    _common_colour(info)
    info.fragment_out(1, "VEC4", "out_portal")
    info.sampler(1, "FLOAT_2D", "ids")
    info.sampler(2, "FLOAT_2D", "portals")
    info.vertex_out(_interface(f"reflmorph_{kind}_iface", [("no_perspective", "v_drop")]))
    info.fragment_source(_SHADING + _MASK)
    return info


@lru_cache(maxsize=None)
def reflected_virtual() -> gpu.types.GPUShader:
    """Reflected triangles whose vertices are virtual points already (``world``: the original
    surface point; ``drop``: 1 where the vertex is not seen in this layer)."""
    info = reflected_info("virtual")
    _surface_inputs(info)
    info.vertex_in(3, "VEC3", "world")
    info.vertex_in(4, "FLOAT", "drop")
    info.vertex_source("""
void main() {
  v_normal = nor; v_uv = uv; v_world = world; v_drop = drop * 1.0e6;
  gl_Position = view_proj * vec4(pos, 1.0);
}""")
    return gpu.shader.create_from_info(info)


# morph.combine for one point and layer in GLSL, corner by corner, heaviest first: each corner's
# answer (weight, reflection point, its eye step, the path after it and that path's step) joins
# the image it shows (morph.agreeing: the first corner's, or the first that disagrees with it);
# blended() gives the heavier image's reflection point and path, false under min_share of the weight.
BLEND_CORNERS = """
struct Image { bool led; vec3 lead; float w; vec3 A, step; float after, after_step; };

Image no_image()
{
  Image im;
  im.led = false;
  im.lead = vec3(0.0);
  im.w = 0.0;
  im.A = vec3(0.0);
  im.step = vec3(0.0);
  im.after = 0.0;
  im.after_step = 0.0;
  return im;
}

/* Whether the corner's direction belongs to this image (the first corner offered leads it). */
bool shows(inout Image im, vec3 dir, float tolerance)
{
  if (!im.led) {
    im.led = true;
    im.lead = dir;
  }
  return distance(dir, im.lead) <= tolerance;
}

void add_corner(inout Image first, inout Image second, float w, vec3 A, vec3 step, float after, float after_step,
                vec3 eye, float tolerance)
{
  vec3 dir = normalize(A + step - eye);
  bool in_first = shows(first, dir, tolerance);
  if (!in_first && !shows(second, dir, tolerance)) {
    return;  /* a third image */
  }
  Image im = in_first ? first : second;
  im.w += w;
  im.A += w * A;
  im.step += w * step;
  im.after += w * after;
  im.after_step += w * after_step;
  if (in_first) {
    first = im;
  }
  else {
    second = im;
  }
}

bool blended(Image first, Image second, float total, float min_share, out vec3 A, out float after)
{
  Image im = second.w > first.w ? second : first;
  A = vec3(0.0);
  after = 0.0;
  if (im.w < min_share * total || im.w <= 0.0) {
    return false;
  }
  /* half steps where every corner counts (see morph.py) */
  float half_step = im.w >= total * 0.999999 ? 0.5 : 1.0;
  A = (im.A + half_step * im.step) / im.w;
  after = (im.after + half_step * im.after_step) / im.w;
  return true;
}
"""


@lru_cache(maxsize=None)
def reflected_blend() -> gpu.types.GPUShader:
    """Static reflected triangles: ``pos`` is the world position; the virtual point is blended
    from the 8 corner projections in ``corners`` exactly as morph.combine does on the CPU."""
    info = reflected_info("blend")
    _surface_inputs(info)
    info.sampler(FIRST_EXTRA_SAMPLER, "FLOAT_2D", "corners")
    # Per frame: corner_eye xyz = each corner's location, w = its weight; eye w = the least
    # weight share that shows a vertex, agree x = the angle under which corners show the same
    # image (morph.agreeing), order = the corners heaviest first. A uniform buffer: push
    # constants stay under 128 bytes.
    info.typedef_source("struct BlendParams { vec4 corner_eye[8]; vec4 eye; vec4 agree; vec4 order[2]; };")
    info.uniform_buf(0, "BlendParams", "blend")
    info.define("WIDTH", str(CORNER_TEXTURE_WIDTH))
    info.define("PER_CORNER", str(TEXELS_PER_CORNER))
    info.vertex_source(BLEND_CORNERS + """
vec4 fetch(int texel) { return texelFetch(corners, ivec2(texel % WIDTH, texel / WIDTH), 0); }

void main() {
  v_normal = nor; v_uv = uv; v_world = pos;
  Image first = no_image(), second = no_image();
  for (int k = 0; k < 8; k++) {
    int c = int(blend.order[k / 4][k % 4]);
    float w = blend.corner_eye[c].w;
    int base = (gl_VertexID * 8 + c) * PER_CORNER;
    vec4 t0 = fetch(base);
    if (w <= 1e-12 || t0.w < 0.0) {
      continue;  /* path after = -1: not seen from this corner; weights as cache._corners */
    }
    vec4 t1 = fetch(base + 1), t2 = fetch(base + 2), t3 = fetch(base + 3);
    /* J[i][k] = dA_i / deye_k, stored row by row after the path gradient. */
    mat3 J = mat3(vec3(t1.w, t2.z, t3.y), vec3(t2.x, t2.w, t3.z), vec3(t2.y, t3.x, t3.w));
    vec3 off = blend.eye.xyz - blend.corner_eye[c].xyz;
    add_corner(first, second, w, t0.xyz, J * off, t0.w, dot(t1.xyz, off), blend.eye.xyz, blend.agree.x);
  }
  vec3 A;
  float after;
  if (!blended(first, second, 1.0, blend.eye.w, A, after)) {
    v_drop = 1.0e6;
    gl_Position = vec4(0.0, 0.0, 2.0, 1.0);  /* clipped: the fragment test drops the rest */
    return;
  }
  vec3 to = A - blend.eye.xyz;
  float dist = length(to);
  vec3 virtual_point = blend.eye.xyz + to * ((dist + after) / dist);
  v_drop = 0.0;
  gl_Position = view_proj * vec4(virtual_point, 1.0);
}""")
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def mirror() -> gpu.types.GPUShader:
    """Reflectors in the final image: each pixel shows what the reflection passes drew there,
    following portals from bounce to bounce (black past the last: rays that bounce more)."""
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC3", "pos")
    info.push_constant("MAT4", "view_proj")
    info.push_constant("VEC4", "tint")  # the mirror's colour; w = 0 passes values through unchanged
    info.push_constant("INT", "levels")
    for level in range(4):
        info.sampler(2 * level, "FLOAT_2D", f"colour{level}")
        info.sampler(2 * level + 1, "FLOAT_2D", f"portal{level}")
    info.fragment_out(0, "VEC4", "out_colour")
    info.vertex_source("""
void main() {
  gl_Position = view_proj * vec4(pos, 1.0);
  gl_Position.z -= 1.0e-5 * gl_Position.w;  /* over the mirror's own depth in the viewport */
}""")
    info.fragment_source("""
void main() {
  ivec2 at = ivec2(gl_FragCoord.xy);
  vec4 r = texelFetch(colour0, at, 0);
  if (levels > 1 && texelFetch(portal0, at, 0).r > 0.5) {
    r = texelFetch(colour1, at, 0);
    if (levels > 2 && texelFetch(portal1, at, 0).r > 0.5) {
      r = texelFetch(colour2, at, 0);
      if (levels > 3 && texelFetch(portal2, at, 0).r > 0.5) {
        r = texelFetch(colour3, at, 0);
      }
    }
  }
  out_colour = tint.w > 0.0 ? vec4(r.rgb * tint.rgb, 1.0) : r;
}""")
    return gpu.shader.create_from_info(info)
