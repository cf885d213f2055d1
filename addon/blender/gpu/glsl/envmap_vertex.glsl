void main()
{
  v_world = pos;
  v_normal = nor;
  gl_Position = view_proj * vec4(pos, 1.0);
  gl_Position.z -= MIRROR_DEPTH_BIAS * gl_Position.w;  /* over the mirror's own depth */
}
