#include "scene/ray_routing.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <thread>

#include <fmt/format.h>

namespace shardcast::scene {
namespace {

// How often a locate that lands back in the cell it left is retried, each twice as far along
// the ray as the one before.
constexpr int kStepTries = 8;
constexpr double kStepScale = 1e-12;

Bounds3d rebase(const Bounds3d& box, const glm::dvec3& origin) {
  return Bounds3d(box.lo - origin, box.hi - origin);
}

// Runs work(begin, end) over [0, count) in chunks of `chunk`, shared among `threads` threads
// (0: one per hardware thread); the calling thread takes part. Chunks are handed out in order
// from one counter, so every thread stays busy whatever each chunk costs.
template <typename Work>
void parallel_chunks(std::size_t count, std::size_t chunk, unsigned threads, const Work& work) {
  const std::size_t chunks = (count + chunk - 1) / chunk;
  const unsigned wanted = threads != 0 ? threads : std::max(1u, std::thread::hardware_concurrency());
  const auto used = static_cast<unsigned>(std::min<std::size_t>(wanted, chunks));
  std::atomic<std::size_t> next{0};
  auto run = [&] {
    for (std::size_t c = next++; c < chunks; c = next++)
      work(c * chunk, std::min(count, (c + 1) * chunk));
  };
  std::vector<std::thread> helpers;
  if (used > 1) helpers.reserve(used - 1);
  for (unsigned k = 1; k < used; ++k) helpers.emplace_back(run);
  run();
  for (std::thread& helper : helpers) helper.join();
}

std::uint16_t to_cell_value(const std::optional<std::uint32_t>& cell) {
  return cell ? static_cast<std::uint16_t>(*cell) : kNoCell;
}

}  // namespace

bool clip_to_box(const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& lo,
                 const glm::dvec3& hi, double& t0, double& t1) {
  for (int k = 0; k < 3; ++k) {
    if (std::abs(d[k]) > kClipParallelEpsilon) {
      const double inverse = 1.0 / d[k];
      const double a = (lo[k] - o[k]) * inverse;
      const double b = (hi[k] - o[k]) * inverse;
      t0 = std::max(t0, std::min(a, b));
      t1 = std::min(t1, std::max(a, b));
    } else if (o[k] < lo[k] || o[k] > hi[k]) {
      return false;
    }
  }
  return t0 <= t1;
}

absl::StatusOr<RayRouter> RayRouter::create(const BspTree& tree, const glm::dvec3& origin,
                                            const Camera& camera) {
  if (tree.cell_count() == 0 || tree.cell_count() > kMaxRoutedCells) {
    return absl::InvalidArgumentError(fmt::format(
        "ray routing needs 1 to {} cells, the tree has {}", kMaxRoutedCells, tree.cell_count()));
  }
  return RayRouter(tree, origin, camera);
}

RayRouter::RayRouter(const BspTree& tree, const glm::dvec3& origin, const Camera& camera)
    : tree_(&tree),
      camera_(camera),
      basis_(basis(camera)),
      rebased_eye_(camera.eye - origin),
      rebased_root_(rebase(tree.root_box, origin)) {
  rebased_cells_.reserve(tree.cell_count());
  for (const Bounds3d& cell : tree.cells) rebased_cells_.push_back(rebase(cell, origin));
  const glm::dvec3 extent = tree.root_box.extent();
  scene_size_ = std::max({extent.x, extent.y, extent.z});
}

glm::dvec3 RayRouter::direction(std::uint32_t x, std::uint32_t y) const {
  return ray_direction(basis_, camera_, x, y);
}

RayRouter::PixelRay RayRouter::trace(std::uint32_t x, std::uint32_t y) const {
  PixelRay ray;
  ray.direction = direction(x, y);
  ray.in_scene = clip_to_box(rebased_eye_, ray.direction, rebased_root_.lo, rebased_root_.hi,
                             ray.scene_entry, ray.scene_exit);
  return ray;
}

bool RayRouter::clip_to_cell(const glm::dvec3& d, std::uint32_t cell, double& t0,
                             double& t1) const {
  t0 = 0.0;
  t1 = kClipFarAway;
  const Bounds3d& box = rebased_cells_[cell];
  return clip_to_box(rebased_eye_, d, box.lo, box.hi, t0, t1);
}

std::optional<std::uint32_t> RayRouter::first_cell(std::uint32_t x, std::uint32_t y) const {
  const PixelRay ray = trace(x, y);
  if (!ray.in_scene) return std::nullopt;
  return tree_->locate(camera_.eye + ray.scene_entry * ray.direction, ray.direction);
}

std::optional<std::uint32_t> RayRouter::next_cell(std::uint32_t x, std::uint32_t y,
                                                  std::uint32_t cell) const {
  return next_cell(trace(x, y), cell);
}

std::optional<std::uint32_t> RayRouter::next_cell(const PixelRay& ray, std::uint32_t cell) const {
  if (!ray.in_scene || cell >= rebased_cells_.size()) return std::nullopt;
  double cell_entry, cell_exit;
  if (!clip_to_cell(ray.direction, cell, cell_entry, cell_exit)) return std::nullopt;
  if (cell_exit >= ray.scene_exit) return std::nullopt;
  // The cell at the exit point, with the point put exactly on the face (or faces, at an edge
  // or corner) the ray leaves by, so the direction-aware locate takes the side the ray moves
  // into; computed as eye + t d alone, the point falls short of the plane about every other
  // time. Where that still names this cell (or one the ray has already left), a little
  // further on. Demanding a later exit than this cell's is what makes every route finite and
  // free of repeats.
  const glm::dvec3 exit_point = on_exit_faces(ray.direction, cell, cell_exit);
  const double step = kStepScale * (std::abs(cell_exit) + scene_size_);
  for (int attempt = 0; attempt <= kStepTries; ++attempt) {
    const double t = attempt == 0
                         ? cell_exit
                         : cell_exit + static_cast<double>(1 << (attempt - 1)) * step;
    if (t >= ray.scene_exit) return std::nullopt;
    const glm::dvec3 point = attempt == 0 ? exit_point : camera_.eye + t * ray.direction;
    const std::uint32_t next = tree_->locate(point, ray.direction);
    double next_entry, next_exit;
    if (next != cell && clip_to_cell(ray.direction, next, next_entry, next_exit) &&
        next_exit > cell_exit) {
      return next;
    }
  }
  return std::nullopt;
}

glm::dvec3 RayRouter::on_exit_faces(const glm::dvec3& d, std::uint32_t cell,
                                    double cell_exit) const {
  glm::dvec3 point = camera_.eye + cell_exit * d;
  const Bounds3d& rebased = rebased_cells_[cell];
  const Bounds3d& world = tree_->cells[cell];
  for (int k = 0; k < 3; ++k) {
    if (!(std::abs(d[k]) > kClipParallelEpsilon)) continue;
    // The axis's slab exit, as clip_to_box computes it: where it is the cell's exit, the ray
    // leaves through this axis's face.
    const double inverse = 1.0 / d[k];
    const double a = (rebased.lo[k] - rebased_eye_[k]) * inverse;
    const double b = (rebased.hi[k] - rebased_eye_[k]) * inverse;
    if (std::max(a, b) == cell_exit) point[k] = d[k] > 0.0 ? world.hi[k] : world.lo[k];
  }
  return point;
}

double RayRouter::entry_distance(std::uint32_t x, std::uint32_t y, std::uint32_t cell) const {
  double t0 = 0.0, t1 = 0.0;
  if (cell >= rebased_cells_.size() || !clip_to_cell(direction(x, y), cell, t0, t1)) {
    return std::numeric_limits<double>::infinity();
  }
  return t0;
}

bool RayRouter::crosses_cell(std::uint32_t x, std::uint32_t y, std::uint32_t cell) const {
  if (cell >= rebased_cells_.size()) return false;
  PixelRay ray = trace(x, y);
  if (!ray.in_scene) return false;
  const Bounds3d& box = rebased_cells_[cell];
  return clip_to_box(rebased_eye_, ray.direction, box.lo, box.hi, ray.scene_entry,
                     ray.scene_exit);
}

std::vector<std::uint16_t> RayRouter::first_cells(unsigned threads) const {
  std::vector<std::uint16_t> cells(pixel_count(), kNoCell);
  const std::uint32_t width = camera_.width;
  parallel_chunks(camera_.height, 8, threads, [&](std::size_t begin, std::size_t end) {
    for (auto y = static_cast<std::uint32_t>(begin); y < end; ++y) {
      for (std::uint32_t x = 0; x < width; ++x)
        cells[std::size_t{y} * width + x] = to_cell_value(first_cell(x, y));
    }
  });
  return cells;
}

std::vector<std::uint16_t> RayRouter::next_cells(std::span<const std::uint32_t> pixel_ids,
                                                 std::uint32_t cell, unsigned threads) const {
  std::vector<std::uint16_t> cells(pixel_ids.size(), kNoCell);
  const std::uint32_t width = camera_.width;
  const std::uint32_t pixels = pixel_count();
  parallel_chunks(pixel_ids.size(), 8192, threads, [&](std::size_t begin, std::size_t end) {
    for (std::size_t i = begin; i < end; ++i) {
      const std::uint32_t id = pixel_ids[i];
      if (id < pixels) cells[i] = to_cell_value(next_cell(id % width, id / width, cell));
    }
  });
  return cells;
}

}  // namespace shardcast::scene
