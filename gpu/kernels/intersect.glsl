// The watertight ray/triangle test of Woop, Benthin and Wald (JCGT 2013) in float, with the
// refinements of the float64 reference (scene/bvh.h), so that the two agree wherever float can:
//  - corners arrive in canonical (lexicographic) order, uploaded so by the host, and each
//    undirected edge is evaluated from its lower to its higher corner (a -> c enters negated,
//    which is exact): a shared edge gives bit-identical edge functions in both triangles, and a
//    duplicate face (identical, rotated, reversed) gives exactly its original's t;
//  - t on an edge depends on that edge's corners alone, at a vertex it is the vertex's depth:
//    every triangle meeting there agrees on it, so such ties are real ties, decided by id.
//  - where float cannot decide, double does: the float ray (re-based, gpu/kernels/ray.glsl) is
//    off the conventions' ray by a few float spacings at the scene's scale, so an edge function
//    within its error bound (kEdgeErrorBound; the bound depends only on the edge's two corners
//    and the ray, so both triangles of an edge agree on it) sends the triangle to the float64
//    test of the reference, on the double ray, with the triangle's exact corners. On a shared
//    edge a certain float sign is the exact sign, so mixing the two stays watertight; what
//    double decides, it decides as the reference does (a wall's diagonal 1000 units behind a
//    telephoto target, hard/stadium.cams; near-coplanar rays on hard/grid_tilted.ply).
// `precise` keeps the compiler from fusing or reordering what must round the same everywhere.

struct ShearedRay {
  vec3 origin;
  float scale;  // the origin's L1 size: the ray's share of S in edge_is_certain
  int kx;
  int ky;
  int kz;
  float sx;
  float sy;
  float sz;
};

ShearedRay shear_ray(vec3 origin, vec3 direction) {
  vec3 m = abs(direction);
  int kz = m.x >= m.y ? (m.x >= m.z ? 0 : 2) : (m.y >= m.z ? 1 : 2);
  int kx = (kz + 1) % 3;
  int ky = (kx + 1) % 3;
  if (direction[kz] < 0.0) {
    int swap = kx;
    kx = ky;
    ky = swap;
  }
  ShearedRay ray;
  ray.origin = origin;
  ray.scale = abs(origin.x) + abs(origin.y) + abs(origin.z);
  ray.kx = kx;
  ray.ky = ky;
  ray.kz = kz;
  precise float sx = direction[kx] / direction[kz];
  precise float sy = direction[ky] / direction[kz];
  precise float sz = 1.0 / direction[kz];
  ray.sx = sx;
  ray.sy = sy;
  ray.sz = sz;
  return ray;
}

// A corner in the sheared frame: (x, y) in the projection plane, z its depth along the ray.
vec3 project_corner(ShearedRay ray, vec3 p) {
  precise vec3 a = p - ray.origin;
  precise float x = a[ray.kx] - ray.sx * a[ray.kz];
  precise float y = a[ray.ky] - ray.sy * a[ray.kz];
  precise float z = ray.sz * a[ray.kz];
  return vec3(x, y, z);
}

// The 2D edge function of the directed edge p -> q at the origin. An exact 0 is within the
// error bound below, so the paper's higher-precision fallback is the double test.
float edge_function(vec3 p, vec3 q) {
  precise float qx_py = q.x * p.y;
  precise float qy_px = q.y * p.x;
  precise float e = qx_py - qy_px;
  return e;
}

