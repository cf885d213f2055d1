/* A reflected surface: shaded, or, if it is a reflector seen in a reflection, a portal onto
   the next bounce (its id, no colour). */
void main()
{
  keep_on_reflector();
  if (surface_portal >= 0) {
    out_colour = vec4(0.0);
    out_portal = vec4(float(surface_portal + 1), 0.0, 0.0, 1.0);
  }
  else {
    out_colour = shade(v_normal, v_uv, v_world);
    out_portal = vec4(0.0);
  }
}
