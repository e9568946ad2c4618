// The steps of a cast that both schedules take, so that they give the same hits by
// construction: the single-pass kernel runs them in one loop, the multi-pass stage kernels one
// stage per pass.

// What a cast carries besides the walk (walk.glsl keeps that in globals).
struct CastRay {
  PrimaryRay ray;
  ShearedRay sheared;
};

CastRay cast_ray(PrimaryRay ray) {
  return CastRay(ray, shear_ray(ray.origin, ray.direction));
}

// Generates pixel's ray and sets up its walk; false for a ray that is out (it misses the scene,
// starts outside this worker's cell or misses the grid). With `resume` false the walk starts at
// its first cell; with it true only the walk's set-up is repeated, for walk_resume.
bool cast_begin(uvec2 pixel, bool resume, out CastRay ray_cast) {
  PrimaryRay ray;
  if (!generate_primary_ray(pixel, ray)) return false;
  float t_min = ray.t_min - ray.margin;
  float t_max = ray.t_max + ray.margin;
  if (!(resume ? walk_setup(ray.origin, ray.direction, t_min, t_max)
               : walk_start(ray.origin, ray.direction, t_min, t_max))) {
    return false;
  }
  ray_cast = cast_ray(ray);
  return true;
}

// One cell of the walk: intersects a non-empty cell's triangles into `best`, or takes the
// traversal's step past an empty one. False when the cast is over: the walk left the grid or
// the ray's interval, or `best` is final.
bool cast_visit_cell(CastRay ray_cast, inout Hit best) {
  uint cell = walk_cell_index();
  uint begin = cell_offset(cell);
  uint end = cell_offset(cell + 1u);
  if (begin != end) {
    intersect_cell(ray_cast.ray, ray_cast.sheared, begin, end, best);
    // Nothing in a later cell can be nearer, or tie: a triangle whose float t is at most
    // best.t has its exact hit at most a rounding error later, so within `margin` of this
    // cell's exit, in this cell or one already visited. The margin makes the answer the
    // nearest hit of the window whatever the grid, so one worker and a cluster agree.
    return !(best.t < walk_t_exit() - ray_cast.ray.margin) && walk_advance();
  }
  return walk_past_empty_cell(cell);
}

// The frame's outputs for a hit: primid, Z and the shaded colour.
struct ShadedHit {
  uint primid;
  float z;
  vec4 color;
};

ShadedHit cast_shade(CastRay ray_cast, Hit best) {
  return ShadedHit(best.id, hit_distance(ray_cast.ray, best),
                   vec4(shade_hit(best, hit_weights(ray_cast.ray, ray_cast.sheared, best),
                                  ray_cast.ray.direction), 1.0));
}
