/* raymap.RayMapCamera.project: continuous ray-map coordinates (ci, cj) of a point in a map of
   size x size rays, and whether the point is in front of the map's camera. */
vec2 map_coords(MapCamera cam, float size, vec3 a, out bool front)
{
  vec3 d = a - cam.origin.xyz;
  float z = dot(d, cam.forward.xyz);
  front = z > IN_FRONT;
  float safe = front ? z : 1.0;
  float sx = (cam.window.y - cam.window.x) / size, sy = (cam.window.w - cam.window.z) / size;
  return vec2((dot(d, cam.up.xyz) / safe - cam.window.z) / sy, (dot(d, cam.right.xyz) / safe - cam.window.x) / sx) - 0.5;
}