// An edge function within this bound may have the wrong sign in float. The projected corners
// carry an absolute error (the float ray's offset from the double one, and the projection's
// rounding) of at most 2^-21 of S = ray scale + the corners' largest magnitude (L1, 3D); the
// edge function p.x q.y - p.y q.x turns it into at most 2^-21 S (|p.xy| + |q.xy|) to first
// order (the products' own rounding, 2^-23 |p.xy| |q.xy|, is below that), plus a second-order
// (2^-21 S)^2. The bound is four times that, with the second-order term far larger than
// needed: kEdgeErrorBound S (|p.xy| + |q.xy| + kEdgeErrorFloor S). The projected sizes, not
// the 3D ones, are what makes it tight: the 3D ones include the depth, ~S, so they sent every
// triangle within about a pixel of the ray on a finely tessellated mesh to the double test.
const float kEdgeErrorBound = 1.9073486e-6;  // 2^-19
const float kEdgeErrorFloor = 1.9073486e-6;  // 2^-19

bool edge_is_certain(float e, vec3 p, vec3 q, float ray_scale) {
  float p_size = abs(p.x) + abs(p.y) + abs(p.z);
  float q_size = abs(q.x) + abs(q.y) + abs(q.z);
  float scale = ray_scale + max(p_size, q_size);
  float projected = abs(p.x) + abs(p.y) + abs(q.x) + abs(q.y);
  return abs(e) > kEdgeErrorBound * scale * (projected + kEdgeErrorFloor * scale);
}

const int kMiss = 0;
const int kHit = 1;
const int kUncertain = 2;

// The projected corners of a triangle and its three edge functions: the weights of a, b, c
// before the division by their sum.
struct EdgeFunctions {
  vec3 pa;
  vec3 pb;
  vec3 pc;
  vec3 uvw;
  bvec3 certain;
};

EdgeFunctions edge_functions(ShearedRay ray, vec3 a, vec3 b, vec3 c) {
  EdgeFunctions e;
  e.pa = project_corner(ray, a);
  e.pb = project_corner(ray, b);
  e.pc = project_corner(ray, c);
  e.uvw = vec3(edge_function(e.pb, e.pc), -edge_function(e.pa, e.pc), edge_function(e.pa, e.pb));
  e.certain = bvec3(edge_is_certain(e.uvw.x, e.pb, e.pc, ray.scale),
                    edge_is_certain(e.uvw.y, e.pa, e.pc, ray.scale),
                    edge_is_certain(e.uvw.z, e.pa, e.pb, ray.scale));
  return e;
}

// The test on corners in canonical order. kHit with t (in the ray's units, may be negative:
// the caller bounds it); kMiss for a miss or a ray in the triangle's plane; kUncertain where
// an edge function is within its error bound and the certain ones do not already make it a
// miss. The weights are not formed here: only the nearest hit needs them (hit_weights), and
// llvmpipe runs every branch for every triangle tested, so each division here costs them all.
int intersect_triangle(ShearedRay ray, vec3 a, vec3 b, vec3 c, out float t) {
  EdgeFunctions e = edge_functions(ray, a, b, c);
  float u = e.uvw.x, v = e.uvw.y, w = e.uvw.z;
  t = 0.0;
  // A certain sign is the exact one, so two certain edges of opposite signs are a miss whatever
  // the third edge is. Most uncertain edges belong to triangles the ray misses by far: an edge
  // function is the ray's distance from the edge's line, not its segment, and the bound grows
  // with the corners' distance from the ray. Asked first, this leaves 0.6 % of the 0.94M-triangle
  // bunny's rays with an uncertain triangle at 1024^2 instead of 5 %, and the double loop below
  // runs for far fewer blocks of pixels.
  bool certainly_negative = any(bvec3(e.certain.x && u < 0.0, e.certain.y && v < 0.0,
                                      e.certain.z && w < 0.0));
  bool certainly_positive = any(bvec3(e.certain.x && u > 0.0, e.certain.y && v > 0.0,
                                      e.certain.z && w > 0.0));
  if (certainly_negative && certainly_positive) return kMiss;
  if (!all(e.certain)) return kUncertain;
  // Both windings are hits: inside means no two edge functions of opposite sign.
  if ((u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0)) return kMiss;
  precise float det = u + v + w;
  if (det == 0.0) return kMiss;
  // At a vertex (two zeros) t is the vertex's depth. On an edge p -> q (one zero) it is where
  // the ray crosses the edge, from p and q alone: p.z + (p.x / dx) (q.z - p.z), or with y.
  // Inside, it is the corners' depths weighted. llvmpipe computes every case, so the edge's
  // and the inside's ratio share one division.
  int zeros = int(u == 0.0) + int(v == 0.0) + int(w == 0.0);
  vec3 p = u == 0.0 ? e.pb : e.pa;
  vec3 q = u == 0.0 || v == 0.0 ? e.pc : e.pb;
  precise float dx = p.x - q.x;
  precise float dy = p.y - q.y;
  bool along_x = abs(dx) >= abs(dy);
  precise float inside_numerator = v * (e.pb.z - e.pa.z) + w * (e.pc.z - e.pa.z);
  bool on_edge = zeros == 1;
  precise float ratio = (on_edge ? (along_x ? p.x : p.y) : inside_numerator) /
                        (on_edge ? (along_x ? dx : dy) : det);
  precise float edge_t = p.z + ratio * (q.z - p.z);
  precise float inside_t = e.pa.z + ratio;
  float vertex_t = u != 0.0 ? e.pa.z : (v != 0.0 ? e.pb.z : e.pc.z);
  t = zeros == 2 ? vertex_t : (on_edge ? edge_t : inside_t);
  return kHit;
}

