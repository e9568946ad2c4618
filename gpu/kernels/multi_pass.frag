// The multi-pass schedule's stage kernels (the thesis's section 3.1), one per SC_STAGE, built
// from the same steps as the single-pass kernel (cast.glsl), so both give the same hits. The
// ray's state is its pixel's depth (SC_DEPTH_* in layout.h); its walk is the walk-state targets:
// the walk's state (walk_state: a grid walk's cell, a bvh walk's node and trail), which is all a
// walk needs to resume (walk_resume), and the best hit so far. The
// rest of a ray (its double-precision generation, the walk's set-up) is recomputed each pass:
// cheaper on llvmpipe than carrying it through more targets.
//
// Stage kernels never write gl_FragDepth, which would turn early-z culling off: a pass's quad
// has the depth of the state it moves its rays to, and a ray that must keep its state
// discards (llvmpipe keeps culling with discard).

#define SC_STAGE_GENERATE 0
#define SC_STAGE_TRAVERSE 1
#define SC_STAGE_ADVANCE 2
#define SC_STAGE_SHADE 3

layout(binding = SC_TEXTURE_WALK_CELLS) uniform usampler2D walk_cells;
layout(binding = SC_TEXTURE_WALK_HITS) uniform sampler2D walk_hits;

Hit stored_hit(uvec4 cell_state, float best_t) {
  uint triangle = cell_state.w;
  if (triangle == SC_NO_TRIANGLE) return no_hit();
  return Hit(best_t, triangle_id(triangle), triangle);
}

#if SC_STAGE == SC_STAGE_GENERATE || SC_STAGE == SC_STAGE_TRAVERSE
layout(location = 0) out uvec4 out_walk_cell;
layout(location = 1) out float out_walk_hit;

void store_walk(bool over, Hit best) {
  out_walk_cell = uvec4(over ? uvec3(SC_WALK_OVER) : walk_state(),
                        best.id == 0xFFFFFFFFu ? SC_NO_TRIANGLE : best.triangle);
  out_walk_hit = best.t;
}
#endif

#if SC_STAGE == SC_STAGE_GENERATE
// Ray generator: creating -> traversing, every pixel (drawn at SC_DEPTH_TRAVERSING). A ray that
// is out starts with its walk over and no hit; the advance pass then moves it out.
void main() {
  CastRay ray_cast;
  store_walk(!cast_begin(uvec2(gl_FragCoord.xy), false, ray_cast), no_hit());
}

#elif SC_STAGE == SC_STAGE_TRAVERSE
// Traverser and intersector: up to `steps` cells of the walk (drawn at SC_DEPTH_TRAVERSING with
// GL_EQUAL and no depth writes: the ray stays traversing). A ray at a non-empty cell is
// intersecting; it is intersected in the same pass, as a separate pass per non-empty cell would
// cost a pass per cell. The walk state is read and written at this fragment's own pixel only,
// the feedback that glTextureBarrier between passes makes defined.
layout(location = SC_UNIFORM_STEPS) uniform int steps;

void main() {
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  uvec4 cell_state = texelFetch(walk_cells, pixel, 0);
  Hit best = stored_hit(cell_state, texelFetch(walk_hits, pixel, 0).x);
  bool over = cell_state.x == SC_WALK_OVER;
  CastRay ray_cast;
  if (!over) {
    // The generator's walk started, so this one sets up the same.
    cast_begin(uvec2(pixel), true, ray_cast);
    walk_resume(cell_state.xyz);
    over = cast_walk(ray_cast, steps, best);
  }
  store_walk(over, best);
}

#elif SC_STAGE == SC_STAGE_ADVANCE
// Moves the traversing rays whose walk is over on: those with a hit to intersected (drawn at
// SC_DEPTH_INTERSECTED), or those without to out (drawn at SC_DEPTH_OUT). No colour output.
layout(location = SC_UNIFORM_ADVANCE_HITS) uniform bool advance_hits;

void main() {
  uvec4 cell_state = texelFetch(walk_cells, ivec2(gl_FragCoord.xy), 0);
  bool over = cell_state.x == SC_WALK_OVER;
  bool hit = cell_state.w != SC_NO_TRIANGLE;
  if (!over || hit != advance_hits) discard;
}

#elif SC_STAGE == SC_STAGE_SHADE
// Shader: intersected -> shaded (drawn at SC_DEPTH_SHADED, which out rays are below). Writes
// the frame's targets, cleared to the miss values.
layout(location = 0) out uint out_primid;
layout(location = 1) out float out_z;
layout(location = 2) out vec4 out_color;
layout(location = 3) out float out_t;

void main() {
  ivec2 pixel = ivec2(gl_FragCoord.xy);
  uvec4 cell_state = texelFetch(walk_cells, pixel, 0);
  // A ray still traversing (only past the guard on the passes) has no final hit.
  if (cell_state.x != SC_WALK_OVER || cell_state.w == SC_NO_TRIANGLE) discard;
  Hit best = stored_hit(cell_state, texelFetch(walk_hits, pixel, 0).x);
  CastRay ray_cast;
  cast_begin(uvec2(pixel), true, ray_cast);
  ShadedHit shaded = cast_shade(ray_cast, best);
  out_primid = shaded.primid;
  out_z = shaded.z;
  out_color = shaded.color;
  out_t = best.t;
}
#endif
