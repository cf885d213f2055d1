/* Reflectors in the final image: each pixel shows what the reflection passes drew there,
   following portals from bounce to bounce (black past the last: rays that bounce more), tinted
   by the mirror's colour or, passed through, unchanged (positions). */
void main()
{
  ivec2 at = ivec2(gl_FragCoord.xy);
  vec4 r = texelFetch(colour0, at, 0);
  if (levels > 1 && reflector_at(portal0, at) >= 0) {
    r = texelFetch(colour1, at, 0);
    if (levels > 2 && reflector_at(portal1, at) >= 0) {
      r = texelFetch(colour2, at, 0);
      if (levels > 3 && reflector_at(portal2, at) >= 0) {
        r = texelFetch(colour3, at, 0);
      }
    }
  }
  out_colour = passthrough != 0 ? r : vec4(r.rgb * tint, 1.0);
}
