"""Morphing on the GPU: every reflected vertex, static or moving, projected in a compute shader
each frame (GLSL port of projection.newton + morph.combine), then drawn by triangle.

Per frame the CPU only fills a uniform buffer (the eye, the cell's corner weights) and the
object matrices; textures change when the eye enters another cell (the 8 corners' ray maps and
seed grids) or when a mesh deforms (its vertices). Rigid motion is the model matrix.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gpu
import numpy as np

from ...core import morph, projection
from ...core.gpu_data import SEED_GRID, fine_box
from ...core.reflected import STRADDLE_PIXELS
from . import shaders
from .renderer import DrawItem, as_matrix

WIDTH = shaders.CORNER_TEXTURE_WIDTH
LOCAL_SIZE = 64
# What the morph writes per vertex and layer: (virtual point, seen), (the heaviest corner's
# ray-map pixel of the blended reflection point, uv), (world position), (world normal).
OUTPUTS = ("morphed", "pixels", "worlds", "normals")
_PARAM_FLOATS = 72 + 8 * 16

_PARAMS = """
struct MorphParams {
  vec4 corner_eye[8];  /* xyz: corner location, w: trilinear weight */
  vec4 has_layer[2];   /* 1 where the corner has this layer */
  vec4 eye;            /* xyz, w: least weight share that shows a point */
  vec4 box_lo;         /* xyz: scene box, w: seed grid cells per axis */
  vec4 box_hi;         /* xyz, w: ray map size */
  vec4 info;           /* x: bounces of the layer, y: unused, z: vertex count, w: last reflector */
  vec4 fine_lo;        /* xyz: the fine seed grid's box (around the reflectors), w: no distance */
  vec4 fine_hi;
  vec4 order[2];       /* the corners, heaviest first */
  vec4 camera[32];     /* per corner: (forward, x0), (right, x1), (up, y0), (origin, y1) of its ray map */
};
"""

_NEWTON = """
struct Patch { vec3 S, Su, Sv, R, Ru, Rv; float before, len; bool ok; };

Patch patch_at(sampler2DArray tex, int c, vec2 p)
{
  int W = int(P.box_hi.w);
  vec2 q = clamp(floor(p), vec2(0.0), vec2(float(W - 2)));
  vec2 f = p - q;
  ivec2 i = ivec2(q);
  /* texel (row i, column j) lives at x = j, y = i */
  vec4 s00 = texelFetch(tex, ivec3(i.y, i.x, 2 * c), 0), s10 = texelFetch(tex, ivec3(i.y, i.x + 1, 2 * c), 0);
  vec4 s01 = texelFetch(tex, ivec3(i.y + 1, i.x, 2 * c), 0), s11 = texelFetch(tex, ivec3(i.y + 1, i.x + 1, 2 * c), 0);
  vec4 r00 = texelFetch(tex, ivec3(i.y, i.x, 2 * c + 1), 0), r10 = texelFetch(tex, ivec3(i.y, i.x + 1, 2 * c + 1), 0);
  vec4 r01 = texelFetch(tex, ivec3(i.y + 1, i.x, 2 * c + 1), 0), r11 = texelFetch(tex, ivec3(i.y + 1, i.x + 1, 2 * c + 1), 0);
  Patch pt;
  vec4 sd = s11 - s10 - s01 + s00, rd = r11 - r10 - r01 + r00;
  vec4 S = s00 + (s10 - s00) * f.x + (s01 - s00) * f.y + sd * f.x * f.y;
  vec4 R = r00 + (r10 - r00) * f.x + (r01 - r00) * f.y + rd * f.x * f.y;
  pt.S = S.xyz; pt.before = S.w;
  pt.R = R.xyz;
  /* R.w holds the segment length, as -1 - length where the cell starting at the texel is not valid */
  vec4 l = vec4(r00.w, r10.w, r01.w, r11.w);
  l = max(l, -1.0 - l);
  pt.len = l.x + (l.y - l.x) * f.x + (l.z - l.x) * f.y + (l.w - l.y - l.z + l.x) * f.x * f.y;
  pt.Su = (s10 - s00).xyz + sd.xyz * f.y; pt.Sv = (s01 - s00).xyz + sd.xyz * f.x;
  pt.Ru = (r10 - r00).xyz + rd.xyz * f.y; pt.Rv = (r01 - r00).xyz + rd.xyz * f.x;
  pt.ok = r00.w >= 0.0 && all(greaterThanEqual(f, vec2(-1e-4))) && all(lessThanEqual(f, vec2(1.0 + 1e-4)));
  return pt;
}