// The float64 test of scene/bvh.cpp, step for step, on the conventions' ray from the eye.
struct ExactRay {
  dvec3 origin;
  int kx;
  int ky;
  int kz;
  double sx;
  double sy;
  double sz;
};

ExactRay exact_ray(dvec3 origin, dvec3 direction) {
  dvec3 m = abs(direction);
  int kz = m.x >= m.y ? (m.x >= m.z ? 0 : 2) : (m.y >= m.z ? 1 : 2);
  int kx = (kz + 1) % 3;
  int ky = (kx + 1) % 3;
  if (direction[kz] < 0.0LF) {
    int swap = kx;
    kx = ky;
    ky = swap;
  }
  return ExactRay(origin, kx, ky, kz, direction[kx] / direction[kz],
                  direction[ky] / direction[kz], 1.0LF / direction[kz]);
}

dvec3 project_corner_exact(ExactRay ray, dvec3 p) {
  precise dvec3 a = p - ray.origin;
  precise double x = a[ray.kx] - ray.sx * a[ray.kz];
  precise double y = a[ray.ky] - ray.sy * a[ray.kz];
  precise double z = ray.sz * a[ray.kz];
  return dvec3(x, y, z);
}

// a*b - c*d, where it rounds to 0 recomputed from the products' exact rounding errors.
double difference_of_products(double a, double b, double c, double d) {
  precise double ab = a * b;
  precise double cd = c * d;
  precise double difference = ab - cd;
  if (difference != 0.0LF) return difference;
  precise double exact = fma(a, b, -ab) - fma(c, d, -cd);
  return exact;
}

double edge_function_exact(dvec3 p, dvec3 q) { return difference_of_products(q.x, p.y, q.y, p.x); }

double edge_depth_exact(dvec3 p, dvec3 q) {
  precise double dx = p.x - q.x;
  precise double dy = p.y - q.y;
  precise double along = abs(dx) >= abs(dy) ? p.x / dx : p.y / dy;
  precise double t = p.z + along * (q.z - p.z);
  return t;
}

