/* projection._eye_derivatives (the equations are in its docstring), as a fold over the layer's
   path, first bounce first: eye_motion() at the first mirror, eye_motion_bounce() at each
   further one, eye_derivatives() at the point. No array of patches: a shader keeps them in
   registers. */

struct EyeMotion {
  Patch first;     /* the first bounce's patch (A = its S) */
  Patch previous;  /* the last bounce's patch so far */
  vec3 d;          /* unit direction from the eye to A */
  vec3 r_prev;     /* unit direction of the segment after the last bounce so far */
  mat3 dR, dS;     /* how that segment's direction and start move with the eye (column k: eye_k) */
};

EyeMotion eye_motion(Patch first, vec3 eye)
{
  EyeMotion m;
  vec3 to = first.S - eye;
  float dist = length(to);
  m.first = first;
  m.previous = first;
  m.d = to / dist;
  m.r_prev = normalize(first.R);
  vec3 n1 = normalize(m.r_prev - m.d);
  mat3 dd = -(mat3(1.0) - outerProduct(m.d, m.d)) / dist;
  m.dR = dd - 2.0 * outerProduct(n1, n1 * dd);
  m.dS = mat3(0.0);
  return m;
}

/* d/du or d/dv of the bisector of this and the previous direction, in the tangent plane. */
vec3 normal_change(vec3 dRj, vec3 r, vec3 Rj, vec3 dRp, vec3 r_prev, vec3 Rp, vec3 n, float m_len)
{
  vec3 dm = (dRj - r * dot(r, dRj)) / length(Rj) - (dRp - r_prev * dot(r_prev, dRp)) / length(Rp);
  return (dm - n * dot(n, dm)) / m_len;
}

void eye_motion_bounce(inout EyeMotion m, Patch segment)
{
  Patch previous = m.previous;
  vec3 r = normalize(segment.R);
  vec3 mid = r - m.r_prev;
  float m_len = length(mid);
  vec3 n = mid / m_len;
  mat3 q = m.dS + length(segment.S - previous.S) * m.dR;
  m.dS = q - outerProduct(m.r_prev, (n * q) / dot(n, m.r_prev));
  /* shape operator: (du, dv) of the tangent move, then the normal's change along them */
  float a = dot(segment.Su, segment.Su), b = dot(segment.Su, segment.Sv), c = dot(segment.Sv, segment.Sv);
  vec3 gu = segment.Su * m.dS, gv = segment.Sv * m.dS;
  float det = a * c - b * b;
  vec3 du = (c * gu - b * gv) / det, dv = (a * gv - b * gu) / det;
  vec3 nu = normal_change(segment.Ru, r, segment.R, previous.Ru, m.r_prev, previous.R, n, m_len);
  vec3 nv = normal_change(segment.Rv, r, segment.R, previous.Rv, m.r_prev, previous.R, n, m_len);
  mat3 dN = outerProduct(nu, du) + outerProduct(nv, dv);
  m.dR = (m.dR - 2.0 * outerProduct(n, n * m.dR)) - 2.0 * (outerProduct(n, m.r_prev * dN) + dot(m.r_prev, n) * dN);
  m.r_prev = r;
  m.previous = segment;
}

/* d A / d eye (column k: d A / d eye_k) and d (path after A) / d eye. Ju, Jv, R: the Newton
   Jacobian's columns at the last bounce, t the distance along its segment. */
void eye_derivatives(EyeMotion m, vec3 Ju, vec3 Jv, vec3 R, float t, out mat3 jac, out vec3 grad)
{
  mat3 rhs = -(m.dS + t * m.dR);
  for (int k = 0; k < 3; k++) {
    vec3 z = solve3(Ju, Jv, R, rhs[k]);
    jac[k] = m.first.Su * z.x + m.first.Sv * z.y;
  }
  grad = -(m.d * jac);
}
