/* A reflection fragment stays only where its first reflector is the one in front (the id pass)
   and, past the first bounce, where the previous bounce shows the layer's last reflector as a
   portal; and it drops out where a vertex of its triangle is not seen in this layer. */
void keep_on_reflector()
{
  if (v_drop > DROP_BELOW) {
    discard;
  }
  ivec2 at = ivec2(gl_FragCoord.xy);
  if (reflector_at(ids, at) != layer_first) {
    discard;
  }
  if (layer_bounce > 0 && reflector_at(portals, at) != layer_last) {
    discard;
  }
}