// kHit with t measured from the eye (t > 0, as the reference), or kMiss.
int intersect_triangle_exact(ExactRay ray, dvec3 a, dvec3 b, dvec3 c, out double t,
                             out vec3 weights) {
  dvec3 pa = project_corner_exact(ray, a);
  dvec3 pb = project_corner_exact(ray, b);
  dvec3 pc = project_corner_exact(ray, c);
  double u = edge_function_exact(pb, pc);
  double v = -edge_function_exact(pa, pc);
  double w = edge_function_exact(pa, pb);
  t = 0.0LF;
  weights = vec3(0.0);
  if ((u < 0.0LF || v < 0.0LF || w < 0.0LF) && (u > 0.0LF || v > 0.0LF || w > 0.0LF)) {
    return kMiss;
  }
  precise double det = u + v + w;
  if (det == 0.0LF) return kMiss;
  int zeros = int(u == 0.0LF) + int(v == 0.0LF) + int(w == 0.0LF);
  if (zeros == 2) {
    t = u != 0.0LF ? pa.z : (v != 0.0LF ? pb.z : pc.z);
  } else if (zeros == 1) {
    t = u == 0.0LF ? edge_depth_exact(pb, pc)
                   : (v == 0.0LF ? edge_depth_exact(pa, pc) : edge_depth_exact(pa, pb));
  } else {
    precise double inside = pa.z + (v * (pb.z - pa.z) + w * (pc.z - pa.z)) / det;
    t = inside;
  }
  if (!(t > 0.0LF)) return kMiss;
  weights = vec3(dvec3(u, v, w) / det);
  return kHit;
}

// The nearest hit so far; ties at equal t go to the lower global id.
struct Hit {
  float t;
  uint id;
  uint triangle;  // its entry in the grid's lists (scene_data.glsl)
};

Hit no_hit() { return Hit(infinity(), 0xFFFFFFFFu, 0u); }

// Tests every triangle listed in grid cell `cell` and keeps the nearest acceptable hit in
// `best`: t within the ray's window (gpu/kernels/ray.glsl), and in front of the eye. Whether a hit lies inside this grid cell is not asked: a triangle listed here whose
// hit lies in a later cell is a valid candidate that the walk keeps until it reaches that
// cell (the caller stops only once best.t <= the cell's t_exit), and a hit whose float t lands
// a rounding error outside the one cell listing it is still found. The grid cells only order
// the search; the nearest acceptable hit among the visited cells is the answer.
// Keeps hit (t, triangle) in `best` if it is acceptable and nearer, or as near with a lower id:
// a total order, so the order triangles are tested in does not matter.
void keep_nearest(PrimaryRay ray, float t, uint triangle, uint id, inout Hit best) {
  if (!(ray.t_min_excluded ? t > ray.t_min : t >= ray.t_min) || !(t <= ray.t_max)) return;
  if (!(t < best.t || (t == best.t && id < best.id))) return;
  // t_min = 0, exclusive, as in the reference: a triangle through the eye is not seen.
  if (ray.eye_in_scene && !(ray.t_base + double(t) > 0.0LF)) return;
  best = Hit(t, id, triangle);
}

// Set where a loop of the cast ended before its condition did. llvmpipe gives a shader
// invocation one count of loop iterations, LP_MAX_TGSI_LOOP_ITERATIONS (65535) for all its loops
// together, and ends every loop once it is spent, silently; a walk that long (a single-pass walk
// through a crowded hierarchy) would end short of its nearest hit. The single-pass kernel
// reports such a ray, and the frame is cast again in passes, each far below the count.
bool walk_cut_short = false;

// What a walk did, counted only in the counting variant (SC_COUNTERS, Renderer::count_walks),
// so every other kernel is the same code: x the walk's steps (boxes tested by the hierarchy,
// cells stepped through by the grid walks), y leaves or listed cells visited, z triangle tests.
#ifdef SC_COUNTERS
uvec3 walk_counts = uvec3(0u);
#define SC_COUNT(field, n) walk_counts.field += (n)
#else
#define SC_COUNT(field, n)
#endif

