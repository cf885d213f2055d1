/* A corner location's answer for a point in one layer (projection.newton's). */
struct Corner {
  bool ok;
  vec2 pixel;   /* ray-map coordinates (ci, cj) of the solution */
  vec3 A;       /* the reflection point, on the first reflector */
  float after;  /* path length from A on to the point (morph.path_after) */
  float along;  /* distance from the last bounce to the point */
  int image;    /* projection's image: 1 where det [Ju, Jv, R] > 0 */
  mat3 J;       /* d A / d eye */
  vec3 grad;    /* d after / d eye */
};

bool finite(float x)
{
  return !isnan(x) && !isinf(x);
}

bool finite(vec3 x)
{
  return !any(isnan(x)) && !any(isinf(x));
}

/* projection.newton: S(ci, cj) + t R(ci, cj) = x on map ``first + bounces - 1`` from ``uv``;
   maps first .. first + bounces - 1 are the layer's path, first bounce first, seen from ``eye``. */
Corner newton(int first, int bounces, vec3 x, vec2 uv, vec3 eye)
{
  int map = first + bounces - 1;
  Corner k;
  Patch pt = patch_at(map, uv);
  float t = dot(x - pt.S, pt.R) / dot(pt.R, pt.R);
  for (int it = 0; it < ITERATIONS; it++) {
    pt = patch_at(map, uv);
    vec3 d = solve3(pt.Su + t * pt.Ru, pt.Sv + t * pt.Rv, pt.R, x - pt.S - t * pt.R);
    if (any(isnan(d)) || any(isinf(d))) {
      break;  /* a step into data that is not there, or off a singular patch, leaves the point where it was */
    }
    float big = max(abs(d.x), abs(d.y));
    float scale = min(1.0, TRUST_PIXELS / big);
    uv += d.xy * scale;
    t += d.z * scale;
    if (big <= CONVERGED_PIXELS) {
      break;
    }
  }
  pt = patch_at(map, uv);
  vec3 F = x - pt.S - t * pt.R;
  vec3 Ju = pt.Su + t * pt.Ru, Jv = pt.Sv + t * pt.Rv;
  float footprint = sqrt(min(dot(Ju, Ju), dot(Jv, Jv)));
  k.pixel = uv;
  k.along = t * length(pt.R);
  k.image = dot(Ju, cross(Jv, pt.R)) > 0.0 ? 1 : 0;
  k.ok = pt.ok && length(F) <= RESIDUAL_PIXELS * footprint && k.along >= -footprint && k.along <= pt.len + footprint;
  if (!k.ok) {
    return k;
  }
  EyeMotion motion = eye_motion(bounces == 1 ? pt : patch_at(first, uv), eye);
  for (int l = 1; l < bounces; l++) {
    eye_motion_bounce(motion, l == bounces - 1 ? pt : patch_at(first + l, uv));
  }
  k.A = motion.first.S;
  eye_derivatives(motion, Ju, Jv, pt.R, t, k.J, k.grad);
  float depth = pt.before + k.along;
  k.after = depth - length(k.A - eye);
  k.ok = finite(depth) && finite(k.A) && finite(k.J[0]) && finite(k.J[1]) && finite(k.J[2]);
  return k;
}
