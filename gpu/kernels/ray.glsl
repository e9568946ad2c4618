// Ray generation: the primary ray of shared/conventions.md, formed in double and then re-based
// for float traversal.
//
// The float ray's origin is not the eye but the point of the ray's line nearest the re-basing
// origin (the scene's centre), kept within the part of the line inside the scene's box: the same
// point on every worker, so every worker tests a triangle against the same float ray and gets
// the same t, which is what lets a cluster's frame equal one worker's bit for bit.
// Float then carries the line to a precision relative to the scene's size, not to the eye's
// distance: a telephoto view from far away (hard/stadium.cams' stadium_tele, 100 units away
// with a 0.01 degree field) has pixels 3e-7 rad apart, and an eye rounded to float at 100 units
// would shift them by a fifth of a pixel. Ray parameters are measured from that origin, so hits
// between the eye and it have negative t. Z is refined in double (hit_distance in
// single_pass.frag).

struct PrimaryRay {
  dvec3 exact_direction;  // the conventions' unit direction, double
  vec3 origin;        // re-based, float
  vec3 direction;     // unit length in double, then rounded
  double t_base;      // distance from the eye to `origin` along the ray
  // The window: hits count with t in [t_min, t_max] (relative to `origin`), t_min itself
  // excluded where the previous cell's window ended there (ray passing).
  float t_min;
  float t_max;
  bool t_min_excluded;
  // The float t of a hit is within a few float spacings of the scene's size of the exact one;
  // `margin` is far above that: the walk covers the window widened by it, and stops only once
  // its best hit is `margin` before the cell it is in ends (see cast_visit_listed_cell).
  float margin;
  bool eye_in_scene;  // the ray starts at the eye: hits must also have t_base + t > 0
};

layout(binding = SC_TEXTURE_RAY_SOURCES) uniform usampler2D ray_sources;

// Below this a direction component is treated as zero (never divided by).
const double kDirectionEpsilon = 1e-200LF;
const double kFarAway = 1e300LF;

// Clips [t0, t1] to the closed box; false where nothing is left. Axes the ray runs parallel to
// are tested by position, never divided by. `precise`: a cell's exit computed by the cell
// itself and by the next cell (from SC_SSBO_CELLS) must be the same double, and the CPU's
// routing (scene/ray_routing.h) does the same arithmetic.
bool clip_to_box(dvec3 o, dvec3 d, dvec3 lo, dvec3 hi, inout double t0, inout double t1) {
  for (int k = 0; k < 3; ++k) {
    if (abs(d[k]) > kDirectionEpsilon) {
      precise double inverse = 1.0LF / d[k];
      precise double a = (lo[k] - o[k]) * inverse;
      precise double b = (hi[k] - o[k]) * inverse;
      t0 = max(t0, min(a, b));
      t1 = min(t1, max(a, b));
    } else if (o[k] < lo[k] || o[k] > hi[k]) {
      return false;
    }
  }
  return t0 <= t1;
}

// Where the ray leaves cluster cell `cell` (SC_SSBO_CELLS); kFarAway where it misses it.
double cell_exit(dvec3 eye, dvec3 d, uint cell) {
  double t0 = 0.0LF;
  double t1 = kFarAway;
  return clip_to_box(eye, d, cells[2u * cell].xyz, cells[2u * cell + 1u].xyz, t0, t1) ? t1
                                                                                      : kFarAway;
}

// False for a ray that this cast does not trace: it misses the scene, or (ray passing,
// sort-last) it is not named or misses this worker's cell. Pixel (x, y) has y = 0 at the top.
bool generate_primary_ray(uvec2 pixel, out PrimaryRay ray) {
  double s = frame.screen.x;
  double aspect = frame.screen.y;
  // The conventions' expressions in their order of evaluation.
  precise double px = (2.0LF * (double(pixel.x) + 0.5LF) / frame.screen.z - 1.0LF) * s * aspect;
  precise double py = (1.0LF - 2.0LF * (double(pixel.y) + 0.5LF) / frame.screen.w) * s;
  precise dvec3 v = frame.forward.xyz + px * frame.right.xyz + py * frame.up.xyz;
  precise dvec3 d = v / sqrt(v.x * v.x + v.y * v.y + v.z * v.z);
  dvec3 eye = frame.eye.xyz;

  double t_start = 0.0LF;
  double t_end = kFarAway;
  if (!clip_to_box(eye, d, frame.scene_lo.xyz, frame.scene_hi.xyz, t_start, t_end)) return false;
  // Box entry (double) and triangle hit (float Woop) disagree by a few float ulps for a face
  // lying in the box's own face (hard/cube.ply); grid_lo.w is a small fraction of the scene's
  // radius, far above that and far below any feature.
  double tolerance = double(frame.grid_lo.w);
  double window_min = t_start - tolerance;
  double window_max = t_end + tolerance;
  bool min_excluded = false;
  if (frame.cast_window.x != SC_CAST_WHOLE_RAY) {
    uint source = texelFetch(ray_sources, ivec2(pixel), 0).x;
    if (source == SC_RAY_NOT_CAST) return false;
    double cell_start = 0.0LF;
    double cell_end = kFarAway;
    if (!clip_to_box(eye, d, frame.cell_lo.xyz, frame.cell_hi.xyz, cell_start, cell_end)) {
      return false;
    }
    if (frame.cast_window.x == SC_CAST_SORT_LAST) {
      window_min = max(cell_start, t_start) - tolerance;
      window_max = min(cell_end, t_end) + tolerance;
    } else {
      // The thesis's rule: a ray is cast first by the cell where it enters the scene, then by
      // each cell it enters; a window ends where the ray leaves the cell, unless it leaves the
      // scene there, and the next one starts just past that same double.
      if (cell_end < t_end) window_max = cell_end;
      if (source != SC_RAY_FROM_EYE) {
        window_min = cell_exit(eye, d, source - 1u);
        min_excluded = true;
      }
    }
  }
  double t_base = clamp(-dot(eye, d), t_start, t_end);
  ray.exact_direction = d;
  ray.origin = vec3(eye + t_base * d);
  ray.direction = vec3(d);
  ray.t_base = t_base;
  ray.t_min = float(window_min - t_base);
  ray.t_max = float(window_max - t_base);
  ray.t_min_excluded = min_excluded;
  ray.margin = frame.grid_lo.w;
  ray.eye_in_scene = t_start <= 0.0LF;
  return true;
}