vec3 solve3(vec3 a, vec3 b, vec3 c, vec3 y)
{
  vec3 bc = cross(b, c);
  float det = dot(a, bc);
  return vec3(dot(y, bc), dot(a, cross(y, c)), dot(a, cross(b, y))) / det;
}

/* Where corner c's seed grids say to start for point x (status < 0.25: nowhere): the fine grid
   around the reflectors when x is inside it, else the one over the scene box. */
vec3 seed_for(int c, vec3 x)
{
  int G = int(P.box_lo.w);
  bool fine = all(greaterThanEqual(x, P.fine_lo.xyz)) && all(lessThan(x, P.fine_hi.xyz));
  vec3 lo = fine ? P.fine_lo.xyz : P.box_lo.xyz, hi = fine ? P.fine_hi.xyz : P.box_hi.xyz;
  vec3 rel = (x - lo) / (hi - lo) * float(G);
  ivec3 cell = clamp(ivec3(floor(rel)), ivec3(0), ivec3(G - 1));
  vec3 centre = lo + (vec3(cell) + 0.5) / float(G) * (hi - lo);
  ivec3 at = ivec3(3 * cell.x, cell.y, cell.z + G * (fine ? 8 + c : c));
  vec4 s = texelFetch(seeds, at, 0);
  if (s.z > 0.75) {
    vec3 gi = texelFetch(seeds, at + ivec3(1, 0, 0), 0).xyz, gj = texelFetch(seeds, at + ivec3(2, 0, 0), 0).xyz;
    vec2 step = clamp(vec2(dot(gi, x - centre), dot(gj, x - centre)), vec2(-16.0), vec2(16.0));
    s.xy += step;
  }
  return s.xyz;
}

/* Continuous ray-map coordinates of a point in corner c's pinhole map (raymap.project). */
vec2 map_coords(int c, vec3 a)
{
  vec4 f = P.camera[4 * c], r = P.camera[4 * c + 1], u = P.camera[4 * c + 2], o = P.camera[4 * c + 3];
  vec3 d = a - o.xyz;
  float z = max(dot(d, f.xyz), 1e-12);
  float W = P.box_hi.w;
  return vec2((dot(d, u.xyz) / z - u.w) / ((o.w - u.w) / W) - 0.5, (dot(d, r.xyz) / z - f.w) / ((r.w - f.w) / W) - 0.5);
}

/* The angle between neighbouring rays of corner c's map (RayMapCamera.pixel_angle). */
float pixel_angle(int c)
{
  return max(P.camera[4 * c + 1].w - P.camera[4 * c].w, P.camera[4 * c + 3].w - P.camera[4 * c + 2].w) / P.box_hi.w;
}

struct Corner { bool ok; vec3 A; float after; vec2 pixel; mat3 J; vec3 grad; };

Corner newton(int c, vec3 x, vec2 uv, float owner);

/* As LocationProjector.project with guesses: start from the previous corner's answer moved into
   this corner's map, else from the seed grid, else (first bounce) from the point's own place in
   the map. */
