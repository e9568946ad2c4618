#pragma once
// The single-pass schedule: one kernel run per pixel generates, traverses, intersects and shades
// its ray in one loop. Its entry point is the design card's fragment shader
// (kernels/single_pass.frag, one full-screen draw, early-z culling the rays not to cast) or a
// compute shader with the same steps (kernels/compute.comp, one dispatch over the cast's
// rectangle, the targets written as images), which GPUs with little raster hardware may want.
// Both count the rays whose walk the driver's loop limit cut short
// (FrameStats::walks_cut_short): the Renderer casts such a frame again in passes.

#include <map>

#include "gpu/gl_objects.h"
#include "gpu/schedule.h"

namespace shardcast::gpu {

class SinglePassSchedule final : public FrameSchedule {
 public:
  // Needs the context current; `timer_queries` says whether GL_TIME_ELAPSED is available;
  // `entry` is KernelEntry::kSinglePass (the fragment kernel) or kCompute.
  SinglePassSchedule(bool timer_queries, KernelEntry entry);

  Schedule kind() const override { return Schedule::kSinglePass; }
  absl::Status prepare(const KernelVariant& variant) override;
  absl::Status cast(const KernelVariant& variant, const FrameTargets& targets, int max_walk_cells,
                    FrameStats& stats) override;

 private:
  // The kernel's run: the draw or the dispatch; the hits, where an occlusion query counts them.
  void draw(GLuint program, GLuint64& hits);
  void dispatch(GLuint program, const FrameTargets& targets);

  bool timer_queries_;
  KernelEntry entry_;
  std::map<KernelVariant, GlProgram> programs_;
  GlQuery time_query_;
  GlQuery hits_query_;
  // SC_SSBO_WALKS_CUT_SHORT: the walks cut short, and the compute kernel's hits.
  GlBuffer counts_;
};

}  // namespace shardcast::gpu
