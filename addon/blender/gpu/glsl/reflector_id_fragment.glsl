/* The id buffer holds reflector + 1: 0 where no reflector is. */
void main()
{
  out_id = vec4(float(reflector + 1), 0.0, 0.0, 1.0);
}
