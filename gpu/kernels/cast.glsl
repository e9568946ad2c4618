// The steps of a cast that both schedules take, so that they give the same hits by
// construction: the single-pass kernel runs them in one loop, the multi-pass stage kernels one
// stage per pass. The walk comes before, one of two with the same functions: the grid walk of
// the thesis's traversals (walk.glsl) or the hierarchy's (bvh.glsl).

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

// A pixel's whole cast in one loop, as both single-pass entry points run it (single_pass.frag,
// compute.comp): false for a ray that is out (nothing to write). `cut_short` where the driver's
// loop limit ended the walk (walk_cut_short, intersect.glsl); else `best` is the window's
// nearest hit, or none. frame.grid_resolution.w bounds the walk's steps
// (GpuScene::max_walk_steps); the bound only guards the driver against a loop that the walk's
// rules already end, so a walk left unended was cut short by the driver too.
bool cast_in_one_loop(uvec2 pixel, out CastRay ray_cast, out Hit best, out bool cut_short) {
  best = no_hit();
  cut_short = false;
  if (!cast_begin(pixel, false, ray_cast)) return false;
  bool over = cast_walk(ray_cast, frame.grid_resolution.w, best);
  cut_short = !over || walk_cut_short;
  return true;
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
