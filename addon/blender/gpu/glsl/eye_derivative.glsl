/* A layer's path at one point of its ray maps: the patch of every bounce, first bounce first. */
struct PathPatches {
  Patch at[MAX_BOUNCES];
  int count;
};

/* projection._eye_derivatives (the equations are in its docstring): d A / d eye (column k:
   d A / d eye_k) and d (path after A) / d eye, for any number of bounces. Ju, Jv, R: the
   Newton Jacobian's columns at the last bounce, t the distance along its segment. */
vec3 normal_change(vec3 dRj, vec3 r, vec3 Rj, vec3 dRp, vec3 r_prev, vec3 Rp, vec3 n, float m_len)
{
  vec3 dm = (dRj - r * dot(r, dRj)) / length(Rj) - (dRp - r_prev * dot(r_prev, dRp)) / length(Rp);
  return (dm - n * dot(n, dm)) / m_len;
}

void eye_derivatives(PathPatches path, vec3 Ju, vec3 Jv, vec3 R, float t, vec3 eye, out mat3 jac, out vec3 grad)
{
  Patch first = path.at[0];
  vec3 to = first.S - eye;
  float dist = length(to);
  vec3 d = to / dist;
  vec3 r_prev = normalize(first.R);
  vec3 n1 = normalize(r_prev - d);
  mat3 dd = -(mat3(1.0) - outerProduct(d, d)) / dist;
  mat3 dR = dd - 2.0 * outerProduct(n1, n1 * dd);
  mat3 dS = mat3(0.0);
  Patch previous = first;
  for (int j = 1; j < path.count; j++) {
    Patch segment = path.at[j];
    vec3 r = normalize(segment.R);
    vec3 m = r - r_prev;
    float m_len = length(m);
    vec3 n = m / m_len;
    mat3 q = dS + length(segment.S - previous.S) * dR;
    dS = q - outerProduct(r_prev, (n * q) / dot(n, r_prev));
    /* shape operator: (du, dv) of the tangent move, then the normal's change along them */
    float a = dot(segment.Su, segment.Su), b = dot(segment.Su, segment.Sv), c = dot(segment.Sv, segment.Sv);
    vec3 gu = segment.Su * dS, gv = segment.Sv * dS;
    float det = a * c - b * b;
    vec3 du = (c * gu - b * gv) / det, dv = (a * gv - b * gu) / det;
    vec3 nu = normal_change(segment.Ru, r, segment.R, previous.Ru, r_prev, previous.R, n, m_len);
    vec3 nv = normal_change(segment.Rv, r, segment.R, previous.Rv, r_prev, previous.R, n, m_len);
    mat3 dN = outerProduct(nu, du) + outerProduct(nv, dv);
    dR = (dR - 2.0 * outerProduct(n, n * dR)) - 2.0 * (outerProduct(n, r_prev * dN) + dot(r_prev, n) * dN);
    r_prev = r;
    previous = segment;
  }
  mat3 rhs = -(dS + t * dR);
  for (int k = 0; k < 3; k++) {
    vec3 z = solve3(Ju, Jv, R, rhs[k]);
    jac[k] = first.Su * z.x + first.Sv * z.y;
  }
  grad = -(d * jac);
}
