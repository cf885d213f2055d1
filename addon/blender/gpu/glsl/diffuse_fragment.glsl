void main()
{
  out_colour = shade(v_normal, v_uv, v_world);
}