Corner project_at(int c, vec3 x, bool have_previous, vec3 previous, float owner)
{
  vec2 starts[3];
  int n = 0;
  if (have_previous) {
    starts[n++] = map_coords(c, previous);
  }
  vec3 s = seed_for(c, x);
  if (s.z > 0.25) {
    starts[n++] = s.xy;
  }
  if (P.info.x < 1.5) {
    starts[n++] = map_coords(c, x);
  }
  Corner k;
  for (int i = 0; i < n; i++) {
    k = newton(c, x, starts[i], owner);
    if (k.ok) {
      break;
    }
  }
  return k;
}

Corner newton(int c, vec3 x, vec2 uv, float owner)
{
  Corner out_c;
  out_c.ok = false;
  Patch pt = patch_at(maps, c, uv);
  float t = dot(x - pt.S, pt.R) / dot(pt.R, pt.R);
  for (int it = 0; it < ITERATIONS; it++) {
    pt = patch_at(maps, c, uv);
    vec3 d = solve3(pt.Su + t * pt.Ru, pt.Sv + t * pt.Rv, pt.R, x - pt.S - t * pt.R);
    float big = max(abs(d.x), abs(d.y));
    float scale = min(1.0, TRUST / big);
    if (isnan(scale) || isinf(scale) || isnan(d.z)) {
      break;
    }
    uv += d.xy * scale;
    t += d.z * scale;
    if (big <= CONVERGED) {
      break;
    }
  }
  pt = patch_at(maps, c, uv);
  vec3 F = x - pt.S - t * pt.R;
  vec3 Ju = pt.Su + t * pt.Ru, Jv = pt.Sv + t * pt.Rv;
  float footprint = sqrt(min(dot(Ju, Ju), dot(Jv, Jv)));
  float along = t * length(pt.R);
  int W = int(P.box_hi.w);
  bool inside = all(greaterThanEqual(uv, vec2(0.0))) && all(lessThanEqual(uv, vec2(float(W - 1))));
  out_c.ok = pt.ok && inside && length(F) <= RESIDUAL * footprint && along >= -footprint && along <= pt.len + footprint
             /* a point of the layer's last reflector is not its own image (projection.TRIVIAL_SHARE) */
             && !(abs(owner - P.info.w) < 0.25 && along < P.fine_lo.w);
  if (!out_c.ok) {
    return out_c;
  }
  vec3 E = P.corner_eye[c].xyz;
  Patch p1 = P.info.x > 1.5 ? patch_at(first_maps, c, uv) : pt;
  out_c.A = p1.S;
  /* d A / d eye and d (path after A) / d eye, as projection._eye_derivatives (up to 2 bounces) */
  vec3 to = p1.S - E;
  float dist = length(to);
  vec3 dir = to / dist;
  vec3 rp = normalize(p1.R);
  vec3 n1 = normalize(rp - dir);
  for (int k = 0; k < 3; k++) {
    vec3 dd = -dir * dir[k];
    dd[k] += 1.0;
    dd = -dd / dist;
    vec3 dR = dd - 2.0 * n1 * dot(n1, dd);
    vec3 dS = vec3(0.0);
    if (P.info.x > 1.5) {
      vec3 r = normalize(pt.R);
      vec3 m = r - rp;
      float ml = length(m);
      vec3 n = m / ml;
      vec3 q = length(pt.S - p1.S) * dR;
      dS = q - rp * (dot(n, q) / dot(n, rp));
      float a = dot(pt.Su, pt.Su), b = dot(pt.Su, pt.Sv), cc = dot(pt.Sv, pt.Sv);
      float det = a * cc - b * b;
      float gu = dot(pt.Su, dS), gv = dot(pt.Sv, dS);
      float du = (cc * gu - b * gv) / det, dv = (a * gv - b * gu) / det;
      vec3 dmu = (pt.Ru - r * dot(r, pt.Ru)) / length(pt.R) - (p1.Ru - rp * dot(rp, p1.Ru)) / length(p1.R);
      vec3 dmv = (pt.Rv - r * dot(r, pt.Rv)) / length(pt.R) - (p1.Rv - rp * dot(rp, p1.Rv)) / length(p1.R);
      vec3 dN = ((dmu - n * dot(n, dmu)) * du + (dmv - n * dot(n, dmv)) * dv) / ml;
      dR = (dR - 2.0 * n * dot(n, dR)) - 2.0 * (n * dot(rp, dN) + dot(rp, n) * dN);
    }
    vec3 z = solve3(Ju, Jv, pt.R, -(dS + t * dR));
    out_c.J[k] = p1.Su * z.x + p1.Sv * z.y;  /* column k: d A / d eye_k */
  }
  if (P.info.x > 2.5) {
    out_c.J = mat3(0.0);  /* not modelled past two bounces on the GPU */
  }
  out_c.grad = -(transpose(out_c.J) * dir);
  out_c.after = pt.before + along - length(out_c.A - E);
  out_c.pixel = uv;
  return out_c;
}
"""

_COMPUTE = """
void main()
{
  int v = int(gl_GlobalInvocationID.x);
  if (v >= int(P.info.z)) {
    return;
  }
  ivec2 at = ivec2(v % WIDTH, v / WIDTH);
  vec4 a0 = texelFetch(attr0, at, 0), a1 = texelFetch(attr1, at, 0);
  float owner = texelFetch(attr2, at, 0).x;
  vec3 x = (model * vec4(a0.xyz, 1.0)).xyz;
  float total = 0.0;
  Image first = no_image(), second = no_image();
  bool have_previous = false;
  vec3 previous = vec3(0.0);
  float tolerance = AGREE * pixel_angle(int(P.order[0].x));
  for (int k = 0; k < 8; k++) {
    int c = int(P.order[k / 4][k % 4]);
    float w = P.corner_eye[c].w;
    total += w;
    if (w <= 1e-12 || P.has_layer[c / 4][c % 4] < 0.5) {  /* as cache._corners */
      continue;
    }
    Corner q = project_at(c, x, have_previous, previous, owner);
    if (!q.ok) {
      continue;
    }
    have_previous = true;
    previous = q.A;
    vec3 off = P.eye.xyz - P.corner_eye[c].xyz;
    add_corner(first, second, w, q.A, q.J * off, q.after, dot(q.grad, off), P.eye.xyz, tolerance);
  }
  vec3 A;
  float after;
  vec4 result = vec4(0.0);
  vec2 pixel = vec2(-1.0e9);
  if (blended(first, second, total, P.eye.w, A, after)) {
    vec3 to = A - P.eye.xyz;
    float dist = length(to);
    result = vec4(P.eye.xyz + to * ((dist + after) / dist), 1.0);
    pixel = map_coords(int(P.order[0].x), A);
  }
  imageStore(morphed, at, result);
  imageStore(pixels, at, vec4(pixel, a0.w, a1.w));  /* with the UV, for the draw */
  imageStore(worlds, at, vec4(x, 0.0));
  imageStore(normals, at, vec4(mat3(model) * a1.xyz, 0.0));  /* uniform scale assumed for lighting */
}
"""


@lru_cache(maxsize=None)
def morph_shader():
    info = gpu.types.GPUShaderCreateInfo()
    info.local_group_size(LOCAL_SIZE)
    info.typedef_source(_PARAMS)
    info.uniform_buf(0, "MorphParams", "P")
    info.push_constant("MAT4", "model")
    info.sampler(0, "FLOAT_2D_ARRAY", "maps")
    info.sampler(1, "FLOAT_2D_ARRAY", "first_maps")
    info.sampler(2, "FLOAT_3D", "seeds")
    info.sampler(3, "FLOAT_2D", "attr0")
    info.sampler(4, "FLOAT_2D", "attr1")
    info.sampler(5, "FLOAT_2D", "attr2")
    for slot, name in enumerate(OUTPUTS):
        info.image(slot, "RGBA32F", "FLOAT_2D", name, qualifiers={"WRITE"})
    for name, value in (("WIDTH", WIDTH), ("ITERATIONS", projection.ITERATIONS), ("TRUST", float(projection.TRUST_PIXELS)),
                        ("CONVERGED", projection.CONVERGED_PIXELS), ("RESIDUAL", projection.RESIDUAL_PIXELS)):
        info.define(name, str(value))
    info.define("AGREE", str(morph.AGREE_PIXELS))
    info.compute_source(_NEWTON + shaders.BLEND_CORNERS + _COMPUTE)
    return gpu.shader.create_from_info(info)


@lru_cache(maxsize=None)
def draw_shader():
    """Triangles of morphed vertices: vertex k of triangle t reads its vertex through the
    triangle texture, so a triangle is kept or dropped whole (unseen or torn vertices)."""
    info = shaders.reflected_info("gpu")
    info.vertex_in(0, "FLOAT", "slot")  # its only input, unused: a non-indexed draw needs one attribute
    info.sampler(shaders.FIRST_EXTRA_SAMPLER, "FLOAT_2D", "triangles")
    for slot, name in enumerate(OUTPUTS):
        info.sampler(shaders.FIRST_EXTRA_SAMPLER + 1 + slot, "FLOAT_2D", name)
    info.define("WIDTH", str(WIDTH))
    info.define("STRADDLE", str(float(STRADDLE_PIXELS)))
    info.vertex_source("""
