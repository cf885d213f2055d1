/* patches.py's bilinear ray patches, from the ray-map texels of ``maps`` (gpu_data.ray_segments):
   cell (i, j) spans texels (i, j)..(i + 1, j + 1); in it, at fractional offsets f = (fu, fv),
   X = a + b fu + c fv + d fu fv. Map m's texel (row i, column j) is at x = j, y = i of the array
   layers TEXELS_PER_RAY_SEGMENT * m + k. As projection.patch_point. */

struct Patch {
  vec3 S, Su, Sv;  /* segment start, and its derivatives along ci and cj */
  vec3 R, Ru, Rv;  /* direction (not unit), and its derivatives */
  float before;    /* path length from the sampling location to S */
  float len;       /* segment length */
  bool ok;         /* the cell is valid and the point on it (within EDGE_TOLERANCE of a cell) */
};

#define MAP_FETCH(k) texelFetch(maps, ivec3(j, i, k), 0)

RaySegment ray_segment(int map, int i, int j)
{
  return fetch_RaySegment(MAP_FETCH, TEXELS_PER_RAY_SEGMENT * map);
}

/* gpu_data.flag_invalid undone: a length stored as -1 - length marks a cell that is not valid. */
bool cell_valid(float stored)
{
  return stored >= 0.0;
}

float segment_length(float stored)
{
  return stored >= 0.0 ? stored : -1.0 - stored;
}

float bilinear(float x00, float x10, float x01, float x11, vec2 f)
{
  return x00 + (x10 - x00) * f.x + (x01 - x00) * f.y + (x11 - x10 - x01 + x00) * (f.x * f.y);
}

vec3 bilinear(vec3 x00, vec3 x10, vec3 x01, vec3 x11, vec2 f)
{
  return x00 + (x10 - x00) * f.x + (x01 - x00) * f.y + (x11 - x10 - x01 + x00) * (f.x * f.y);
}

vec3 along_u(vec3 x00, vec3 x10, vec3 x01, vec3 x11, vec2 f)
{
  return (x10 - x00) + (x11 - x10 - x01 + x00) * f.y;
}

vec3 along_v(vec3 x00, vec3 x10, vec3 x01, vec3 x11, vec2 f)
{
  return (x01 - x00) + (x11 - x10 - x01 + x00) * f.x;
}

/* The patch of map ``map`` at continuous coordinates p; at the map's border the last cell,
   extended (as projection._cell). */
Patch patch_at(int map, vec2 p)
{
  float last = float(textureSize(maps, 0).x - 2);
  vec2 q = clamp(floor(p), vec2(0.0), vec2(last));
  vec2 f = p - q;
  int i = int(q.x), j = int(q.y);
  RaySegment x00 = ray_segment(map, i, j), x10 = ray_segment(map, i + 1, j);
  RaySegment x01 = ray_segment(map, i, j + 1), x11 = ray_segment(map, i + 1, j + 1);
  Patch pt;
  pt.S = bilinear(x00.start, x10.start, x01.start, x11.start, f);
  pt.Su = along_u(x00.start, x10.start, x01.start, x11.start, f);
  pt.Sv = along_v(x00.start, x10.start, x01.start, x11.start, f);
  pt.R = bilinear(x00.direction, x10.direction, x01.direction, x11.direction, f);
  pt.Ru = along_u(x00.direction, x10.direction, x01.direction, x11.direction, f);
  pt.Rv = along_v(x00.direction, x10.direction, x01.direction, x11.direction, f);
  pt.before = bilinear(x00.path_before, x10.path_before, x01.path_before, x11.path_before, f);
  pt.len = bilinear(segment_length(x00.length), segment_length(x10.length), segment_length(x01.length),
                    segment_length(x11.length), f);
  pt.ok = cell_valid(x00.length) && all(greaterThanEqual(f, vec2(-EDGE_TOLERANCE)))
          && all(lessThanEqual(f, vec2(1.0 + EDGE_TOLERANCE)));
  return pt;
}
