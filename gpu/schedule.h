#pragma once
// The schedules that drive a frame's rays through the kernels' stages (gpu/frame_settings.h
// says what each does): the interface the Renderer casts through, and the per-frame figures
// they report.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "gpu/gl.h"
#include "gpu/kernels.h"

namespace shardcast::gpu {

// One stage's cost in a frame. gpu_ms comes from a GL_TIME_ELAPSED query (negative where the
// implementation has none; llvmpipe's stops when the draw is binned, before it is rasterized);
// cpu_ms is the wall time of the stage's calls up to its result.
struct StageTiming {
  std::string name;
  double gpu_ms = -1.0;
  double cpu_ms = 0.0;
};

struct FrameStats {
  std::vector<StageTiming> stages;
  double setup_ms = 0.0;     // uniforms, target, clears, bindings
  double readback_ms = 0.0;  // primid, Z and RGB back into the Frame
  double frame_ms = 0.0;     // the whole render call
  int passes = 0;
  std::vector<std::uint64_t> live_rays;  // multi-pass: the counts its occlusion queries saw
  std::uint64_t hits = 0;                // pixels that hit (an occlusion query)
  // Single-pass rays whose walk the driver's loop limit ended early (kernels/intersect.glsl);
  // the Renderer then casts the frame again in passes, and this stays the first cast's count.
  std::uint64_t walks_cut_short = 0;
  // Pixels whose ray the cast traced: the coverage pass's count (an occlusion query), else the
  // cast's rectangle (whole rays) or the sources that name a ray (ray passing, sort-last).
  std::uint64_t rays_cast = 0;
  std::uint64_t pixels = 0;
  double mrays_per_second() const {
    return frame_ms > 0.0 ? static_cast<double>(pixels) / (frame_ms * 1e3) : 0.0;
  }
};

// The frame's render targets, owned by the Renderer: primid (R32UI), Z (R32F), RGB (RGBA32F),
// the hit's t (R32F, the sort-last key), and the depth buffer (D32F) holding each ray's first
// state: SC_DEPTH_CREATING for a ray to cast, SC_DEPTH_OUT for one this cast leaves alone.
struct FrameTargets {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  GLuint primid = 0;
  GLuint z = 0;
  GLuint color = 0;
  GLuint t = 0;
  GLuint depth = 0;
};

// A schedule casts one frame whose state the Renderer has bound: the scene's buffers, the
// frame's uniform block, the ray sources, the vertex array, and the framebuffer with `targets`
// cleared to the miss values (the depth to the rays' first states) and the viewport set;
// `max_walk_cells` bounds the cells of one ray's walk (the frame block's grid_resolution.w). It
// writes every pixel that hits and fills the stats' stages, passes, live rays and hits, and leaves
// the depth test off and the Renderer's framebuffer bound.
class FrameSchedule {
 public:
  virtual ~FrameSchedule() = default;
  virtual Schedule kind() const = 0;
  // Builds (once, then cached) what `variant` needs; the first draw still JITs on some drivers
  // (llvmpipe), which Renderer::warm pays with a one-pixel frame.
  virtual absl::Status prepare(const KernelVariant& variant) = 0;
  virtual absl::Status cast(const KernelVariant& variant, const FrameTargets& targets,
                            int max_walk_cells, FrameStats& stats) = 0;
};

}  // namespace shardcast::gpu
