#pragma once
// What a frame is cast with: the grid traversal (scene/empty_space.h) and the schedule of the
// kernels' stages. Plain values without GL, so that the master, the service and the clients
// name and send them without linking the caster.
//
// A schedule is how a frame's rays are driven through the stages (ray generation, traversal,
// intersection, shading):
//  - single-pass: one loop per fragment from generation to shading (gpu/single_pass.h);
//  - multi-pass, as in the thesis: one pass per stage, the ray state in the depth buffer
//    (creating, traversing, intersecting, intersected, shaded, out), early-z culling of
//    finished rays, an occlusion query every k passes to count the live ones (gpu/multi_pass.h).
// Both build their kernels from the same GLSL parts (gpu/kernels.h), so both give the same
// primid buffer by construction.

#include <cstdint>
#include <string_view>

#include "absl/status/statusor.h"
#include "scene/empty_space.h"

namespace shardcast::gpu {

enum class Schedule : std::uint8_t { kMultiPass, kSinglePass };

std::string_view to_string(Schedule schedule);  // "multipass", "single"
// The inverse of to_string; InvalidArgument names the accepted spellings.
absl::StatusOr<Schedule> parse_schedule(std::string_view name);

struct FrameSettings {
  scene::Traversal traversal = scene::Traversal::kDda;
  Schedule schedule = Schedule::kSinglePass;

  friend bool operator==(const FrameSettings&, const FrameSettings&) = default;
};

}  // namespace shardcast::gpu
