#pragma once
// What a scene's upload and its frames will take, worked out on the CPU without GL: the
// re-basing origin and the margins every worker of a cluster agrees on, and the GPU bytes of a
// part and of a frame's render targets, which the master plans the cluster's size with before
// any worker reads its part. gpu/gpu_scene.cpp and gpu/renderer.cpp allocate what this counts.

#include <cstdint>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "scene/bounds.h"
#include "scene/empty_space.h"
#include "scene/grid.h"

namespace shardcast::gpu {

// The thesis's workers had 256 MB cards.
inline constexpr std::uint64_t kDefaultMemoryBudget = std::uint64_t{256} << 20;

// How far outside a ray's window a hit still counts, and the margin of every walk: a small
// fraction of the scene's radius (2^-16), far above float's rounding at the scene's size and
// far below any feature. A worker's grid covers its cell widened by twice this, so a cluster
// worker reads the triangles of its cell widened by cell_margin().
double hit_tolerance(const scene::Bounds3d& scene_box);
double cell_margin(const scene::Bounds3d& scene_box);
// The default re-basing origin of a scene box (see upload_plan.cpp); every worker of a cluster
// uses the one of the whole scene's box.
glm::dvec3 rebasing_origin(const scene::Bounds3d& scene_box);

// What GpuScene::upload would allocate for a part of `triangles` triangles and `vertices`
// vertices without normals or colors, before the part is read. The grid's references are taken
// as 2 per triangle (1.8 measured on the subdivided bunny at the default density); the
// worker's upload checks the exact figure.
std::uint64_t estimate_upload_bytes(std::uint64_t triangles, std::uint64_t vertices,
                                    const std::vector<scene::Traversal>& traversals,
                                    const scene::GridOptions& grid = {});

// Bytes of the render targets of a width x height frame, and of the ray state a multi-pass
// frame keeps beside them: what a frame counts against the budget beside the scene.
std::uint64_t frame_bytes(std::uint32_t width, std::uint32_t height, Schedule schedule);

// A worker's memory as the master plans it: the budget, and the largest frame it must hold
// beside its part.
struct WorkerMemory {
  std::uint64_t budget = 0;  // GPU bytes per worker; 0: no budget
  std::uint32_t frame_width = 512;
  std::uint32_t frame_height = 512;
  bool multi_pass = false;  // the largest frame may be multi-pass
  std::vector<scene::Traversal> traversals = scene::kGridTraversals;  // the widest map counts
  scene::GridOptions grid;
};

// The fewest workers whose parts (per-part triangles and vertices ~ total / n, plus 5 %) fit
// the budget beside the largest frame. RESOURCE_EXHAUSTED where the frame's targets alone
// exceed it.
absl::StatusOr<std::uint32_t> workers_needed(std::uint64_t triangles, std::uint64_t vertices,
                                             const WorkerMemory& memory);

// The leaves each of `workers` cells is cut into (scene/bsp.h) where the budget is tight: the
// fewest of 1, 2, 4 and 8 whose leaves (each 1/K of the cell's estimate, the cell's triangles and
// vertices / workers plus 5 %) leave room beside the cell and the largest frame for two leaves of
// replica; else the fewest that leave room for one; else 8 where any room is left (the estimate
// is above the uploads, so room it finds too small for a leaf may hold one); else 1. 1 without a
// budget.
inline constexpr std::uint32_t kMostAutoLeaves = 8;
std::uint32_t leaves_per_cell(std::uint64_t triangles, std::uint64_t vertices,
                              std::uint32_t workers, const WorkerMemory& memory);
// The most triangles one worker's part may have (with `vertices_per_triangle` of the scene's
// vertices each) to fit the budget beside the largest frame: the cap of a plane move. UINT64_MAX
// without a budget; 0 where the frame alone does not fit.
std::uint64_t triangles_that_fit(double vertices_per_triangle, const WorkerMemory& memory);

// "12.3 MiB" (binary units), for messages about memory.
std::string format_bytes(std::uint64_t bytes);

}  // namespace shardcast::gpu
