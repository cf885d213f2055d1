/* Reflected triangles whose vertices are virtual points already (moving objects, CPU path):
   world is the surface point drawn, drop the vertex's v_drop (shaders.py). */
void main()
{
  v_normal = nor;
  v_uv = uv;
  v_world = world;
  v_drop = drop;
  gl_Position = view_proj * vec4(pos, 1.0);
}
