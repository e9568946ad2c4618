// The single-pass cast from a compute shader (the compute entry point): the steps of
// single_pass.frag, one invocation a pixel of the cast's rectangle, writing the frame's targets
// as images. GPUs with little raster hardware may want it; on llvmpipe a compute invocation
// runs as a fragment does, without early-z, so a pixel reads its first state from the depth
// target (as the coverage pass or the ray sources left it) and leaves at once where early-z
// would have culled it.

layout(local_size_x = 8, local_size_y = 8) in;

layout(location = SC_UNIFORM_CAST_RECT) uniform uvec4 cast_rect;
layout(binding = SC_TEXTURE_FIRST_STATES) uniform sampler2D first_states;
layout(binding = SC_IMAGE_OUT_PRIMID, r32ui) writeonly uniform uimage2D out_primid;
layout(binding = SC_IMAGE_OUT_Z, r32f) writeonly uniform image2D out_z;
layout(binding = SC_IMAGE_OUT_COLOR, rgba32f) writeonly uniform image2D out_color;
layout(binding = SC_IMAGE_OUT_T, r32f) writeonly uniform image2D out_t;
layout(std430, binding = SC_SSBO_WALKS_CUT_SHORT) buffer CastCounts {
  uint walks_cut_short;  // as in single_pass.frag
  uint hits;             // the fragment kernel's occlusion query
};

void main() {
  uvec2 pixel = cast_rect.xy + gl_GlobalInvocationID.xy;
  if (pixel.x >= cast_rect.z || pixel.y >= cast_rect.w) return;
  // The fragment kernel's depth test: its quad at SC_DEPTH_INTERSECTED, GL_LESS.
  if (!(SC_DEPTH_INTERSECTED < texelFetch(first_states, ivec2(pixel), 0).x)) return;
  CastRay ray_cast;
  Hit best;
  bool cut_short;
  if (!cast_in_one_loop(pixel, ray_cast, best, cut_short)) return;
  if (cut_short) {
    atomicAdd(walks_cut_short, 1u);
    return;
  }
  if (best.id == 0xFFFFFFFFu) return;
  atomicAdd(hits, 1u);
  ShadedHit shaded = cast_shade(ray_cast, best);
  ivec2 at = ivec2(pixel);
  imageStore(out_primid, at, uvec4(shaded.primid));
  imageStore(out_z, at, vec4(shaded.z));
  imageStore(out_color, at, shaded.color);
  imageStore(out_t, at, vec4(best.t));
}
