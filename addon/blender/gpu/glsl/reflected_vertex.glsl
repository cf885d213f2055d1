/* A vertex not shown in this layer: outside the clip volume, and v_drop makes the fragment test
   drop whatever of its triangles still reaches the screen. */
void drop_vertex()
{
  v_drop = DROPPED;
  gl_Position = vec4(2.0, 2.0, 2.0, 1.0);
}
