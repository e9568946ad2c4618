// The grid walk of scene/empty_space.h ("The traversal"), in float: the same events, the same
// order (t, then axis), the same skips, so that every traversal reports the same non-empty cells
// with the same [t_enter, t_exit] as 3D-DDA, bit for bit, and so the same primid buffer.
//
// Planes come from SC_SSBO_PLANES (the host rounds UniformGrid::plane to float once), so every
// crossing uses one value per plane, and a cell's faces are the planes shared with its
// neighbours. Nothing divides by a direction component below kMovingEpsilon: such an axis is
// "not moving" and never crosses a plane.
//
// The walk is one ray's state, kept in globals (one fragment casts one ray). It offers what the
// casts ask of a walk (walk_setup, walk_start, walk_state, walk_resume and, last, cast_walk), as
// bvh.glsl does for the hierarchy.

const int kAfterAllAxes = 3;
// A unit direction component below this moves the ray less than 1e-10 over 1e8 units.
const float kMovingEpsilon = 8.673617e-19;  // 2^-60

struct Event {
  float t;
  int axis;
};
bool event_taken_by(Event e, Event bound) {
  return e.t < bound.t || (e.t == bound.t && e.axis <= bound.axis);
}
bool event_earlier(Event a, Event b) { return a.t < b.t || (a.t == b.t && a.axis < b.axis); }

vec3 walk_origin;
vec3 walk_direction;
vec3 walk_inverse_direction;
ivec3 walk_step;
bvec3 walk_moving;
ivec3 walk_cell;
vec3 walk_next_t;
float walk_t_start;
float walk_t_end;

float grid_plane(int k, int i) {
  return planes[frame.plane_offset[k] + clamp(i, 0, frame.grid_resolution[k])];
}

float walk_crossing(int k, int plane) {
  precise float t = (grid_plane(k, plane) - walk_origin[k]) * walk_inverse_direction[k];
  return t;
}

// The plane through which a walk on axis k enters cell i, and the one `extent` cells ahead of
// the current cell through which it leaves a box.
int walk_entry_plane(int k, int i) { return walk_step[k] > 0 ? i : i + 1; }
int walk_far_plane(int k, int extent) {
  return walk_step[k] > 0 ? walk_cell[k] + extent : walk_cell[k] - extent + 1;
}

void walk_update_next(int k) {
  walk_next_t[k] = walk_moving[k]
                       ? walk_crossing(k, walk_step[k] > 0 ? walk_cell[k] + 1 : walk_cell[k])
                       : infinity();
}

Event walk_next_event() {
  Event next = Event(walk_next_t.x, 0);
  if (walk_next_t.y < next.t) next = Event(walk_next_t.y, 1);
  if (walk_next_t.z < next.t) next = Event(walk_next_t.z, 2);
  return next;
}

uint walk_cell_index() {
  return uint(walk_cell.x) +
         uint(frame.grid_resolution.x) *
             (uint(walk_cell.y) + uint(frame.grid_resolution.y) * uint(walk_cell.z));
}
float walk_t_exit() { return min(walk_t_end, walk_next_event().t); }
// Where the walk entered its cell: the last of the cell's entry planes it crossed (the event it
// took, to the bit), or its start.
float walk_t_enter() {
  float t = walk_t_start;
  for (int k = 0; k < 3; ++k) {
    if (walk_moving[k]) t = max(t, walk_crossing(k, walk_entry_plane(k, walk_cell[k])));
  }
  return t;
}

bool walk_taken(int k, int from, int count, Event bound) {
  return event_taken_by(
      Event(walk_crossing(k, walk_entry_plane(k, from + walk_step[k] * count)), k), bound);
}

// On moving axis k, walking from cell `from`: how many of the next `limit` cells are entered by
// events taken by `bound`: a guess from the position at bound.t, corrected against the events.
int walk_crossings(int k, int from, int limit, Event bound) {
  if (limit <= 0) return 0;
  float x = walk_origin[k] + bound.t * walk_direction[k];
  float guess_cell = floor((x - frame.grid_lo[k]) * frame.cells_per_unit[k]);
  float guess = walk_step[k] > 0 ? guess_cell - float(from) : float(from) - guess_cell;
  int m = guess >= float(limit) ? limit : (guess > 0.0 ? int(guess) : 0);
  while (m < limit && walk_taken(k, from, m + 1, bound)) ++m;
  while (m > 0 && !walk_taken(k, from, m, bound)) --m;
  return m;
}

// Sets up the walk of a ray and clips [t_min, t_max] to the grid; false if the ray misses it.
// Depends on the ray alone, so a multi-pass kernel repeats it to resume a walk.
bool walk_setup(vec3 origin, vec3 direction, float t_min, float t_max) {
  walk_origin = origin;
  walk_direction = direction;
  walk_t_start = t_min;
  walk_t_end = t_max;
  for (int k = 0; k < 3; ++k) {
    walk_step[k] = direction[k] < 0.0 ? -1 : 1;
    walk_moving[k] = abs(direction[k]) >= kMovingEpsilon;
    walk_inverse_direction[k] = walk_moving[k] ? 1.0 / direction[k] : 0.0;
    int n = frame.grid_resolution[k];
    if (walk_moving[k]) {
      float t0 = walk_crossing(k, 0);
      float t1 = walk_crossing(k, n);
      walk_t_start = max(walk_t_start, min(t0, t1));
      walk_t_end = min(walk_t_end, max(t0, t1));
    } else if (origin[k] < grid_plane(k, 0) || origin[k] > grid_plane(k, n)) {
      return false;
    }
  }
  return walk_t_start <= walk_t_end;
}

