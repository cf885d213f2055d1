/* Simple shading of diffuse surfaces (the offscreen render's scene and every reflection), or,
   in the position output mode, the surface's world position (compared with ray tracing). */
vec4 shade(vec3 normal, vec2 uv, vec3 world)
{
  if (output_mode == OUTPUT_POSITION) {
    return vec4(world, 1.0);
  }
  vec4 base = colour;
  if (use_image != 0) {
    base *= texture(image, uv);
  }
  vec3 n = normalize(normal);
  float lambert = abs(dot(n, light_dir.xyz));
  return vec4(base.rgb * (light_dir.w + (1.0 - light_dir.w) * lambert), 1.0);
}
