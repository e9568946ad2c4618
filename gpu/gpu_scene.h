#pragma once
// A scene (or a worker's part of one) in GPU memory: what the kernels of gpu/kernels/ read.
//
// Re-basing. Coordinates become float only after the re-basing origin is subtracted in double,
// and the eye (gpu/renderer.cpp) likewise, so a scene far from the world origin
// (hard/bunny_far_double.ply, +1e5) keeps the precision of one at the origin. The origin is a
// parameter: a worker of a cluster passes the whole scene's centre, so that every worker
// rounds the same shared triangle, cell face and ray to the same floats and no result depends
// on the partition.
//
// Contents, and only what the scene has: re-based float positions; per triangle its corner
// indices in canonical order (lexicographic by float position, the order the watertight test
// wants); global ids only where they are not the identity; normals and colors only where the
// file has them; the uniform grid (scene/grid.h) of the cell, built over the float positions
// the GPU sees, with zero-area triangles dropped from its lists (never hit, as in the
// reference); its planes rounded to float once.
//
// The bvh traversal's hierarchy (scene/bvh_layout.h) is built with the upload where the upload's
// traversals include bvh, over the same triangles as the grid's lists; it is counted with the
// rest and held for the scene's life (it needs the triangles, which the upload does not keep).
//
// Empty-space maps are built when a frame first asks for their traversal, from the grid's
// occupancy (a bit a cell, kept on the host), and freed, least recently used first, when the
// maps held would outgrow the widest one's bytes: the upload counts that one map against the
// budget, not all four (the EACD map alone is half a cell's bytes), and a scene rendered by
// one traversal holds none of the others'.
//
// Memory. Every byte uploaded is counted, item by item, and the total is checked against the
// budget before the first byte is uploaded (gpu/upload_plan.h estimates it before the part is
// read); a map is counted when it is built and uncounted when it is freed.

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/statusor.h"
#include "gpu/egl_context.h"
#include "gpu/gl_objects.h"
#include "gpu/kernels.h"
#include "gpu/upload_plan.h"
#include "scene/bounds.h"
#include "scene/empty_space.h"
#include "scene/grid.h"
#include "scene/mesh.h"

namespace shardcast::gpu {

struct SceneUploadOptions {
  // The whole scene's box (rays are clipped to it first); default: the mesh's box.
  std::optional<scene::Bounds3d> scene_box;
  // This worker's cell (the grid covers it, widened by hit_tolerance); default: scene_box.
  std::optional<scene::Bounds3d> cell;
  // A cluster's cells (the BSP's leaves, world coordinates) and this worker's among them, whose
  // box is then `cell`: a ray-passing cast asks where a ray left the cell it comes from.
  std::vector<scene::Bounds3d> cluster_cells;
  std::uint32_t cluster_cell = 0;
  // The re-basing origin; default: the centre of scene_box, computed in double and rounded to
  // the float spacing of the scene's coordinates (see gpu_scene.cpp).
  std::optional<glm::dvec3> origin;
  // The traversals that frames may use (their maps are built on first use; none for DDA): the
  // grid is capped so that the widest of their maps fits one SSBO.
  std::vector<scene::Traversal> traversals = scene::kGridTraversals;
  scene::GridOptions grid;
  // Bytes of GPU memory the scene and a frame's targets may use together; 0: no limit.
  std::uint64_t memory_budget = kDefaultMemoryBudget;
};

// One GPU allocation, as counted against the budget.
struct GpuAllocation {
  std::string name;  // "positions", "eacd map", ...
  std::uint64_t bytes = 0;
};

namespace detail {
struct PendingBuffer;  // a host array on its way to the GPU (gpu_scene.cpp)
// The walks that read a buffer: a frame binds those of its own (the grid's lists and the
// hierarchy's triangles share SC_IMAGE_CELL_TRIANGLES).
enum class ReadBy : std::uint8_t { kEveryWalk, kGridWalk, kBvhWalk };
}  // namespace detail

class GpuScene {
 public:
  // Prepares the arrays (grid, re-based attributes), checks every allocation against the
  // device's SSBO limit and their total against the budget, then uploads. Errors:
  // INVALID_ARGUMENT for a mesh without triangles or a box that is empty or not finite;
  // RESOURCE_EXHAUSTED naming what would not fit; INTERNAL for a GL failure. Needs the
  // context of `device` current; must be destroyed while it still is.
  static absl::StatusOr<std::unique_ptr<GpuScene>> upload(const scene::Mesh& mesh,
                                                          const SceneUploadOptions& options,
                                                          const DeviceInfo& device);

