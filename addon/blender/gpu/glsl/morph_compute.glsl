/* The GPU morph: every vertex of a mesh projected at the eye's cell corners (projection.py) and
   blended and polished (morph.py), as LocationProjector.project then morph.combine do it in numpy; written
   as a MorphedVertex per vertex. ``maps`` holds, per corner c, the ray maps of the layer's
   path, first bounce first: map c * bounces + level. */
#define VERTEX_FETCH(k) texelFetch(vertices, row_texel(k), 0)
#define MORPHED_STORE(k, value) imageStore(morphed, row_texel(k), value)

/* As LocationProjector.project with guesses: from the previous corner's answer moved into this
   corner's map, else from the seed grid, else (first bounce) from the point's own place in the
   map; a point of the layer's last reflector is not its own image (projection.TRIVIAL_SHARE).
   Only an answer of the dispatch's image counts (P.image; the seed grid is that image's). */
Corner project_at(int c, vec3 x, bool have_previous, vec3 previous, int owner)
{
  float size = float(textureSize(maps, 0).x);
  vec2 starts[3];
  int n = 0;
  bool ok;
  if (have_previous) {
    vec2 guess = map_coords(P.camera[c], size, previous, ok);
    if (ok) {
      starts[n++] = guess;
    }
  }
  vec2 seed = seed_start(c, x, ok);
  if (ok) {
    starts[n++] = seed;
  }
  if (P.bounces == 1) {
    vec2 own = map_coords(P.camera[c], size, x, ok);
    if (ok) {
      starts[n++] = own;
    }
  }
  Corner k;
  k.ok = false;
  for (int i = 0; i < n && !k.ok; i++) {
    k = newton(c * P.bounces, P.bounces, x, starts[i], P.cell.location[c].xyz);
    k.ok = k.ok && k.image == P.image;  /* the other image is the other slot's */
  }
  // On any reflector, not only the layer's last: a chart's map also sees its neighbours' margins.
  k.ok = k.ok && !(owner >= 0 && k.along < P.trivial_distance);
  return k;
}

void main()
{
  int v = int(gl_GlobalInvocationID.x);
  if (v >= P.vertex_count) {
    return;
  }
  MeshVertex vertex = fetch_MeshVertex(VERTEX_FETCH, TEXELS_PER_MESH_VERTEX * v);
  vec3 x = (model * vec4(vertex.position, 1.0)).xyz;
  int owner = int(round(vertex.owner));
  vec3 eye = P.cell.eye.xyz;
  float total = 0.0;
  Image first = no_image(), second = no_image();
  bool have_previous = false;
  vec3 previous = vec3(0.0);
  for (int k = 0; k < CELL_CORNERS; k++) {
    int c = int(P.cell.order[k / 4][k % 4]);
    float w = P.cell.weight[c / 4][c % 4];
    total += w;
    if (w <= NEGLIGIBLE_WEIGHT || P.has_layer[c / 4][c % 4] == 0.0) {
      continue;
    }
    Corner q = project_at(c, x, have_previous, previous, owner);
    if (!q.ok) {
      continue;
    }
    have_previous = true;
    previous = q.A;
    vec3 off = eye - P.cell.location[c].xyz;
    add_corner(first, second, w, q.A, q.J * off, q.after, dot(q.grad, off), eye, P.agree_angle);
  }
  MorphedVertex m;
  m.virtual_point = vec3(0.0);
  m.seen = 0.0;
  m.pixel = vec2(0.0);
  m.mapped = 0.0;
  vec3 A, X = x;
  float after;
  bool settled = false;
  bool shown = blended(first, second, total, P.bounces == 1 ? POLISH_WEIGHT : MIN_WEIGHT, A, after);
  if (shown && P.bounces == 1) {
    shown = polished(P.cell, P.camera, P.has_map, x, P.image, owner, P.trivial_distance, A, after, settled, X);
  }
  if (shown) {
    bool front;
    m.virtual_point = virtual_point(eye, A, after);
    m.seen = settled ? SETTLED : 1.0;
    m.pixel = map_coords(P.camera[int(P.cell.order[0].x)], float(textureSize(maps, 0).x), A, front);
    m.mapped = front ? 1.0 : 0.0;
  }
  m.uv = vertex.uv;
  m.world = X;
  m.normal = mat3(model) * vertex.normal;  /* uniform scale assumed for lighting */
  store_MorphedVertex(MORPHED_STORE, TEXELS_PER_MORPHED_VERTEX * v, m);
}
