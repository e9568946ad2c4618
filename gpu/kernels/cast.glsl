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

// The part of a listed cell's entries (begin .. end - 1) that the ray's stretch through the
// cell can hit, by the cell's split (layout.h). A stretch that stays two margins below the
// midplane cannot meet a triangle wholly above it within the stretch widened by a margin (the
// float ray and hit are far closer than a margin to the exact ones), and a hit on that
// triangle farther on lies in the later cell that lists it, where the walk finds it; likewise
// above.
void cast_split_entries(CastRay ray_cast, uint cell, float t_exit, inout uint begin,
                        inout uint end) {
  uint split = cell_split(cell);
  int k = int(SC_SPLIT_AXIS(split));
  if (k == int(SC_SPLIT_NONE)) return;
  uint below = SC_SPLIT_BELOW(split);
  uint both = SC_SPLIT_BOTH(split);
  precise float mid = 0.5 * (grid_plane(k, walk_cell[k]) + grid_plane(k, walk_cell[k] + 1));
  float x_enter = walk_origin[k] + walk_t_enter() * walk_direction[k];
  float x_exit = walk_origin[k] + t_exit * walk_direction[k];
  float gap = 2.0 * ray_cast.ray.margin;
  if (max(x_enter, x_exit) < mid - gap) {
    end = begin + below + both;
  } else if (min(x_enter, x_exit) > mid + gap) {
    begin += below;
  }
}

// A listed cell (entries begin .. end - 1): intersects what the ray can hit there into `best`,
// then steps on. False when the cast is over: the walk left the grid or the ray's interval,
// or `best` is final.
bool cast_visit_listed_cell(CastRay ray_cast, uint cell, uint begin, uint end, inout Hit best) {
  float t_exit = walk_t_exit();
  cast_split_entries(ray_cast, cell, t_exit, begin, end);
  intersect_cell(ray_cast.ray, ray_cast.sheared, begin, end, best);
  // Nothing in a later cell can be nearer, or tie: a triangle whose float t is at most
  // best.t has its exact hit at most a rounding error later, so within `margin` of this
  // cell's exit, in this cell or one already visited. The margin makes the answer the
  // nearest hit of the window whatever the grid, so one worker and a cluster agree.
  return !(best.t < t_exit - ray_cast.ray.margin) && walk_advance();
}

const int kCastListed = 0;  // the walk stands in a listed cell
const int kCastOver = 1;    // the walk is over
const int kCastPaused = 2;  // the budget ran out in an empty cell

// Takes the traversal's steps past empty cells, each one of `budget`, until the walk stands in
// a listed cell. Both schedules run these steps in a loop of their own, apart from the
// triangle loops: llvmpipe runs every statement of a loop body for all lanes, so with both in
// one body every empty cell also cost a masked triangle test (3D-DDA, the most steps, took
// twice as long).
int cast_reach_listed_cell(inout int budget, out uint cell, out uint begin, out uint end) {
  for (; budget > 0; --budget) {
    cell = walk_cell_index();
    begin = cell_offset(cell);
    end = cell_offset(cell + 1u);
    if (begin != end) return kCastListed;
    if (!walk_past_empty_cell(cell)) return kCastOver;
  }
  return kCastPaused;
}

// Casts on for at most `budget` cells, listed or empty; true when the cast is over (else it
// paused, its walk standing in the cell to resume at).
bool cast_walk(CastRay ray_cast, int budget, inout Hit best) {
  while (budget > 0) {
    uint cell, begin, end;
    int reached = cast_reach_listed_cell(budget, cell, begin, end);
    if (reached != kCastListed) return reached == kCastOver;
    --budget;
    if (!cast_visit_listed_cell(ray_cast, cell, begin, end, best)) return true;
  }
  return false;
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
