void main()
{
  v_normal = nor;
  v_uv = uv;
  v_world = pos;
  gl_Position = view_proj * vec4(pos, 1.0);
}