  const glm::dvec3& origin() const { return origin_; }
  const scene::Bounds3d& scene_box() const { return scene_box_; }  // world coordinates
  const scene::Bounds3d& cell() const { return cell_; }            // world coordinates
  std::uint32_t cluster_cell_count() const { return cluster_cell_count_; }  // >= 1
  std::uint32_t cluster_cell() const { return cluster_cell_; }
  // The grid's box (re-based, in float: its first and last planes) and resolution (0 without a
  // grid).
  const glm::vec3& grid_lo() const { return grid_lo_; }
  const glm::vec3& grid_hi() const { return grid_hi_; }
  const glm::ivec3& grid_resolution() const { return grid_resolution_; }
  // The coverage pass's proxies (gpu/renderer.cpp): boxes that hold every hittable triangle
  // with at least `coverage_margin` to spare on every side, `coverage_bounds` their union (both
  // in world coordinates).
  std::uint32_t coverage_box_count() const { return coverage_box_count_; }
  const scene::Bounds3d& coverage_bounds() const { return coverage_bounds_; }
  double coverage_margin() const { return coverage_margin_; }

  bool supports(scene::Traversal traversal) const;
  // Whether a grid traversal is among the upload's: else no grid is built (the hierarchy alone,
  // and grid_resolution() is 0).
  bool walks_a_grid() const;
  KernelVariant variant(scene::Traversal traversal) const;
  // The most steps one ray's walk can take with `traversal` (the frame block's
  // grid_resolution.w): cells for a grid walk, nodes stood on and leaves for the hierarchy.
  int max_walk_steps(scene::Traversal traversal) const;
  // The hierarchy's figures (0 where the upload's traversals leave bvh out).
  std::size_t bvh_node_count() const { return bvh_node_count_; }
  int bvh_depth() const { return bvh_depth_; }
  double bvh_build_ms() const { return bvh_build_ms_; }
  // The GPU bytes of the hierarchy's arrays (nodes, parents, its triangles), within
  // uploaded_bytes(); 0 without bvh.
  std::uint64_t bvh_bytes() const;

  const std::vector<GpuAllocation>& allocations() const { return allocations_; }
  // Bytes on the GPU now, the maps held included.
  std::uint64_t uploaded_bytes() const { return uploaded_bytes_; }
  // Bytes with the widest map of the upload's traversals in place of those held: what the scene
  // takes whichever traversal a frame asks for, and what the upload checked against the budget.
  // A cluster plans its memory (and its replicas) with this.
  std::uint64_t footprint_bytes() const;
  std::uint64_t memory_budget() const { return memory_budget_; }
  // What this scene and a frame may take together: a worker holding several cells gives each
  // its budget less the others' uploads, so that a frame's targets are checked against them all.
  void set_memory_budget(std::uint64_t budget) { memory_budget_ = budget; }
  double build_ms() const { return build_ms_; }    // the grid and the arrays, on the CPU
  double upload_ms() const { return upload_ms_; }  // buffer creation and transfer, finished

  // The empty-space map of `traversal` on the GPU, built now if it is not held, after freeing
  // the maps of other traversals, least recently used first, while the maps would outgrow the
  // widest one's bytes (which the upload counted). `use` stamps the map (a renderer's cast
  // count) for that order. FAILED_PRECONDITION for a traversal not among the upload's;
  // INTERNAL for a GL failure.
  absl::Status ready_map(scene::Traversal traversal, std::uint64_t use);
  // The bytes the map of `traversal` takes (0 for DDA), held or not.
  std::uint64_t map_bytes(scene::Traversal traversal) const;
  bool holds_map(scene::Traversal traversal) const;  // true for DDA
  double map_ms() const { return map_ms_; }  // building and uploading maps, so far

  // Binds the buffers a frame of `traversal` reads to their SC_SSBO_* points (the buffer
  // textures to their SC_IMAGE_* or SC_TEXTURE_* unit).
  void bind(scene::Traversal traversal) const;

 private:
  using PendingBuffer = detail::PendingBuffer;

