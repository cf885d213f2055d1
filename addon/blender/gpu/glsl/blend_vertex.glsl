/* Static reflected triangles (the CPU path): ``pos`` is the world position; the virtual point
   is blended from the cell's 8 corner projections (gpu_data.corner_projections) and polished
   at the eye on the corners' ray maps, exactly as morph.combine does on the CPU. */
#define CORNER_FETCH(k) texelFetch(corners, row_texel(k), 0)

void main()
{
  v_normal = nor;
  v_uv = uv;
  v_world = pos;
  vec3 eye = blend.cell.eye.xyz;
  float total = 0.0;
  Image first = no_image(), second = no_image();
  for (int k = 0; k < CELL_CORNERS; k++) {
    int c = int(blend.cell.order[k / 4][k % 4]);
    float w = blend.cell.weight[c / 4][c % 4];
    total += w;
    if (w <= NEGLIGIBLE_WEIGHT) {
      continue;
    }
    CornerProjection p = fetch_CornerProjection(CORNER_FETCH, TEXELS_PER_CORNER_PROJECTION * (gl_VertexID * CELL_CORNERS + c));
    if (p.path_after == UNSEEN) {
      continue;
    }
    vec3 off = eye - blend.cell.location[c].xyz;
    add_corner(first, second, w, p.reflection_point, p.eye_jacobian * off, p.path_after, dot(p.path_gradient, off),
               eye, blend.agree_angle);
  }
  vec3 A, X;
  float after;
  bool settled = false;
  bool shown = blended(first, second, total, blend.polish == 1 ? POLISH_WEIGHT : MIN_WEIGHT, A, after);
  if (shown && blend.polish == 1) {
    shown = polished(blend.cell, blend.camera, blend.has_map, pos, blend.image, int(round(owner)),
                     blend.trivial_distance, A, after, settled, X);
  }
  if (!shown) {
    drop_vertex();
    return;
  }
  if (settled) {
    v_world = X;
  }
  v_drop = settled ? DROP_SETTLED : 0.0;
  gl_Position = view_proj * vec4(virtual_point(eye, A, after), 1.0);
}