// Whether the walk's first cell on axis k lies at least m cells from `base` in direction
// `step`: on a moving axis, the plane into that cell is crossed by an event taken at the walk's
// start; on a non-moving one (step 1), that plane is at or below the origin (a ray in a plane
// belongs to the cell above).
bool walk_starts_past(int k, int base, int step, int m) {
  int cell = base + step * m;
  float plane = grid_plane(k, step > 0 ? cell : cell + 1);
  precise float t = (plane - walk_origin[k]) * walk_inverse_direction[k];
  return walk_moving[k] ? event_taken_by(Event(t, k), Event(walk_t_start, kAfterAllAxes))
                        : plane <= walk_origin[k];
}

// walk_setup, then the first cell; false if the ray misses the grid. Moving and non-moving
// axes share one guess and one pair of correction loops: llvmpipe runs every loop's body at
// least once, masked, so two pairs would cost every ray both.
bool walk_start(vec3 origin, vec3 direction, float t_min, float t_max) {
  if (!walk_setup(origin, direction, t_min, t_max)) return false;
  for (int k = 0; k < 3; ++k) {
    int n = frame.grid_resolution[k];
    bool moving = walk_moving[k];
    int step = moving ? walk_step[k] : 1;
    int base = step > 0 ? 0 : n - 1;
    float x = moving ? origin[k] + walk_t_start * direction[k] : origin[k];
    float guess_cell = floor((x - frame.grid_lo[k]) * frame.cells_per_unit[k]);
    float guess = step > 0 ? guess_cell - float(base) : float(base) - guess_cell;
    int limit = n - 1;
    int m = guess >= float(limit) ? limit : (guess > 0.0 ? int(guess) : 0);
    while (m < limit && walk_starts_past(k, base, step, m + 1)) ++m;
    while (m > 0 && !walk_starts_past(k, base, step, m)) --m;
    walk_cell[k] = base + step * m;
    walk_update_next(k);
  }
  return true;
}

// The walk's state for the multi-pass targets: its cell alone (each next crossing is a function
// of the cell), so a resumed walk takes the events it would have taken.
uvec3 walk_state() { return uvec3(walk_cell); }

// After walk_setup: continues a walk from its state.
void walk_resume(uvec3 state) {
  walk_cell = ivec3(state);
  for (int k = 0; k < 3; ++k) walk_update_next(k);
}

// The DDA step: takes the next event. False when the walk is over.
bool walk_advance() {
  Event next = walk_next_event();
  if (!(next.t < walk_t_end)) return false;
  int k = next.axis;
  walk_cell[k] += walk_step[k];
  if (walk_cell[k] < 0 || walk_cell[k] >= frame.grid_resolution[k]) return false;
  walk_update_next(k);
  return true;
}

// Skips the empty boxes anchored at the current cell with the given extents (each >= 1),
// leaving through the latest of their exits. False when the walk is over.
bool walk_skip(ivec3 boxes[3], int box_count) {
  Event best = Event(-infinity(), 0);
  ivec3 best_extent = ivec3(1);
  for (int b = 0; b < box_count; ++b) {
    ivec3 extent = ivec3(1);
    Event exit_event = Event(infinity(), kAfterAllAxes);
    for (int k = 0; k < 3; ++k) {
      int room = walk_step[k] > 0 ? frame.grid_resolution[k] - walk_cell[k] : walk_cell[k] + 1;
      extent[k] = min(boxes[b][k], room);
      if (!walk_moving[k]) continue;
      Event far_event = Event(walk_crossing(k, walk_far_plane(k, extent[k])), k);
      if (event_earlier(far_event, exit_event)) exit_event = far_event;
    }
    if (event_earlier(best, exit_event)) {
      best = exit_event;
      best_extent = extent;
    }
  }
  if (!(best.t < walk_t_end)) return false;
  for (int k = 0; k < 3; ++k) {
    if (!walk_moving[k] || k == best.axis) continue;
    walk_cell[k] += walk_step[k] * walk_crossings(k, walk_cell[k], best_extent[k] - 1, best);
  }
  int k = best.axis;
  walk_cell[k] += walk_step[k] * best_extent[k];
  if (walk_cell[k] < 0 || walk_cell[k] >= frame.grid_resolution[k]) return false;
  for (int j = 0; j < 3; ++j) walk_update_next(j);
  return true;
}

// In an empty cell: one step of the traversal compiled in (SC_TRAVERSAL). False when the walk
// is over.
bool walk_past_empty_cell(uint cell) {
#if SC_TRAVERSAL == SC_TRAVERSAL_DDA
  return walk_advance();
#else
  int octant = (walk_direction.x < 0.0 ? 1 : 0) | (walk_direction.y < 0.0 ? 2 : 0) |
               (walk_direction.z < 0.0 ? 4 : 0);
  ivec3 boxes[3];
  int box_count = 1;
#if SC_TRAVERSAL == SC_TRAVERSAL_PROXIMITY_CLOUDS
  boxes[0] = ivec3(int(empty_space_byte(cell)));
#elif SC_TRAVERSAL == SC_TRAVERSAL_ANISOTROPIC_CHESSBOARD
  boxes[0] = ivec3(int(empty_space_byte(8u * cell + uint(octant))));
#else
  uint e = empty_space[8u * cell + uint(octant)];  // r, e_x, e_y, e_z
  int r = int(e & 0xFFu);
  boxes[0] = ivec3(int((e >> 8u) & 0xFFu), r, r);
  boxes[1] = ivec3(r, int((e >> 16u) & 0xFFu), r);
  boxes[2] = ivec3(r, r, int(e >> 24u));
  box_count = 3;
#endif
  return walk_skip(boxes, box_count);
#endif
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
  SC_COUNT(y, 1u);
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
    SC_COUNT(x, 1u);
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
