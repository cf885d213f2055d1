/* morph.blend_corners for one point and layer, corner by corner, heaviest first: each corner's
   answer (weight, reflection point, its eye step, the path after it and that path's step)
   joins the image it shows (morph.agreeing: the first corner's, or the first that disagrees
   with it; a third image is left out); blended() gives the heavier image's reflection point
   and path after it, or false under min_share of the weight. */

struct Image {
  bool led;
  vec3 lead;  /* the direction from the eye of the corner that leads the image */
  float w;
  vec3 A, step;
  float after, after_step;
};

Image no_image()
{
  Image im;
  im.led = false;
  im.lead = vec3(0.0);
  im.w = 0.0;
  im.A = vec3(0.0);
  im.step = vec3(0.0);
  im.after = 0.0;
  im.after_step = 0.0;
  return im;
}

/* Whether the corner's direction belongs to this image (the first corner offered leads it). */
bool shows(inout Image im, vec3 dir, float tolerance)
{
  if (!im.led) {
    im.led = true;
    im.lead = dir;
  }
  return distance(dir, im.lead) <= tolerance;
}

void add_corner(inout Image first, inout Image second, float w, vec3 A, vec3 step, float after, float after_step,
                vec3 eye, float tolerance)
{
  vec3 dir = normalize(A + step - eye);
  bool in_first = shows(first, dir, tolerance);
  if (!in_first && !shows(second, dir, tolerance)) {
    return;
  }
  Image im = in_first ? first : second;
  im.w += w;
  im.A += w * A;
  im.step += w * step;
  im.after += w * after;
  im.after_step += w * after_step;
  if (in_first) {
    first = im;
  }
  else {
    second = im;
  }
}

bool blended(Image first, Image second, float total, float min_share, out vec3 A, out float after)
{
  Image im = second.w > first.w ? second : first;
  A = vec3(0.0);
  after = 0.0;
  if (im.w < min_share * total || im.w <= 0.0) {
    return false;
  }
  /* half steps where every corner counts, whole ones over a subset (morph.py) */
  float half_step = im.w >= total * FULL_WEIGHT ? 0.5 : 1.0;
  A = (im.A + half_step * im.step) / im.w;
  after = (im.after + half_step * im.after_step) / im.w;
  return true;
}

/* Where the eye's camera draws the point: on the eye's ray through A, at the path length. */
vec3 virtual_point(vec3 eye, vec3 A, float after)
{
  vec3 to = A - eye;
  float dist = length(to);
  return eye + to * ((dist + after) / dist);
}
