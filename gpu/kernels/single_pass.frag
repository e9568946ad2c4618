// The single-pass schedule: one loop per fragment from ray generation to shading (the thesis's
// Algorithm 2 without the passes). Targets are cleared to the miss values first (primid
// 0xFFFFFFFF, Z +inf, RGB 0), so a ray that is out or misses simply discards, and the
// occlusion query around the draw counts the hits.
//
// gl_FragCoord.y counts from GL's bottom row; the renderer reads row 0 back first, so image
// row y is written to GL row y: y = 0, the image's top row, is GL's row 0.

// The counter below is a store, and a fragment shader that stores is depth-tested after it runs
// unless it asks for the tests first: llvmpipe would then run the kernel for every ray the depth
// buffer leaves out (1.1-1.5x the frame, measured). The kernel writes no depth, so testing first
// changes nothing else; the occlusion query still counts only the fragments kept.
layout(early_fragment_tests) in;

layout(location = 0) out uint out_primid;
layout(location = 1) out float out_z;
layout(location = 2) out vec4 out_color;
layout(location = 3) out float out_t;  // the hit's t, the key the sort-last composite orders by
layout(std430, binding = SC_SSBO_WALKS_CUT_SHORT) buffer WalksCutShort {
  uint walks_cut_short;  // rays whose walk a loop limit ended early; the frame is cast again
};

void main() {
  CastRay ray_cast;
  Hit best;
  bool cut_short;
  if (!cast_in_one_loop(uvec2(gl_FragCoord.xy), ray_cast, best, cut_short)) discard;
  if (cut_short) {
    atomicAdd(walks_cut_short, 1u);
    discard;
  }
#ifdef SC_COUNTERS
  // A ray that misses writes its counts too, and the miss values it would have kept.
  if (best.id == 0xFFFFFFFFu) {
    out_primid = best.id;
    out_z = infinity();
    out_color = vec4(walk_counts, 1.0);
    out_t = infinity();
    return;
  }
#else
  if (best.id == 0xFFFFFFFFu) discard;
#endif
  ShadedHit shaded = cast_shade(ray_cast, best);
  out_primid = shaded.primid;
  out_z = shaded.z;
  out_color = shaded.color;
  out_t = best.t;
#ifdef SC_COUNTERS
  out_color = vec4(walk_counts, 1.0);  // in place of the shade: primid, Z and t are the frame's
#endif
}