vec4 at(sampler2D t, int i) { return texelFetch(t, ivec2(i % WIDTH, i / WIDTH), 0); }

void main() {
  int tri = gl_VertexID / 3, k = gl_VertexID % 3;
  vec4 ids = at(triangles, tri);
  ivec3 v = ivec3(ids.xyz);
  vec4 m0 = at(morphed, v.x), m1 = at(morphed, v.y), m2 = at(morphed, v.z);
  vec2 p0 = at(pixels, v.x).xy, p1 = at(pixels, v.y).xy, p2 = at(pixels, v.z).xy;
  bool known = min(min(p0.x, p1.x), p2.x) > -1.0e8;
  vec2 d01 = abs(p0 - p1), d12 = abs(p1 - p2), d20 = abs(p2 - p0);  /* as reflected.straddling */
  float span = max(max(max(d01.x, d01.y), max(d12.x, d12.y)), max(d20.x, d20.y));
  if (min(min(m0.w, m1.w), m2.w) < 0.5 || (known && span > STRADDLE) || slot > 1.0e30) {
    v_drop = 1.0e6;
    gl_Position = vec4(2.0, 2.0, 2.0, 1.0);
    return;
  }
  int me = k == 0 ? v.x : (k == 1 ? v.y : v.z);
  vec4 m = k == 0 ? m0 : (k == 1 ? m1 : m2);
  v_world = at(worlds, me).xyz;
  v_normal = at(normals, me).xyz;
  v_uv = at(pixels, me).zw;
  v_drop = 0.0;
  gl_Position = view_proj * vec4(m.xyz, 1.0);
}""")
    return gpu.shader.create_from_info(info)


def texture_2d(rows_of_4: np.ndarray):
    """(n, 4) float32 rows as a WIDTH-wide RGBA32F texture (row-major)."""
    n = max(len(rows_of_4), 1)
    height = -(-n // WIDTH)
    data = np.zeros((height * WIDTH, 4), np.float32)
    data[: len(rows_of_4)] = rows_of_4
    return gpu.types.GPUTexture((WIDTH, height), format="RGBA32F", data=gpu.types.Buffer("FLOAT", data.size, data.ravel()))


def _array_texture(layers: np.ndarray):
    """(L, H, W, 4) float32 as an RGBA32F 2D array texture."""
    L, H, W, _ = layers.shape
    return gpu.types.GPUTexture((W, H), layers=L, format="RGBA32F",
                                data=gpu.types.Buffer("FLOAT", layers.size, np.ascontiguousarray(layers, np.float32).ravel()))


class GpuCell:
    """The textures of one cell's 8 corners, per layer."""

    def __init__(self, cache, cell):
        self.cell = cell.cell
        corners = cell.corners.tolist()
        self.fine = fine_box(cache.reflector_box, cache.box)
        per_location = {i: {g.layer: g for g in cache.location(i).gpu_layers(self.fine)} for i in dict.fromkeys(corners)}
        self.layers = sorted({l for d in per_location.values() for l in d}, key=lambda l: (len(l), l))
        w = cache.settings.ray_map
        empty_maps = np.zeros((2, w, w, 4), np.float32)
        empty_maps[1, ..., 3] = -1.0  # no valid cell
        empty_seeds = np.zeros((2,) + (SEED_GRID,) * 3 + (3, 4), np.float32)
        self.textures = {}
        self.has_layer = {}
        self.cameras = {}
        for layer in self.layers:
            first = (layer[0],)
            maps, firsts, seeds, has = [], [], [], []
            for i in corners:
                g = per_location[i].get(layer)
                f = per_location[i].get(first)
                maps.append(g.maps if g is not None else empty_maps)
                firsts.append(f.maps if f is not None else empty_maps)
                seeds.append(g.seeds if g is not None else empty_seeds)
                has.append(1.0 if g is not None else 0.0)
            maps_tex = _array_texture(np.concatenate(maps))
            first_tex = maps_tex if len(layer) == 1 else _array_texture(np.concatenate(firsts))
            # Seeds of all corners stacked along z (coarse grids, then fine ones); each cell's 3
            # texels side by side along x.
            s = np.stack(seeds, axis=1)  # (2, 8, G, G, G, 3, 4) as [grid, corner, z, y, x, k]
            s = s.reshape(16 * SEED_GRID, SEED_GRID, SEED_GRID * 3, 4)
            seed_tex = gpu.types.GPUTexture((SEED_GRID * 3, SEED_GRID, 16 * SEED_GRID), format="RGBA32F",
                                            data=gpu.types.Buffer("FLOAT", s.size, np.ascontiguousarray(s).ravel()))
            self.textures[layer] = (maps_tex, first_tex, seed_tex)
            self.has_layer[layer] = has
            self.cameras[layer] = np.stack([_camera_rows(cache.location(i).rays.cameras[layer[0]]) for i in corners])


