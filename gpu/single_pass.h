#pragma once
// The single-pass schedule: one full-screen draw of kernels/single_pass.frag, which generates,
// traverses, intersects and shades each pixel's ray in one loop. It counts the rays whose walk
// the driver's loop limit cut short (FrameStats::walks_cut_short): the Renderer casts such a
// frame again in passes.

#include <map>

#include "gpu/gl_objects.h"
#include "gpu/schedule.h"

namespace shardcast::gpu {

class SinglePassSchedule final : public FrameSchedule {
 public:
  // Needs the context current; `timer_queries` says whether GL_TIME_ELAPSED is available.
  explicit SinglePassSchedule(bool timer_queries);

  Schedule kind() const override { return Schedule::kSinglePass; }
  absl::Status prepare(const KernelVariant& variant) override;
  absl::Status cast(const KernelVariant& variant, const FrameTargets& targets, int max_walk_cells,
                    FrameStats& stats) override;

 private:
  bool timer_queries_;
  std::map<KernelVariant, GlProgram> programs_;
  GlQuery time_query_;
  GlQuery hits_query_;
  GlBuffer walks_cut_short_;  // one uint (SC_SSBO_WALKS_CUT_SHORT)
};

}  // namespace shardcast::gpu
