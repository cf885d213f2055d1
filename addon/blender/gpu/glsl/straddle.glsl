/* subdivision.straddling for one triangle: two of its vertices further apart than
   STRADDLE_PIXELS in one ray map (a vertex whose pixel is not known is not compared). */
float pair_span(vec2 a, vec2 b, bool known_a, bool known_b)
{
  vec2 d = abs(a - b);
  return known_a && known_b ? max(d.x, d.y) : 0.0;
}

bool straddles(vec2 p0, vec2 p1, vec2 p2, bvec3 known)
{
  float span = max(max(pair_span(p0, p1, known.x, known.y), pair_span(p1, p2, known.y, known.z)),
                   pair_span(p2, p0, known.z, known.x));
  return span > STRADDLE_PIXELS;
}
