/* Records stored ROW_WIDTH texels a row in a 2D texture (textures.row_texture): texel i of the
   records at (i % ROW_WIDTH, i / ROW_WIDTH). */
ivec2 row_texel(int i)
{
  return ivec2(i % ROW_WIDTH, i / ROW_WIDTH);
}
