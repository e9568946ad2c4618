#pragma once
// What the master's units (server/master*.cpp) share beyond server/master.h: the plans that
// follow from its options. Internal to the master.

#include <algorithm>
#include <chrono>
#include <cstdint>

#include "gpu/upload_plan.h"
#include "scene/timing.h"
#include "server/cluster.h"

namespace shardcast::server::master_detail {

// `seconds` after `from`.
inline Clock::time_point after(Clock::time_point from, double seconds) {
  return from + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

// What a worker's budget holds, as `options` plan it.
inline gpu::WorkerMemory worker_memory(const ClusterOptions& options) {
  gpu::WorkerMemory memory;
  memory.budget = options.worker_memory;
  memory.frame_width = options.frame_width;
  memory.frame_height = options.frame_height;
  memory.multi_pass = std::any_of(
      options.warm.begin(), options.warm.end(),
      [](const gpu::FrameSettings& s) { return s.schedule == gpu::Schedule::kMultiPass; });
  memory.traversals = options.traversals;
  memory.grid.density = options.grid_density;
  return memory;
}

// The largest frame's targets, as the budget plans them.
inline std::uint64_t planned_frame_bytes(const ClusterOptions& options) {
  const gpu::WorkerMemory memory = worker_memory(options);
  return gpu::frame_bytes(
      memory.frame_width, memory.frame_height,
      memory.multi_pass ? gpu::Schedule::kMultiPass : gpu::Schedule::kSinglePass);
}

}  // namespace shardcast::server::master_detail
