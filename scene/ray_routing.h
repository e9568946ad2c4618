#pragma once
// Which worker casts a ray, and where a ray goes when it leaves a cell without a hit: the
// cluster's routing of primary rays between the cells of a BSP tree (one cell per worker rank,
// rays passed by pixel id).
//
// Every decision is made in double with the GPU kernel's own arithmetic (clip_to_box below is
// gpu/kernels/ray.glsl's clip, operation for operation), on the same re-based coordinates: the
// eye and the boxes have the re-basing origin subtracted in double before a clip, exactly as the
// GPU receives them. Only the BSP descent (BspTree::locate) works on world points, as the tree's
// planes are world coordinates.
//
// The rules:
// - A ray is first cast by the cell holding the point where it enters the scene box (the eye
//   itself when the eye is inside), located direction-aware: on a split plane the side the ray
//   moves into.
// - A ray that leaves a cell without a hit goes to the cell located at its exit point (put
//   exactly on the face the ray leaves by, so the locate sees the plane itself). The exit
//   t of the next cell is always greater than that of the cell it leaves, so a ray visits each
//   cell at most once and its route ends: where rounding at a face locates the cell itself (or a
//   cell the ray has already passed), the locate is retried a little further along the ray, and
//   after a few tries the ray counts as leaving the scene.
// - A ray whose exit from a cell is at or beyond its exit from the scene box leaves the scene.

#include <cstdint>
#include <optional>
#include <span>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/bsp.h"
#include "scene/camera.h"

namespace shardcast::scene {

// The GPU's clip constants: axes with |d| at most kClipParallelEpsilon are tested by position,
// and kClipFarAway is the open end of a ray.
inline constexpr double kClipParallelEpsilon = 1e-200;
inline constexpr double kClipFarAway = 1e300;

// Clips [t0, t1] of the ray o + t d to the closed box [lo, hi]; false where nothing is left.
// The arithmetic of gpu/kernels/ray.glsl, so CPU and GPU agree to the bit.
bool clip_to_box(const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& lo,
                 const glm::dvec3& hi, double& t0, double& t1);

// "No cell" in the 16-bit per-pixel cell arrays: the ray misses the scene or leaves it.
inline constexpr std::uint16_t kNoCell = 0xFFFF;
// The most cells a router accepts, so every cell index fits below kNoCell with one value to
// spare (one worker rank a cell plus the master).
inline constexpr std::size_t kMaxRoutedCells = 65534;

// The routing of one frame's primary rays. The camera basis, the re-based eye and boxes, and
// the root-box clip's inputs are computed once; every query recomputes the pixel's direction
// by the conventions (scene::ray_direction), so any rank gets the same ray from a pixel id.
// Holds a reference to the tree, which must outlive it. Queries are const and thread-safe.
class RayRouter {
 public:
  // `camera` is valid by the conventions (validate()): the frame request it comes in was
  // checked where it entered (the service, the batch's flags). INVALID_ARGUMENT for a tree with
  // no cells or more than kMaxRoutedCells.
  static absl::StatusOr<RayRouter> create(const BspTree& tree, const glm::dvec3& origin,
                                          const Camera& camera);

  const Camera& camera() const { return camera_; }
  const BspTree& tree() const { return *tree_; }
  std::uint32_t pixel_count() const { return camera_.width * camera_.height; }

  // The unit direction of pixel (x, y)'s ray (its origin is the camera's eye).
  glm::dvec3 direction(std::uint32_t x, std::uint32_t y) const;

  // The cell that casts the pixel's ray first; nullopt where the ray misses the scene box.
  std::optional<std::uint32_t> first_cell(std::uint32_t x, std::uint32_t y) const;

  // For the pixel's ray having left `cell` without a hit: the next cell along it, or nullopt
  // where the ray leaves the scene there (or never crossed `cell`).
  std::optional<std::uint32_t> next_cell(std::uint32_t x, std::uint32_t y,
                                         std::uint32_t cell) const;

  // The distance along the pixel's unit ray from the eye to where it enters the box of `cell`
  // (0 with the eye inside), comparable with scene::Frame::z; +inf where it misses the box.
  double entry_distance(std::uint32_t x, std::uint32_t y, std::uint32_t cell) const;

  // Whether the ray's segment inside the scene box meets the closed box of `cell` at all (the
  // sort-last strategy, where every worker casts every ray crossing its cell).
  bool crosses_cell(std::uint32_t x, std::uint32_t y, std::uint32_t cell) const;

  // first_cell of every pixel, in row-major order (pixel i = y * width + x), kNoCell for a
  // miss; rows are shared among `threads` threads (0: one per hardware thread).
  std::vector<std::uint16_t> first_cells(unsigned threads = 2) const;

  // next_cell for a batch of rays that all left `cell` (a worker's batch), by pixel id; one
  // value per id in the same order, kNoCell where the ray leaves the scene or the id is not a
  // pixel of the frame.
  std::vector<std::uint16_t> next_cells(std::span<const std::uint32_t> pixel_ids,
                                        std::uint32_t cell, unsigned threads = 2) const;

 private:
  // A pixel's ray and its clip against the scene box (re-based coordinates).
  struct PixelRay {
    glm::dvec3 direction{0.0};
    double scene_entry = 0.0;
    double scene_exit = kClipFarAway;
    bool in_scene = false;
  };

  RayRouter(const BspTree& tree, const glm::dvec3& origin, const Camera& camera);

  PixelRay trace(std::uint32_t x, std::uint32_t y) const;
  std::optional<std::uint32_t> next_cell(const PixelRay& ray, std::uint32_t cell) const;
  // The clip of the ray against a cell's re-based box from [0, kClipFarAway] (the GPU's cell
  // clip); false where the ray misses the box.
  bool clip_to_cell(const glm::dvec3& d, std::uint32_t cell, double& t0, double& t1) const;
  // The world point where the ray leaves `cell` at cell_exit, on the face it leaves by.
  glm::dvec3 on_exit_faces(const glm::dvec3& d, std::uint32_t cell, double cell_exit) const;

  const BspTree* tree_;
  Camera camera_;
  CameraBasis basis_;
  glm::dvec3 rebased_eye_;
  Bounds3d rebased_root_;
  std::vector<Bounds3d> rebased_cells_;
  // The root box's longest side: the scale of the step by which a locate that lands back in
  // the cell it left is retried further along the ray.
  double scene_size_;
};

}  // namespace shardcast::scene
