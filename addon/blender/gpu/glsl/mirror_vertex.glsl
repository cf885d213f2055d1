void main()
{
  gl_Position = view_proj * vec4(pos, 1.0);
  gl_Position.z -= MIRROR_DEPTH_BIAS * gl_Position.w;  /* over the mirror's own depth in the viewport */
}
