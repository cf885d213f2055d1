/* The GPU path's reflected triangles: vertex ``corner`` of triangle t reads its morphed vertex
   through the triangle texture, so a triangle is kept or dropped whole (a vertex unseen, or
   the triangle torn across a fold, a silhouette or two images: subdivision.straddling); a vertex
   settled on an image's edge is drawn there, and v_drop drops a triangle of settled ones only. */
#define MORPHED_FETCH(k) texelFetch(morphed, row_texel(k), 0)
#define TRIANGLE_FETCH(k) texelFetch(triangles, row_texel(k), 0)

MorphedVertex morphed_vertex(int v)
{
  return fetch_MorphedVertex(MORPHED_FETCH, TEXELS_PER_MORPHED_VERTEX * v);
}

void main()
{
  int tri = gl_VertexID / 3;
  ivec3 v = ivec3(fetch_MeshTriangle(TRIANGLE_FETCH, TEXELS_PER_MESH_TRIANGLE * tri).vertices);
  MorphedVertex m0 = morphed_vertex(v.x), m1 = morphed_vertex(v.y), m2 = morphed_vertex(v.z);
  bvec3 mapped = bvec3(m0.mapped != 0.0, m1.mapped != 0.0, m2.mapped != 0.0);
  if (m0.seen == 0.0 || m1.seen == 0.0 || m2.seen == 0.0 || straddles(m0.pixel, m1.pixel, m2.pixel, mapped)) {
    drop_vertex();
    return;
  }
  MorphedVertex m = corner == 0.0 ? m0 : (corner == 1.0 ? m1 : m2);
  v_world = m.world;
  v_normal = m.normal;
  v_uv = m.uv;
  v_drop = m.seen == SETTLED ? DROP_SETTLED : 0.0;
  gl_Position = view_proj * vec4(m.virtual_point, 1.0);
}
