/* morph.polish: a first-bounce layer's blend made exact at the eye, on the ray patches of the
   heaviest corner that has the layer's map (map c of ``maps``) and solves it. ``A`` is the blend's
   reflection point, replaced by the answer. */
bool polished(CellParams cell, MapCamera camera[CELL_CORNERS], vec4 has_map[2], vec3 x, int image, int owner,
              float trivial, inout vec3 A, out float after)
{
  float size = float(textureSize(maps, 0).x);
  vec3 eye = cell.eye.xyz;
  after = 0.0;
  for (int k = 0; k < CELL_CORNERS; k++) {
    int c = int(cell.order[k / 4][k % 4]);
    if (cell.weight[c / 4][c % 4] <= NEGLIGIBLE_WEIGHT || has_map[c / 4][c % 4] == 0.0) {
      continue;
    }
    bool front;
    vec2 uv = map_coords(camera[c], size, A, front);
    if (!front) {
      continue;
    }
    vec3 solved;
    float t;
    int turned;
    if (newton_at_eye(c, x, uv, cell.location[c].xyz, eye, solved, t, turned) && turned == image
        && !(owner >= 0 && t < trivial)) {
      A = solved;
      after = t;
      return true;
    }
  }
  return false;
}
