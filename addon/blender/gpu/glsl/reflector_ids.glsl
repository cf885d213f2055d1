/* Which reflector an id or portal texture shows at a pixel (-1: none); they hold reflector + 1. */
int reflector_at(sampler2D ids_texture, ivec2 at)
{
  return int(round(texelFetch(ids_texture, at, 0).r)) - 1;
}
