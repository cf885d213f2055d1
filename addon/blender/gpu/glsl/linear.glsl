/* projection._solve3: x with x0 a + x1 b + x2 c = y, by Cramer's rule. */
vec3 solve3(vec3 a, vec3 b, vec3 c, vec3 y)
{
  vec3 bc = cross(b, c);
  float det = dot(a, bc);
  return vec3(dot(y, bc), dot(a, cross(y, c)), dot(a, cross(b, y))) / det;
}
