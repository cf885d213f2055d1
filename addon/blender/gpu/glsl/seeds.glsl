/* Where corner c's seed grids (gpu_data.seed_grids) say Newton should start for point x: the
   fine grid around the reflectors when x is inside it, else the one over the scene box; from a
   cell whose centre was solved, that answer moved to first order (the step clamped to
   SEED_STEP_PIXELS). ``found``: whether the grid knows a start at all. */
#define SEED_FETCH(k) texelFetch(seeds, at + ivec3(k, 0, 0), 0)

vec2 seed_start(int c, vec3 x, out bool found)
{
  bool fine = all(greaterThanEqual(x, P.fine_lo.xyz)) && all(lessThan(x, P.fine_hi.xyz));
  vec3 lo = fine ? P.fine_lo.xyz : P.box_lo.xyz, hi = fine ? P.fine_hi.xyz : P.box_hi.xyz;
  vec3 rel = (x - lo) / (hi - lo) * float(SEED_GRID);
  ivec3 cell = clamp(ivec3(floor(rel)), ivec3(0), ivec3(SEED_GRID - 1));
  vec3 centre = lo + (vec3(cell) + 0.5) / float(SEED_GRID) * (hi - lo);
  /* all corners' grids stacked along z, coarse then fine; a cell's texels side by side along x */
  ivec3 at = ivec3(TEXELS_PER_SEED_CELL * cell.x, cell.y, cell.z + SEED_GRID * (fine ? CELL_CORNERS + c : c));
  SeedCell s = fetch_SeedCell(SEED_FETCH, 0);
  found = s.status != SEED_NONE;
  if (s.status != SEED_SOLVED) {
    return s.pixel;
  }
  return s.pixel + clamp(s.pixel_gradient * (x - centre), vec2(-SEED_STEP_PIXELS), vec2(SEED_STEP_PIXELS));
}