def _camera_rows(cam) -> np.ndarray:
    x0, x1, y0, y1 = cam.window
    return np.array([[*cam.forward, x0], [*cam.right, x1], [*cam.up, y0], [*cam.origin, y1]], np.float32)


@dataclass
class GpuMesh:
    """One object's reflected geometry on the GPU (object space)."""

    count: int
    triangles: object  # texture: vertex indices per triangle
    attr0: object  # texture: position xyz, u
    attr1: object  # texture: normal xyz, v
    attr2: object  # texture: the reflector the vertex lies on (-1: none)
    batch: object  # non-indexed, 3 vertices per triangle
    outputs: dict  # layer -> {output name: image}

    @classmethod
    def upload(cls, geometry) -> "GpuMesh":
        from gpu_extras.batch import batch_for_shader

        mesh = geometry.mesh
        n = len(mesh.positions)
        uv = mesh.attributes["uv"]
        attr0 = texture_2d(np.column_stack([mesh.positions, uv[:, 0]]).astype(np.float32))
        attr1 = texture_2d(np.column_stack([mesh.attributes["normal"], uv[:, 1]]).astype(np.float32))
        attr2 = texture_2d(np.column_stack([geometry.vertex_owner(), np.zeros((n, 3))]).astype(np.float32))
        tris = texture_2d(np.column_stack([mesh.triangles, np.zeros(len(mesh.triangles))]).astype(np.float32))
        batch = batch_for_shader(draw_shader(), "TRIS", {"slot": np.zeros(3 * len(mesh.triangles), np.float32)})
        return cls(n, tris, attr0, attr1, attr2, batch, {})

    def output(self, layer) -> dict:
        if layer not in self.outputs:
            height = -(-max(self.count, 1) // WIDTH)
            self.outputs[layer] = {name: gpu.types.GPUTexture((WIDTH, height), format="RGBA32F") for name in OUTPUTS}
        return self.outputs[layer]


class GpuMorph:
    """All reflected geometry morphed on the GPU: meshes (object space) with their matrices."""

    def __init__(self, cache):
        self.cache = cache
        self._cell: GpuCell | None = None
        self.prefetched = None  # the future of the neighbouring cells' data
        self._params = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", _PARAM_FLOATS, np.zeros(_PARAM_FLOATS, np.float32)))

    def _frame(self, eye, cell, layer):
        locations = self.cache.grid.locations()[cell.corners]
        box_lo, box_hi = self.cache.box
        params = np.zeros(_PARAM_FLOATS, np.float32)
        params[0:32] = np.column_stack([locations, cell.weights]).ravel()
        params[32:40] = self._cell.has_layer[layer]
        params[40:44] = [*eye, morph.MIN_WEIGHT]
        params[44:48] = [*box_lo, SEED_GRID]
        params[48:52] = [*box_hi, self.cache.settings.ray_map]
        params[52:56] = [float(len(layer)), 0.0, 0.0, float(layer[-1])]
        params[56:59], params[60:63] = self._cell.fine
        params[59] = projection.TRIVIAL_SHARE * float(np.linalg.norm(box_hi - box_lo))
        params[64:72] = np.argsort(-cell.weights, kind="stable")
        params[72:] = self._cell.cameras[layer].ravel()
        return params

    def update(self, eye, meshes) -> list[DrawItem]:
        """Dispatch the morph for every (mesh, matrix, geometry) and return what to draw."""
        eye = np.asarray(eye, np.float64)
        cell = self.cache.locate(eye)
        if self._cell is None or self._cell.cell != cell.cell:
            self._cell = GpuCell(self.cache, cell)
            fine = self._cell.fine
            self.prefetched = self.cache.prefetch(self.cache.neighbours(cell), lambda p: p.gpu_layers(fine))
        sh = morph_shader()
        items = []
        for layer in self._cell.layers:
            maps, firsts, seeds = self._cell.textures[layer]
            params = self._frame(eye, cell, layer)
            for gmesh, matrix, geometry in meshes:
                params[54] = gmesh.count
                self._params.update(gpu.types.Buffer("FLOAT", _PARAM_FLOATS, params))
                outputs = gmesh.output(layer)
                sh.bind()
                sh.uniform_block("P", self._params)
                sh.uniform_float("model", as_matrix(matrix))
                sh.uniform_sampler("maps", maps)
                sh.uniform_sampler("first_maps", firsts)
                sh.uniform_sampler("seeds", seeds)
                sh.uniform_sampler("attr0", gmesh.attr0)
                sh.uniform_sampler("attr1", gmesh.attr1)
                sh.uniform_sampler("attr2", gmesh.attr2)
                for name, image in outputs.items():
                    sh.image(name, image)
                gpu.compute.dispatch(sh, -(-gmesh.count // LOCAL_SIZE), 1, 1)
                for g, sl in geometry.group_slices():
                    draw = GpuDraw(gmesh, outputs, 3 * sl.start, 3 * (sl.stop - sl.start))
                    items.append(DrawItem(gmesh.batch, layer, geometry.surfaces[g], "gpu", draw))
        return items


@dataclass
class GpuDraw:
    mesh: GpuMesh
    outputs: dict  # the morph's images for this layer
    start: int  # first vertex of the triangle range (3 per triangle)
    count: int