// Tests list entries begin .. end - 1, one grid cell's or one leaf's triangles.
void intersect_cell(PrimaryRay ray, ShearedRay sheared, uint begin, uint end, inout Hit best) {
  bool uncertain = false;
  uint entry = begin;
  for (; entry < end; ++entry) {
    uvec4 texel = triangle_texel(entry);
    float t;
    int result = intersect_triangle(sheared, vertex_position(texel.x), vertex_position(texel.y),
                                    vertex_position(texel.z), t);
    uncertain = uncertain || result == kUncertain;
    if (result == kHit) keep_nearest(ray, t, entry, texel.w, best);
  }
  walk_cut_short = walk_cut_short || entry < end;
  SC_COUNT(z, entry - begin);
  // The triangles float could not decide, in a loop of their own: llvmpipe runs every branch
  // of a loop body for all lanes, so the double test inside the loop above would cost every
  // triangle of every cell; here it costs a cell one pass, and only the rare rays with an
  // uncertain triangle loop over the cell again.
  if (uncertain) {
    // Formed here, not per ray: three double divisions.
    ExactRay exact = exact_ray(frame.eye.xyz, ray.exact_direction);
    for (entry = begin; entry < end; ++entry) {
      uvec4 texel = triangle_texel(entry);
      vec3 a = vertex_position(texel.x);
      vec3 b = vertex_position(texel.y);
      vec3 c = vertex_position(texel.z);
      float t;
      if (intersect_triangle(sheared, a, b, c, t) != kUncertain) continue;
      double exact_t;
      vec3 weights;
      if (intersect_triangle_exact(exact, dvec3(a), dvec3(b), dvec3(c), exact_t, weights) !=
          kHit) {
        continue;
      }
      keep_nearest(ray, float(exact_t - ray.t_base), entry, texel.w, best);
    }
    walk_cut_short = walk_cut_short || entry < end;
  }
}

// Z of the chosen hit: the double ray (the eye and the conventions' direction) against the
// triangle's plane, from its float corners, which are exact in double. The float t carries the
// float ray's error (a few float spacings at the scene's scale, across the ray), which a
// grazing hit multiplies by 1 / sin(angle) along it (hard/grid_tilted.ply); this does not.
// Where double finds no crossing (a ray in the plane), the float t stands.
float hit_distance(PrimaryRay ray, Hit hit) {
  uvec3 corners = triangle_corners(hit.triangle);
  dvec3 a = dvec3(vertex_position(corners.x));
  dvec3 normal = cross(dvec3(vertex_position(corners.y)) - a, dvec3(vertex_position(corners.z)) - a);
  double along = dot(normal, ray.exact_direction);
  double float_z = ray.t_base + double(hit.t);
  if (along == 0.0LF) return float(float_z);
  double z = dot(normal, a - frame.eye.xyz) / along;
  // Near-coplanar hits move Z by a few percent; a crossing much farther away (a plane the
  // double ray meets far outside the triangle) keeps the float value.
  return z > 0.0LF && abs(z - float_z) <= 0.25LF * abs(float_z) ? float(z) : float(float_z);
}

// The barycentric weights of the chosen hit's canonical corners, as the test that accepted it
// forms them: float where its edge functions are all certain, else the double test's.
vec3 hit_weights(PrimaryRay ray, ShearedRay sheared, Hit hit) {
  uvec3 corners = triangle_corners(hit.triangle);
  vec3 a = vertex_position(corners.x);
  vec3 b = vertex_position(corners.y);
  vec3 c = vertex_position(corners.z);
  EdgeFunctions e = edge_functions(sheared, a, b, c);
  if (all(e.certain)) return e.uvw / (e.uvw.x + e.uvw.y + e.uvw.z);
  double t;
  vec3 weights;
  intersect_triangle_exact(exact_ray(frame.eye.xyz, ray.exact_direction), dvec3(a), dvec3(b),
                           dvec3(c), t, weights);
  return weights;
}

// What a cast carries besides the walk (the walk, walk.glsl or bvh.glsl, keeps that in globals).
struct CastRay {
  PrimaryRay ray;
  ShearedRay sheared;
};

CastRay cast_ray(PrimaryRay ray) {
  return CastRay(ray, shear_ray(ray.origin, ray.direction));
}
