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

/* projection.seen_from: a first-bounce patch's reflected directions for ``eye`` instead of
   ``location``, the mirror's normal recovered from the stored ray. */
Patch seen_from(Patch pt, vec3 location, vec3 eye)
{
  float Rlen = length(pt.R);
  vec3 r = pt.R / Rlen;
  vec3 to_location = pt.S - location;
  float dl = length(to_location);
  vec3 d_location = to_location / dl;
  vec3 m = r - d_location;
  float mlen = length(m);
  vec3 N = m / mlen;
  vec3 to_eye = pt.S - eye;
  float de = length(to_eye);
  vec3 d = to_eye / de;
  float Nd = dot(N, d);
  vec3 dS[2] = vec3[2](pt.Su, pt.Sv), dR[2] = vec3[2](pt.Ru, pt.Rv), turned[2];
  for (int k = 0; k < 2; k++) {
    vec3 dm = (dR[k] - r * dot(r, dR[k])) / Rlen - (dS[k] - d_location * dot(d_location, dS[k])) / dl;
    vec3 dN = (dm - N * dot(N, dm)) / mlen;
    vec3 dd = (dS[k] - d * dot(d, dS[k])) / de;
    turned[k] = dd - 2.0 * (dN * Nd + N * (dot(dN, d) + dot(N, dd)));
  }
  pt.R = d - 2.0 * N * Nd;
  pt.Ru = turned[0];
  pt.Rv = turned[1];
  return pt;
}

/* The patch Newton iterates on: map ``map``'s own, or (at_eye) seen from ``eye`` (seen_from). */
Patch field_at(int map, vec2 uv, bool at_eye, vec3 location, vec3 eye)
{
  Patch pt = patch_at(map, uv);
  return at_eye ? seen_from(pt, location, eye) : pt;
}

/* projection._iterate: Newton on S + t R = x from ``uv`` (damped least squares with ``damping``);
   returns (ci, cj, t). */
vec3 iterate(int map, vec3 x, vec2 uv, bool at_eye, vec3 location, vec3 eye, float damping)
{
  Patch pt = field_at(map, uv, at_eye, location, eye);
  float t = dot(x - pt.S, pt.R) / dot(pt.R, pt.R);
  for (int it = 0; it < ITERATIONS; it++) {
    pt = field_at(map, uv, at_eye, location, eye);
    vec3 d = step3(pt.Su + t * pt.Ru, pt.Sv + t * pt.Rv, pt.R, x - pt.S - t * pt.R, damping);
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
  return vec3(uv, t);
}

/* projection.newton: S(ci, cj) + t R(ci, cj) = x on map ``first + bounces - 1`` from ``uv``;
   maps first .. first + bounces - 1 are the layer's path, first bounce first, seen from ``eye``. */
Corner newton(int first, int bounces, vec3 x, vec2 uv, vec3 eye)
{
  int map = first + bounces - 1;
  Corner k;
  vec3 solved = iterate(map, x, uv, false, eye, eye, 0.0);
  uv = solved.xy;
  float t = solved.z;
  Patch pt = patch_at(map, uv);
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

/* projection.newton_at_eye: S + t R_E = x on first-bounce map ``map`` traced from ``location``,
   its directions seen from ``eye``, from ``uv``; checked as newton() checks its answers. */
bool newton_at_eye(int map, vec3 x, vec2 uv, vec3 location, vec3 eye, out vec3 A, out float after, out int image)
{
  vec3 solved = iterate(map, x, uv, true, location, eye, 0.0);
  float t = solved.z;
  Patch raw = patch_at(map, solved.xy);
  Patch pt = seen_from(raw, location, eye);
  vec3 F = x - pt.S - t * pt.R;
  vec3 Ju = pt.Su + t * pt.Ru, Jv = pt.Sv + t * pt.Rv;
  float footprint = sqrt(min(dot(Ju, Ju), dot(Jv, Jv)));
  A = pt.S;
  after = t;
  image = dot(Ju, cross(Jv, pt.R)) > 0.0 ? 1 : 0;
  return raw.ok && length(F) <= RESIDUAL_PIXELS * footprint && t >= -footprint && t <= raw.len + footprint
         && finite(pt.S);
}

/* projection.settle_at_eye: where the eye sees nearest a point that newton_at_eye found no image
   of, from ``uv``: the mirror point A whose reflected ray passes nearest x, the distance after it
   and that ray's point X nearest x; whether it is settled (checked as settle_at_eye checks: not
   where the eye grazes the mirror). */
bool settle_at_eye(int map, vec3 x, vec2 uv, vec3 location, vec3 eye, int image, out vec3 A, out float after,
                   out vec3 X)
{
  vec3 solved = iterate(map, x, uv, true, location, eye, SETTLE_DAMPING);
  float t = solved.z;
  Patch raw = patch_at(map, solved.xy);
  Patch pt = seen_from(raw, location, eye);
  X = pt.S + t * pt.R;
  float miss = distance(x, X);
  vec3 Ju = pt.Su + t * pt.Ru, Jv = pt.Sv + t * pt.Rv;
  float wide = sqrt(max(dot(Ju, Ju), dot(Jv, Jv))), narrow = sqrt(min(dot(Ju, Ju), dot(Jv, Jv)));
  bool other = miss <= RESIDUAL_PIXELS * narrow && (dot(Ju, cross(Jv, pt.R)) > 0.0) != (image == 1);
  vec3 normal = normalize(normalize(raw.R) - normalize(raw.S - location));
  bool grazing = abs(dot(normal, normalize(pt.S - eye))) < SETTLE_GRAZING;
  A = pt.S;
  after = t;
  return raw.ok && miss <= SETTLED_SPACINGS * wide && !grazing && !other && t >= 0.0 && t <= raw.len && finite(X);
}
