void main()
{
  gl_Position = view_proj * vec4(pos, 1.0);
}
