#pragma once
// The multi-pass schedule of the thesis (section 3.1): one full-screen pass per stage, the ray
// state in the depth buffer, early-z culling of the rays a stage does not handle.
//
//   generate        creating -> traversing (every pixel; a ray that is out has its walk over)
//   advance misses  traversing, walk over, no hit -> out
//   repeat:
//     traverse      traversing: up to kStepsPerPass cells, intersecting the non-empty ones
//     advance hits  traversing, walk over, hit -> intersected
//     advance misses
//   until a traverse pass's occlusion query counts no ray, or the walks' bound of rounds
//   shade           intersected -> shaded: primid, Z, RGB
//
// Each traverse pass counts its rays (GL_SAMPLES_PASSED, ~free); after each round the count of
// the round kQueryLagRounds before is read, so the host never waits for the passes it just
// issued, and the cast stops once a count is zero; FrameStats::live_rays gets every round's.

#include <cstdint>
#include <map>
#include <vector>

#include "gpu/gl_objects.h"
#include "gpu/schedule.h"

namespace shardcast::gpu {

class MultiPassSchedule final : public FrameSchedule {
 public:
  // Cells a traverse pass visits at most: llvmpipe pays 6-15 ms per pass, so a pass must carry
  // many steps (measured on the 940k bunny at 1024^2, see render_bench).
  static constexpr int kStepsPerPass = 64;
  // A round's live-ray count is read this many rounds (of three passes) after it was issued.
  static constexpr int kQueryLagRounds = 1;


  // Needs the context current; `timer_queries` says whether GL_TIME_ELAPSED is available.
  explicit MultiPassSchedule(bool timer_queries);

  Schedule kind() const override { return Schedule::kMultiPass; }
  absl::Status prepare(const KernelVariant& variant) override;
  absl::Status cast(const KernelVariant& variant, const FrameTargets& targets,
                    int max_walk_cells, FrameStats& stats) override;

 private:
  struct Kernels {
    GlProgram generate;
    GlProgram traverse;
    GlProgram advance;
    GlProgram shade;
  };
  enum Stage { kGenerateStage, kTraverseStage, kAdvanceStage, kShadeStage, kStageCount };

  absl::Status resize_state(const FrameTargets& targets);
  // Draws one pass of `stage` at `depth` with `depth_func`, its time added to the stage's.
  void draw_pass(Stage stage, GLuint program, double depth, GLenum depth_func,
                 GLuint count_query);

  bool timer_queries_;
  std::map<KernelVariant, Kernels> kernels_;
  // The walk state (read by every stage after generation); the state depth buffer is the
  // frame's (FrameTargets::depth), which the Renderer fills with each ray's first state.
  GlTexture walk_cells_;
  GlTexture walk_hits_;
  std::uint32_t state_width_ = 0;
  std::uint32_t state_height_ = 0;
  GLuint attached_primid_ = 0;  // the frame targets the framebuffers have attached
  GlFramebuffer walk_framebuffer_;     // walk state + depth: generate, traverse
  GlFramebuffer advance_framebuffer_;  // depth only
  GlFramebuffer shade_framebuffer_;    // the frame's targets + depth
  std::vector<GlQuery> count_queries_;  // per round, reused across frames
  GlQuery hits_query_;
  // Per frame: each pass's timer query and stage, and each stage's CPU time.
  std::vector<GlQuery> time_queries_;
  std::vector<Stage> time_query_stages_;
  std::size_t time_queries_used_ = 0;
  double stage_cpu_ms_[kStageCount] = {};
};

}  // namespace shardcast::gpu
