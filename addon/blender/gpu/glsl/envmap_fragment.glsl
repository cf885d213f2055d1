/* The environment map: the cube face texel in the reflected direction (faces as envmap.FACES). */
void main()
{
  vec3 r = reflect(normalize(v_world - viewpoint), normalize(v_normal));
  vec3 a = abs(r);
  int face;
  vec3 f, u;
  if (a.x >= a.y && a.x >= a.z) {
    face = r.x > 0.0 ? 0 : 1;
    f = vec3(sign(r.x), 0.0, 0.0);
    u = vec3(0.0, 0.0, 1.0);
  }
  else if (a.y >= a.z) {
    face = r.y > 0.0 ? 2 : 3;
    f = vec3(0.0, sign(r.y), 0.0);
    u = vec3(0.0, 0.0, 1.0);
  }
  else {
    face = r.z > 0.0 ? 4 : 5;
    f = vec3(0.0, 0.0, sign(r.z));
    u = vec3(0.0, 1.0, 0.0);
  }
  vec3 right = cross(f, u);
  vec2 uv = (vec2(dot(r, right), dot(r, u)) / dot(r, f) + 1.0) * 0.5;
  int size = textureSize(faces, 0).x;
  /* positions are not filtered: the nearest texel's */
  vec4 c = output_mode != OUTPUT_POSITION ? texture(faces, vec3(uv, float(face)))
                                         : texelFetch(faces, ivec3(clamp(ivec2(uv * float(size)), ivec2(0), ivec2(size - 1)), face), 0);
  out_colour = output_mode != OUTPUT_POSITION ? vec4(c.rgb * tint, 1.0) : c;
}
