#include "gpu/upload_plan.h"

#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <glm/common.hpp>
#include <glm/geometric.hpp>
#include <limits>

namespace shardcast::gpu {
namespace {

// The renderer's targets (gpu/renderer.cpp): primid R32UI, Z R32F, RGBA32F, t R32F, depth
// D32F, ray sources R16UI.
constexpr std::uint64_t kTargetBytesPerPixel = 4 + 4 + 16 + 4 + 4 + 2;
// The multi-pass walk state (gpu/multi_pass.cpp): RGBA32UI + R32F.
constexpr std::uint64_t kMultiPassStateBytesPerPixel = 16 + 4;

// The most workers a plan names: ray sources are 16-bit cell numbers (gpu/kernels/layout.h).
constexpr std::uint32_t kMostWorkers = 65535;

// The hierarchy's positions a triangle (scene/bvh_layout.h): 0.50-1.00 on the shared scenes, 0.76
// on the bunny at 0.94M triangles, about 0.91 on the 100M page (`shardcast-scene info --json`'s
// bvh_bytes; render_bench's "bvh:" line); the plan takes the most.
constexpr double kBvhNodesPerTriangle = 1.0;

}  // namespace

double hit_tolerance(const scene::Bounds3d& scene_box) {
  return 0x1p-16 * 0.5 * glm::length(scene_box.extent());
}

double cell_margin(const scene::Bounds3d& scene_box) { return 2.0 * hit_tolerance(scene_box); }

// The box's centre, rounded to a multiple of the float spacing at the scene's largest
// coordinate magnitude. Any origin works if every worker uses the same; this one keeps float
// input exact where that is possible: a scene about the world's origin gets 0 on each axis
// where its centre is within half a spacing of it (hard/grid_tilted.ply), and a far scene
// (hard/bunny_far.ply) subtracts a multiple of its coordinates' spacing from coordinates within
// a factor of two of it, which is exact (Sterbenz). The exact centre would round every vertex
// of both once more.
glm::dvec3 rebasing_origin(const scene::Bounds3d& box) {
  const glm::dvec3 centre = box.center();
  const glm::dvec3 magnitude = glm::max(glm::abs(box.lo), glm::abs(box.hi));
  const double largest = std::max({magnitude.x, magnitude.y, magnitude.z});
  // The float spacing at `largest`: 2^(exponent - 23).
  const double spacing = largest > 0.0 ? std::ldexp(1.0, std::ilogb(largest) - 23) : 0.0;
  if (!(spacing > 0.0)) return centre;
  return glm::round(centre / spacing) * spacing;
}

std::uint64_t estimate_upload_bytes(std::uint64_t triangles, std::uint64_t vertices,
                                    const std::vector<scene::Traversal>& traversals,
                                    const scene::GridOptions& grid) {
  const auto cells = static_cast<std::uint64_t>(
      std::min(static_cast<double>(grid.max_cells), grid.density * static_cast<double>(triangles)));
  // At most one coverage box (two texels) a block, and a block per cell or fewer than 31^3 (a
  // block is at least a 16th of the longest axis, so 31 fit on an axis), grid or not.
  const std::uint64_t coverage = 32 * std::min<std::uint64_t>(cells + 1, 31 * 31 * 31);
  // Where a grid traversal is among them: the offsets and the splits, and the widest map (a
  // scene holds no more maps than that one's bytes, gpu/gpu_scene.h); the planes; and a texel
  // (corners and id) per list entry, about two a triangle.
  std::uint64_t grid_bytes = 0;
  if (scene::walks_a_grid(traversals)) {
    std::uint64_t widest_map = 0;
    for (scene::Traversal t : traversals) {
      widest_map = std::max<std::uint64_t>(widest_map, scene::EmptySpaceMap::bytes_per_cell(t));
    }
    const std::uint64_t planes = 3 * 4 * (static_cast<std::uint64_t>(std::cbrt(cells)) + 2);
    grid_bytes = (8 + widest_map) * (cells + 1) + planes + 2 * 16 * triangles;
  }
  // The hierarchy, where bvh is among the traversals (scene/bvh_layout.h): a texel a triangle,
  // and 34 bytes a node (two texels, half a parent word), taken as kBvhNodesPerTriangle a
  // triangle.
  const bool bvh =
      std::find(traversals.begin(), traversals.end(), scene::Traversal::kBvh) != traversals.end();
  const std::uint64_t hierarchy =
      bvh ? 16 * triangles + static_cast<std::uint64_t>(std::ceil(34.0 * kBvhNodesPerTriangle *
                                                                  static_cast<double>(triangles)))
          : 0;
  // A vertex texel each.
  return 16 * vertices + coverage + grid_bytes + hierarchy;
}

std::uint64_t frame_bytes(std::uint32_t width, std::uint32_t height, Schedule schedule) {
  const std::uint64_t per_pixel =
      kTargetBytesPerPixel + (schedule == Schedule::kMultiPass ? kMultiPassStateBytesPerPixel : 0);
  return std::uint64_t{width} * height * per_pixel;
}

namespace {

// The largest frame's targets a worker's memory plans for.
std::uint64_t largest_frame_bytes(const WorkerMemory& memory) {
  return frame_bytes(memory.frame_width, memory.frame_height,
                     memory.multi_pass ? Schedule::kMultiPass : Schedule::kSinglePass);
}

// The estimate of one of `parts` parts of a scene: its triangles and vertices / parts, plus 5 %.
std::uint64_t part_bytes(std::uint64_t triangles, std::uint64_t vertices, std::uint64_t parts,
                         const WorkerMemory& memory) {
  const auto share = [&](std::uint64_t count) {
    return static_cast<std::uint64_t>(1.05 * static_cast<double>((count + parts - 1) / parts));
  };
  return estimate_upload_bytes(share(triangles), share(vertices), memory.traversals, memory.grid);
}

}  // namespace

absl::StatusOr<std::uint32_t> workers_needed(std::uint64_t triangles, std::uint64_t vertices,
                                             const WorkerMemory& memory) {
  if (memory.budget == 0) return 1;
  const std::uint64_t frame = largest_frame_bytes(memory);
  if (frame >= memory.budget) {
    return absl::ResourceExhaustedError(fmt::format(
        "a {}x{} frame needs {} of render targets per worker, over the budget of {}",
        memory.frame_width, memory.frame_height, format_bytes(frame), format_bytes(memory.budget)));
  }
  for (std::uint32_t n = 1; n < kMostWorkers; ++n) {
    if (part_bytes(triangles, vertices, n, memory) + frame <= memory.budget) return n;
  }
  return kMostWorkers;
}

std::uint32_t leaves_per_cell(std::uint64_t triangles, std::uint64_t vertices,
                              std::uint32_t workers, const WorkerMemory& memory) {
  if (memory.budget == 0 || workers == 0) return 1;
  const std::uint64_t frame = largest_frame_bytes(memory);
  const std::uint64_t cell = part_bytes(triangles, vertices, workers, memory);
  if (cell == 0 || frame + cell > memory.budget) return 1;
  // The room in cells. A leaf is taken as its share of the cell: the estimate's fixed parts (a
  // grid's coverage boxes, capped a scene) would make 8 leaves dearer than their cell, where
  // the uploads are not.
  const double room = static_cast<double>(memory.budget - frame - cell) / static_cast<double>(cell);
  for (double replicas : {2.0, 1.0}) {
    for (std::uint32_t leaves = 1; leaves <= kMostAutoLeaves; leaves *= 2) {
      if (std::uint64_t{workers} * leaves > triangles) break;
      if (room >= replicas / leaves) return leaves;
    }
  }
  // The estimate is above the uploads (DDA's grid by about a tenth, the hierarchy's by more):
  // room that it says holds no leaf may hold one.
  return room > 0.0 && std::uint64_t{workers} * kMostAutoLeaves <= triangles ? kMostAutoLeaves : 1;
}

std::uint64_t triangles_that_fit(double vertices_per_triangle, const WorkerMemory& memory) {
  if (memory.budget == 0) return std::numeric_limits<std::uint64_t>::max();
  const std::uint64_t frame = largest_frame_bytes(memory);
  const auto fits = [&](std::uint64_t triangles) {
    const auto vertices = static_cast<std::uint64_t>(
        std::ceil(vertices_per_triangle * static_cast<double>(triangles)));
    return estimate_upload_bytes(triangles, vertices, memory.traversals, memory.grid) + frame <=
           memory.budget;
  };
  // The estimate grows with the triangles; no part of a budget's bytes has more than a
  // triangle a 32 bytes.
  std::uint64_t lo = 0, hi = memory.budget / 32 + 1;
  while (lo + 1 < hi) {
    const std::uint64_t mid = lo + (hi - lo) / 2;
    (fits(mid) ? lo : hi) = mid;
  }
  return fits(lo) ? lo : 0;
}

std::string format_bytes(std::uint64_t bytes) {
  if (bytes < 1024) return fmt::format("{} B", bytes);
  if (bytes < (std::uint64_t{1} << 20)) {
    return fmt::format("{:.1f} KiB", static_cast<double>(bytes) / 1024.0);
  }
  if (bytes < (std::uint64_t{1} << 30)) {
    return fmt::format("{:.1f} MiB", static_cast<double>(bytes) / (1 << 20));
  }
  return fmt::format("{:.2f} GiB", static_cast<double>(bytes) / (1 << 30));
}

}  // namespace shardcast::gpu
