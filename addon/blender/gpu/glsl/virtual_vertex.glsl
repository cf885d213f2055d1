/* Reflected triangles whose vertices are virtual points already (moving objects, CPU path):
   world is the surface point, drop 1 where the vertex is not seen in this layer. */
void main()
{
  v_normal = nor;
  v_uv = uv;
  v_world = world;
  v_drop = drop * DROPPED;
  gl_Position = view_proj * vec4(pos, 1.0);
}
