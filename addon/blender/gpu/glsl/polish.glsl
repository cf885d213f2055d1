/* morph.polish: a first-bounce layer's blend made exact at the eye, on the ray patches of the
   heaviest corner that has the layer's map (map c of ``maps``) and solves it; where none does,
   settled (settle_at_eye) on the first corner whose map has the blend in front. ``A`` is the
   blend's reflection point, replaced by the answer; ``settled`` says the answer is settled, and
   X is then the point of its ray drawn in x's place. */
bool polished(CellParams cell, MapCamera camera[CELL_CORNERS], vec4 has_map[2], vec3 x, int image, int owner,
              float trivial, inout vec3 A, out float after, out bool settled, out vec3 X)
{
  float size = float(textureSize(maps, 0).x);
  vec3 eye = cell.eye.xyz;
  after = 0.0;
  settled = false;
  X = x;
  int first = -1;
  vec2 first_uv = vec2(0.0);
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
    if (first < 0) {
      first = c;
      first_uv = uv;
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
  vec3 near;
  float t;
  if (first >= 0 && settle_at_eye(first, x, first_uv, cell.location[first].xyz, eye, image, near, t, X)
      && !(owner >= 0 && t < trivial)) {
    A = near;
    after = t;
    settled = true;
    return true;
  }
  X = x;
  return false;
}
