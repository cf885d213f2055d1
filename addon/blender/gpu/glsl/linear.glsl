/* projection._solve3: x with x0 a + x1 b + x2 c = y, by Cramer's rule. */
vec3 solve3(vec3 a, vec3 b, vec3 c, vec3 y)
{
  vec3 bc = cross(b, c);
  float det = dot(a, bc);
  return vec3(dot(y, bc), dot(a, cross(y, c)), dot(a, cross(b, y))) / det;
}

/* projection._step: the Newton step (damping 0), else the damped least-squares step
   (J^T J + damping diag(J^T J)) x = J^T y with J = [a b c]. */
vec3 step3(vec3 a, vec3 b, vec3 c, vec3 y, float damping)
{
  if (damping == 0.0) {
    return solve3(a, b, c, y);
  }
  mat3 J = mat3(a, b, c);
  mat3 normal = transpose(J) * J;
  vec3 diagonal = vec3(normal[0][0], normal[1][1], normal[2][2]) * damping;
  return solve3(normal[0] + vec3(diagonal.x, 0.0, 0.0), normal[1] + vec3(0.0, diagonal.y, 0.0),
                normal[2] + vec3(0.0, 0.0, diagonal.z), transpose(J) * y);
}