  GpuScene() = default;
  // The upload's steps, in order. Where the scene sits: its box, cell, origin and what it has.
  absl::Status place(const scene::Mesh& mesh, const SceneUploadOptions& options);
  // `options` with the grid capped so that no map (nor the offsets) outgrows one SSBO.
  scene::GridOptions capped_grid_options(const scene::GridOptions& options,
                                         const DeviceInfo& device) const;
  // The grid's box (grid_lo_, grid_hi_), which bounds every walk's window, grid or not.
  void place_grid_box();
  scene::Bounds3d grid_box() const {
    return scene::Bounds3d(glm::dvec3(grid_lo_), glm::dvec3(grid_hi_));
  }
  // The cell's grid over the re-based float positions, on grid_box().
  absl::StatusOr<scene::UniformGrid> build_grid(const scene::Mesh& rebased,
                                                const scene::GridOptions& options);
  // The coverage pass's proxy boxes (re-based texels, lo and hi): `parts` widened by the margin,
  // the larger of a grid cell's `cell_size` and the hit tolerance.
  std::vector<glm::vec4> place_coverage(const std::vector<scene::Bounds3d>& parts,
                                        const glm::dvec3& cell_size);
  PendingBuffer cluster_cell_boxes(const SceneUploadOptions& options) const;
  scene::Traversal widest_traversal() const;  // of the upload's, by map bytes
  std::uint64_t held_map_bytes() const;
  // Frees the held map used least recently, `keep`'s aside; false where no other is held.
  bool free_least_recent_map(scene::Traversal keep);
  // Every allocation against the device's limits and the budget, before any is made.
  absl::Status count_allocations(const std::vector<PendingBuffer>& pending,
                                 const DeviceInfo& device);
  absl::Status upload_buffers(std::vector<PendingBuffer>& pending);

  struct Buffer {
    int binding = -1;   // SC_SSBO_*, or SC_IMAGE_* / SC_TEXTURE_* where `texture` is set
    GlBuffer buffer;
    GlTexture texture;  // a buffer texture over `buffer`, or none
    GLenum image_format = 0;  // the texture's format where it is read as an image, else 0
    detail::ReadBy read_by = detail::ReadBy::kEveryWalk;
  };
  glm::dvec3 origin_{0.0};
  scene::Bounds3d scene_box_;
  scene::Bounds3d cell_;
  std::uint32_t cluster_cell_count_ = 1;
  std::uint32_t cluster_cell_ = 0;
  glm::vec3 grid_lo_{0.0f};
  glm::vec3 grid_hi_{0.0f};
  glm::ivec3 grid_resolution_{1};
  std::size_t grid_references_ = 0;
  std::uint32_t coverage_box_count_ = 0;
  scene::Bounds3d coverage_bounds_;
  double coverage_margin_ = 0.0;
  std::size_t bvh_node_count_ = 0;
  int bvh_depth_ = 0;
  double bvh_build_ms_ = 0.0;
  bool normals_ = false;
  bool colors_ = false;
  std::vector<Buffer> common_buffers_;  // everything but the maps
  struct HeldMap {
    scene::Traversal traversal;
    GlBuffer buffer;
    std::uint64_t bytes;
    std::uint64_t last_use;
  };
  std::vector<HeldMap> maps_;
  scene::GridOccupancy occupancy_;
  int map_threads_ = 2;
  double map_ms_ = 0.0;
  std::vector<scene::Traversal> traversals_;
  std::vector<GpuAllocation> allocations_;
  std::uint64_t uploaded_bytes_ = 0;
  std::uint64_t memory_budget_ = 0;
  double build_ms_ = 0.0;
  double upload_ms_ = 0.0;
};

// Splits each cell's list of `grid` at the cell's midplane on one axis (SC_IMAGE_CELL_SPLITS in
// gpu/kernels/layout.h): reorders its entries as those wholly below the midplane, those that
// reach both halves, those wholly above, on the axis where a ray that stays in one half tests
// the fewest, and returns each cell's split word. The midplane is the one the kernels compute
// from the float planes, 0.5 * (plane_i + plane_i+1) in float; "wholly below" is decided on the
// triangle's float corners, exactly. A cell whose split would save nothing stays unsplit.
std::vector<std::uint32_t> split_cell_lists(scene::UniformGrid& grid,
                                            std::span<const glm::vec3> positions,
                                            std::span<const glm::uvec3> triangles);

}  // namespace shardcast::gpu
