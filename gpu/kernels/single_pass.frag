// The single-pass schedule: one loop per fragment from ray generation to shading (the thesis's
// Algorithm 2 without the passes). Targets are cleared to the miss values first (primid
// 0xFFFFFFFF, Z +inf, RGB 0), so a ray that is out or misses simply discards, and the
// occlusion query around the draw counts the hits.
//
// gl_FragCoord.y counts from GL's bottom row; the renderer reads row 0 back first, so image
// row y is written to GL row y: y = 0, the image's top row, is GL's row 0.

layout(location = 0) out uint out_primid;
layout(location = 1) out float out_z;
layout(location = 2) out vec4 out_color;
layout(location = 3) out float out_t;  // the hit's t, the key the sort-last composite orders by

void main() {
  CastRay ray_cast;
  if (!cast_begin(uvec2(gl_FragCoord.xy), false, ray_cast)) discard;
  Hit best = no_hit();
  // frame.grid_resolution.w bounds a walk's steps (GpuScene::max_walk_steps); the bound only
  // guards the driver against a loop that the walk's rules already end.
  cast_walk(ray_cast, frame.grid_resolution.w, best);
  if (best.id == 0xFFFFFFFFu) discard;
  ShadedHit shaded = cast_shade(ray_cast, best);
  out_primid = shaded.primid;
  out_z = shaded.z;
  out_color = shaded.color;
  out_t = best.t;
}
