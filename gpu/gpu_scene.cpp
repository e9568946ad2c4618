#include "gpu/gpu_scene.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <glm/common.hpp>
#include <glm/geometric.hpp>
#include <limits>
#include <span>

#include "gpu/kernels/layout.h"
#include "gpu/log.h"
#include "scene/bvh.h"
#include "scene/bvh_layout.h"
#include "scene/timing.h"

namespace shardcast::gpu {

// A host array on its way to one SSBO, or to a buffer texture where texel_format is set.
struct detail::PendingBuffer {
  std::string name;
  int binding;                       // SC_SSBO_*, SC_IMAGE_* or SC_TEXTURE_* for a buffer texture
  std::vector<std::uint32_t> words;  // every buffer is 32-bit scalars (see layout.h)
  GLenum texel_format = 0;           // GL_RGBA32F, GL_R32UI, ...: a buffer texture's texels
  std::uint32_t texel_words = 1;     // 32-bit words per texel
  bool image = false;                // the kernels read the texture with imageLoad
  ReadBy read_by = ReadBy::kEveryWalk;

  // GL refuses zero-sized storage; an empty array still takes one word.
  std::uint64_t bytes() const { return std::max<std::uint64_t>(words.size(), 1) * 4; }
};

namespace {

using detail::PendingBuffer;
using detail::ReadBy;

bool finite(const scene::Bounds3d& box) {
  for (int k = 0; k < 3; ++k) {
    if (!std::isfinite(box.lo[k]) || !std::isfinite(box.hi[k])) return false;
  }
  return true;
}

// The smallest float box that holds `box`: each bound rounded outward, so the float positions
// of everything inside the double box stay inside (rounding to nearest is monotone).
void round_outward(const scene::Bounds3d& box, glm::vec3& lo, glm::vec3& hi) {
  constexpr float kInfinity = std::numeric_limits<float>::infinity();
  for (int k = 0; k < 3; ++k) {
    lo[k] = static_cast<float>(box.lo[k]);
    if (static_cast<double>(lo[k]) > box.lo[k]) lo[k] = std::nextafter(lo[k], -kInfinity);
    hi[k] = static_cast<float>(box.hi[k]);
    if (static_cast<double>(hi[k]) < box.hi[k]) hi[k] = std::nextafter(hi[k], kInfinity);
  }
}

bool lexicographically_less(const glm::vec3& p, const glm::vec3& q) {
  if (p.x != q.x) return p.x < q.x;
  if (p.y != q.y) return p.y < q.y;
  return p.z < q.z;
}

template <typename T>
std::vector<std::uint32_t> as_words(std::span<const T> values) {
  static_assert(sizeof(T) % 4 == 0);
  std::vector<std::uint32_t> words(values.size() * (sizeof(T) / 4));
  std::memcpy(words.data(), values.data(), values.size_bytes());
  return words;
}

std::vector<std::uint32_t> bytes_as_words(const std::vector<std::uint8_t>& bytes) {
  std::vector<std::uint32_t> words((bytes.size() + 3) / 4, 0);
  std::memcpy(words.data(), bytes.data(), bytes.size());
  return words;
}

// A proxy box's corner as a texel: one float spacing beyond the double value, towards `towards`.
glm::vec4 outward(const glm::dvec3& p, float towards) {
  return glm::vec4(std::nextafter(static_cast<float>(p.x), towards),
                   std::nextafter(static_cast<float>(p.y), towards),
                   std::nextafter(static_cast<float>(p.z), towards), 0.0f);
}

// The coverage pass's proxies (GpuScene::place_coverage widens them): per block of
// coverage_block()^3 grid cells, the box of its non-empty cells. A hit lies in a non-empty
// cell, so a ball of the margin's radius about it lies in a widened box.
//
// A block spans a 16th of the grid's longest axis (at least a cell): on the 0.94M-triangle
// bunny at 1024^2 (136 x 133 x 104 cells) blocks of 2, 4, 8 and 16 cells cost the pass 31, 12,
// 6 and 5 ms; the cast after it took about the same time behind 2, 4 and 8, 5-8 % longer
// behind 16.
int coverage_block(const glm::ivec3& resolution) {
  return std::max(1, std::max({resolution.x, resolution.y, resolution.z}) / 16);
}

std::vector<scene::Bounds3d> coverage_parts(const scene::UniformGrid& grid) {
  const int block = coverage_block(grid.resolution);
  const glm::ivec3 blocks = (grid.resolution + (block - 1)) / block;
  std::vector<scene::Bounds3d> parts;
  for (int bz = 0; bz < blocks.z; ++bz) {
    for (int by = 0; by < blocks.y; ++by) {
      for (int bx = 0; bx < blocks.x; ++bx) {
        const glm::ivec3 first = glm::ivec3(bx, by, bz) * block;
        const glm::ivec3 last = glm::min(first + (block - 1), grid.resolution - 1);
        glm::ivec3 lo(std::numeric_limits<int>::max());
        glm::ivec3 hi(-1);
        for (int z = first.z; z <= last.z; ++z) {
          for (int y = first.y; y <= last.y; ++y) {
            for (int x = first.x; x <= last.x; ++x) {
              if (grid.cell_empty(grid.linear_index(x, y, z))) continue;
              lo = glm::min(lo, glm::ivec3(x, y, z));
              hi = glm::max(hi, glm::ivec3(x, y, z));
            }
          }
        }
        if (hi.x < 0) continue;
        parts.emplace_back(grid.cell_bounds(lo).lo, grid.cell_bounds(hi).hi);
      }
    }
  }
  return parts;
}

// The same where no grid is built (an upload of the hierarchy alone): the blocks
// coverage_parts would take over a grid of `resolution` cells on `grid_box`, each the box of
// the parts of the hittable triangles' bounding boxes inside it. A hit lies on such a triangle
// within the box, so in one block's part, as with the grid's cells; the parts are never larger
// than the block's non-empty cells, so the proxies are as tight or tighter.
std::vector<scene::Bounds3d> coverage_parts(const scene::Mesh& rebased,
                                            std::span<const std::uint8_t> hittable,
                                            const scene::Bounds3d& grid_box,
                                            const glm::ivec3& resolution) {
  const int block = coverage_block(resolution);
  const glm::ivec3 blocks = (resolution + (block - 1)) / block;
  const glm::dvec3 block_extent =
      grid_box.extent() / glm::dvec3(resolution) * static_cast<double>(block);
  const auto block_of = [&](const glm::dvec3& p) {
    glm::ivec3 b(0);
    for (int k = 0; k < 3; ++k) {
      if (!(block_extent[k] > 0.0)) continue;
      const double at = std::floor((p[k] - grid_box.lo[k]) / block_extent[k]);
      b[k] = static_cast<int>(std::clamp(at, 0.0, static_cast<double>(blocks[k] - 1)));
    }
    return b;
  };
  const auto index = [&](int x, int y, int z) {
    return static_cast<std::size_t>(x) +
           static_cast<std::size_t>(blocks.x) *
               (static_cast<std::size_t>(y) + static_cast<std::size_t>(blocks.y) * z);
  };
  std::vector<scene::Bounds3d> parts(static_cast<std::size_t>(blocks.x) * blocks.y * blocks.z);
  for (std::size_t t = 0; t < rebased.triangle_count(); ++t) {
    if (!hittable[t]) continue;
    const scene::TriangleCorners c = scene::corners(rebased, t);
    scene::Bounds3d box;
    box.extend(c.a);
    box.extend(c.b);
    box.extend(c.c);
    box = scene::Bounds3d(glm::max(box.lo, grid_box.lo), glm::min(box.hi, grid_box.hi));
    if (box.empty()) continue;
    const glm::ivec3 first = block_of(box.lo);
    const glm::ivec3 last = block_of(box.hi);
    for (int z = first.z; z <= last.z; ++z) {
      for (int y = first.y; y <= last.y; ++y) {
        for (int x = first.x; x <= last.x; ++x) {
          const glm::dvec3 block_lo = grid_box.lo + glm::dvec3(x, y, z) * block_extent;
          const scene::Bounds3d part(glm::max(box.lo, block_lo),
                                     glm::min(box.hi, block_lo + block_extent));
          // A box that block_of's rounding put beside its block is taken whole.
          parts[index(x, y, z)].extend(part.empty() ? box : part);
        }
      }
    }
  }
  std::erase_if(parts, [](const scene::Bounds3d& part) { return part.empty(); });
  return parts;
}

std::string map_name(scene::Traversal traversal) {
  return fmt::format("{} map", scene::to_string(traversal));
}

// Per triangle, 1 unless it has zero area by the reference's exact test on the file's
// positions: such triangles are never hit, as in the reference, and leave the grid's lists and
// the hierarchy.
std::vector<std::uint8_t> hittable_triangles(const scene::Mesh& mesh) {
  std::vector<std::uint8_t> hittable(mesh.triangle_count());
  for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
    const scene::TriangleCorners c = scene::corners(mesh, t);
    hittable[t] = scene::has_zero_area(c.a, c.b, c.c) ? 0 : 1;
  }
  return hittable;
}

void drop_zero_area_triangles(std::span<const std::uint8_t> hittable, scene::UniformGrid& grid) {
  std::vector<std::uint32_t> offsets(grid.cell_offsets.size());
  std::vector<std::uint32_t> lists;
  lists.reserve(grid.cell_triangles.size());
  for (std::size_t c = 0; c < grid.cell_count(); ++c) {
    offsets[c] = static_cast<std::uint32_t>(lists.size());
    for (std::uint32_t t : grid.triangles_in(c)) {
      if (hittable[t]) lists.push_back(t);
    }
  }
  offsets.back() = static_cast<std::uint32_t>(lists.size());
  grid.cell_offsets = std::move(offsets);
  grid.cell_triangles = std::move(lists);
}

PendingBuffer position_texels(const std::vector<glm::vec3>& positions) {
  std::vector<glm::vec4> texels(positions.size());
  for (std::size_t v = 0; v < positions.size(); ++v) texels[v] = glm::vec4(positions[v], 0.0f);
  return {
      "positions", SC_IMAGE_POSITIONS, as_words(std::span<const glm::vec4>(texels)), GL_RGBA32F, 4,
      true};
}

// Per triangle, its corners' indices in canonical order and its id: four words, the texel the
// kernels read (scene_data.glsl's triangle_texel).
std::vector<std::uint32_t> triangle_texels(const scene::Mesh& mesh,
                                           const std::vector<glm::vec3>& positions) {
  std::vector<std::uint32_t> texels(4 * mesh.triangle_count());
  for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
    std::array<std::uint32_t, 3> tri = {mesh.triangles[t].x, mesh.triangles[t].y,
                                        mesh.triangles[t].z};
    // The reference's sorting network, on the float positions the kernel compares.
    auto sort_pair = [&](int i, int j) {
      if (lexicographically_less(positions[tri[j]], positions[tri[i]])) {
        std::swap(tri[i], tri[j]);
      }
    };
    sort_pair(0, 1);
    sort_pair(1, 2);
    sort_pair(0, 1);
    std::copy(tri.begin(), tri.end(), texels.begin() + static_cast<std::ptrdiff_t>(4 * t));
    texels[4 * t + 3] = mesh.id_of(t);
  }
  return texels;
}

// Corners and id, one texel per entry of the grid's lists, so a cell's triangles are
// contiguous texels: a list of indices made each test a lane-by-lane SSBO read and one more
// dependent cache miss (5 % of the 0.94M-triangle bunny's 1024^2 frame, for 16 bytes a list
// entry instead of 4 and no texel per triangle: 5.0 MiB more, 49.5 -> 54.5 MiB).
PendingBuffer list_entry_texels(std::span<const std::uint32_t> texels,
                                const scene::UniformGrid& grid) {
  std::vector<std::uint32_t> listed(4 * grid.cell_triangles.size());
  for (std::size_t r = 0; r < grid.cell_triangles.size(); ++r) {
    std::copy_n(texels.begin() + static_cast<std::ptrdiff_t>(4 * grid.cell_triangles[r]), 4,
                listed.begin() + static_cast<std::ptrdiff_t>(4 * r));
  }
  return {"grid cell triangles", SC_IMAGE_CELL_TRIANGLES, std::move(listed), GL_RGBA32UI, 4, true,
          ReadBy::kGridWalk};
}

// The hierarchy's three arrays (scene/bvh_layout.h), for bvh frames only.
void append_bvh_buffers(scene::BvhLayout layout, std::vector<PendingBuffer>& pending) {
  pending.push_back({"bvh nodes", SC_IMAGE_BVH_NODES, std::move(layout.nodes), GL_RGBA32UI, 4, true,
                     ReadBy::kBvhWalk});
  pending.push_back({"bvh parents", SC_IMAGE_BVH_PARENTS, std::move(layout.parents), GL_R32UI, 1,
                     true, ReadBy::kBvhWalk});
  pending.push_back({"bvh triangles", SC_IMAGE_CELL_TRIANGLES, std::move(layout.triangles),
                     GL_RGBA32UI, 4, true, ReadBy::kBvhWalk});
}

PendingBuffer packed_colors(const scene::Mesh& mesh) {
  std::vector<std::uint32_t> colors(mesh.vertex_count());
  for (std::size_t v = 0; v < mesh.vertex_count(); ++v) {
    const glm::u8vec3& c = mesh.colors[v];
    colors[v] = std::uint32_t{c.r} | (std::uint32_t{c.g} << 8) | (std::uint32_t{c.b} << 16);
  }
  return {"colors", SC_SSBO_COLORS, std::move(colors)};
}

// Each axis's planes rounded to float once: the kernels and the CPU's split lists see the same.
PendingBuffer grid_planes(const scene::UniformGrid& grid) {
  std::vector<float> planes;
  for (int k = 0; k < 3; ++k) {
    for (int i = 0; i <= grid.resolution[k]; ++i) {
      planes.push_back(static_cast<float>(grid.plane(k, i)));
    }
  }
  return {"grid planes", SC_SSBO_PLANES, as_words(std::span<const float>(planes))};
}

}  // namespace

std::vector<std::uint32_t> split_cell_lists(scene::UniformGrid& grid,
                                            std::span<const glm::vec3> positions,
                                            std::span<const glm::uvec3> triangles) {
  constexpr std::uint32_t kMaxCount = (1u << SC_SPLIT_COUNT_BITS) - 1;
  std::vector<std::uint32_t> splits(grid.cell_count(), SC_SPLIT_NONE);
  std::array<std::vector<std::uint32_t>, 3> below, both, above;
  for (std::size_t c = 0; c < grid.cell_count(); ++c) {
    const std::span<std::uint32_t> list(grid.cell_triangles.data() + grid.cell_offsets[c],
                                        grid.cell_triangles.data() + grid.cell_offsets[c + 1]);
    const glm::ivec3 cell = grid.cell_coords(c);
    std::size_t best_cost = list.size();
    int best_axis = -1;
    for (int k = 0; k < 3; ++k) {
      const float mid = 0.5f * (static_cast<float>(grid.plane(k, cell[k])) +
                                static_cast<float>(grid.plane(k, cell[k] + 1)));
      below[k].clear();
      both[k].clear();
      above[k].clear();
      for (std::uint32_t t : list) {
        const glm::uvec3& tri = triangles[t];
        const float lo = std::min({positions[tri.x][k], positions[tri.y][k], positions[tri.z][k]});
        const float hi = std::max({positions[tri.x][k], positions[tri.y][k], positions[tri.z][k]});
        (hi < mid ? below : lo > mid ? above : both)[k].push_back(t);
      }
      // What a ray that stays in one half tests, at worst.
      const std::size_t cost = std::max(below[k].size(), above[k].size()) + both[k].size();
      if (cost < best_cost && below[k].size() <= kMaxCount && both[k].size() <= kMaxCount) {
        best_cost = cost;
        best_axis = k;
      }
    }
    if (best_axis < 0) continue;
    const auto k = static_cast<std::size_t>(best_axis);
    auto out = std::copy(below[k].begin(), below[k].end(), list.begin());
    out = std::copy(both[k].begin(), both[k].end(), out);
    std::copy(above[k].begin(), above[k].end(), out);
    splits[c] = SC_SPLIT_WORD(static_cast<std::uint32_t>(best_axis),
                              static_cast<std::uint32_t>(below[k].size()),
                              static_cast<std::uint32_t>(both[k].size()));
  }
  return splits;
}

std::uint64_t GpuScene::bvh_bytes() const {
  std::uint64_t bytes = 0;
  for (const GpuAllocation& a : allocations_) {
    if (a.name.starts_with("bvh ")) bytes += a.bytes;
  }
  return bytes;
}

bool GpuScene::walks_a_grid() const { return scene::walks_a_grid(traversals_); }

bool GpuScene::supports(scene::Traversal traversal) const {
  return std::find(traversals_.begin(), traversals_.end(), traversal) != traversals_.end();
}

KernelVariant GpuScene::variant(scene::Traversal traversal) const {
  return KernelVariant{traversal, normals_, colors_};
}

int GpuScene::max_walk_steps(scene::Traversal traversal) const {
  if (traversal == scene::Traversal::kBvh) {
    // A walk stands on each node at most once, and takes one more step a leaf.
    return static_cast<int>(
        std::min<std::size_t>(2 * bvh_node_count_ + 1, std::numeric_limits<int>::max()));
  }
  // A grid walk visits at most n_x + n_y + n_z - 2 cells.
  return grid_resolution_.x + grid_resolution_.y + grid_resolution_.z;
}

void GpuScene::bind(scene::Traversal traversal) const {
  const ReadBy walk = traversal == scene::Traversal::kBvh ? ReadBy::kBvhWalk : ReadBy::kGridWalk;
  for (const Buffer& b : common_buffers_) {
    if (b.read_by != ReadBy::kEveryWalk && b.read_by != walk) continue;
    if (b.image_format != 0) {
      glBindImageTexture(static_cast<GLuint>(b.binding), b.texture.id(), 0, GL_FALSE, 0,
                         GL_READ_ONLY, b.image_format);
    } else if (b.texture) {
      glBindTextureUnit(static_cast<GLuint>(b.binding), b.texture.id());
    } else {
      glBindBufferBase(GL_SHADER_STORAGE_BUFFER, static_cast<GLuint>(b.binding), b.buffer.id());
    }
  }
  for (const HeldMap& map : maps_) {
    if (map.traversal == traversal) {
      glBindBufferBase(GL_SHADER_STORAGE_BUFFER, SC_SSBO_EMPTY_SPACE, map.buffer.id());
    }
  }
}

std::uint64_t GpuScene::map_bytes(scene::Traversal traversal) const {
  if (scene::EmptySpaceMap::bytes_per_cell(traversal) == 0) return 0;
  // GL refuses zero-sized storage, and the map is uploaded as whole words.
  const std::uint64_t bytes =
      occupancy_.cell_count() * scene::EmptySpaceMap::bytes_per_cell(traversal);
  return std::max<std::uint64_t>((bytes + 3) / 4, 1) * 4;
}

bool GpuScene::holds_map(scene::Traversal traversal) const {
  return scene::EmptySpaceMap::bytes_per_cell(traversal) == 0 ||
         std::any_of(maps_.begin(), maps_.end(),
                     [&](const HeldMap& m) { return m.traversal == traversal; });
}

bool GpuScene::free_least_recent_map(scene::Traversal keep) {
  const auto least =
      std::min_element(maps_.begin(), maps_.end(), [&](const HeldMap& a, const HeldMap& b) {
        // `keep`'s map sorts last, so it is never the least.
        if ((a.traversal == keep) != (b.traversal == keep)) {
          return b.traversal == keep;
        }
        return a.last_use < b.last_use;
      });
  if (least == maps_.end() || least->traversal == keep) return false;
  const std::string name = map_name(least->traversal);
  std::erase_if(allocations_, [&](const GpuAllocation& a) { return a.name == name; });
  uploaded_bytes_ -= least->bytes;
  logger().debug("scene: the {} ({}) freed", name, format_bytes(least->bytes));
  maps_.erase(least);
  return true;
}

absl::Status GpuScene::ready_map(scene::Traversal traversal, std::uint64_t use) {
  if (!supports(traversal)) {
    return absl::FailedPreconditionError(
        fmt::format("the scene was uploaded without the {} traversal among its traversals",
                    scene::to_string(traversal)));
  }
  for (HeldMap& m : maps_) {
    if (m.traversal == traversal) m.last_use = use;
  }
  if (holds_map(traversal)) return absl::OkStatus();
  // The maps held stay within the widest one's bytes, which the upload counted: so every
  // traversal can run, and the scene never takes more than its footprint.
  const std::uint64_t needed = map_bytes(traversal);
  while (held_map_bytes() + needed > map_bytes(widest_traversal()) &&
         free_least_recent_map(traversal)) {
  }
  const Clock::time_point start = Clock::now();
  const scene::EmptySpaceMap map =
      scene::build_empty_space_map(occupancy_, traversal, map_threads_);
  const std::vector<std::uint32_t> words = bytes_as_words(map.values);
  GlBuffer buffer = make_buffer();
  glNamedBufferStorage(buffer.id(), static_cast<GLsizeiptr>(needed), words.data(), 0);
  if (absl::Status gl =
          check_gl(fmt::format("uploading the {} ({})", map_name(traversal), format_bytes(needed)));
      !gl.ok()) {
    return gl;
  }
  maps_.push_back({traversal, std::move(buffer), needed, use});
  allocations_.push_back({map_name(traversal), needed});
  uploaded_bytes_ += needed;
  const double ms = milliseconds_since(start);
  map_ms_ += ms;
  logger().debug("scene: the {} ({}) built and uploaded in {:.1f} ms", map_name(traversal),
                 format_bytes(needed), ms);
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<GpuScene>> GpuScene::upload(const scene::Mesh& mesh,
                                                           const SceneUploadOptions& options,
                                                           const DeviceInfo& device) {
  const Clock::time_point build_start = Clock::now();
  if (mesh.triangle_count() == 0) {
    return absl::InvalidArgumentError("the scene has no triangles");
  }
  std::unique_ptr<GpuScene> scene(new GpuScene());
  if (absl::Status placed = scene->place(mesh, options); !placed.ok()) return placed;

  // Re-based float positions, and the same values in double for the grid: membership is decided
  // on the geometry the GPU will intersect.
  std::vector<glm::vec3> positions(mesh.vertex_count());
  scene::Mesh rebased;
  rebased.positions.resize(mesh.vertex_count());
  rebased.triangles = mesh.triangles;
  for (std::size_t v = 0; v < mesh.vertex_count(); ++v) {
    positions[v] = glm::vec3(mesh.positions[v] - scene->origin_);
    rebased.positions[v] = glm::dvec3(positions[v]);
  }
  const scene::GridOptions grid_options = scene->capped_grid_options(options.grid, device);
  const std::vector<std::uint8_t> hittable = hittable_triangles(mesh);
  const std::vector<std::uint32_t> texels = triangle_texels(mesh, positions);
  std::vector<PendingBuffer> pending;
  pending.push_back(position_texels(positions));
  std::vector<glm::vec4> coverage;
  scene->place_grid_box();
  if (scene->walks_a_grid()) {
    absl::StatusOr<scene::UniformGrid> built = scene->build_grid(rebased, grid_options);
    if (!built.ok()) return built.status();
    scene::UniformGrid& grid = *built;
    drop_zero_area_triangles(hittable, grid);
    std::vector<std::uint32_t> splits = split_cell_lists(grid, positions, mesh.triangles);
    scene->grid_resolution_ = grid.resolution;
    scene->grid_references_ = grid.reference_count();
    coverage = scene->place_coverage(coverage_parts(grid), grid.cell_size);
    pending.push_back(list_entry_texels(texels, grid));
    pending.push_back(grid_planes(grid));
    scene->occupancy_ = scene::GridOccupancy::of(grid);
    scene->map_threads_ = grid_options.threads;
    pending.push_back({"grid cell offsets", SC_IMAGE_CELL_OFFSETS, std::move(grid.cell_offsets),
                       GL_R32UI, 1, true, ReadBy::kGridWalk});
    // 4 bytes a cell (1.88M cells, 7.2 MiB, on the 0.94M-triangle bunny) for a third fewer
    // triangle tests a ray.
    pending.push_back({"grid cell splits", SC_IMAGE_CELL_SPLITS, std::move(splits), GL_R32UI, 1,
                       true, ReadBy::kGridWalk});
  } else {
    // The hierarchy alone: no grid, its proxies over the grid a grid walk would have had.
    const glm::ivec3 resolution =
        scene::grid_resolution(scene->grid_box(), mesh.triangle_count(), grid_options);
    scene->grid_resolution_ = glm::ivec3(0);
    coverage =
        scene->place_coverage(coverage_parts(rebased, hittable, scene->grid_box(), resolution),
                              scene->grid_box().extent() / glm::dvec3(resolution));
  }
  if (scene->supports(scene::Traversal::kBvh)) {
    const Clock::time_point bvh_start = Clock::now();
    scene::BvhLayout layout =
        scene::build_bvh_layout(positions, texels, hittable, grid_options.threads);
    // The walk's state keeps a position in 30 bits (bvh.glsl's walk_state).
    if (layout.node_count() >= (std::size_t{1} << 30)) {
      return absl::ResourceExhaustedError(
          fmt::format("the hierarchy of {} triangles has {} nodes, more than its walk addresses "
                      "(2^30)",
                      layout.triangle_count(), layout.node_count()));
    }
    scene->bvh_node_count_ = layout.node_count();
    scene->bvh_depth_ = layout.depth;
    scene->bvh_build_ms_ = milliseconds_since(bvh_start);
    logger().debug("scene: bvh of {} nodes over {} triangles, {} levels, built in {:.1f} ms",
                   layout.node_count(), layout.triangle_count(), layout.depth + 1,
                   scene->bvh_build_ms_);
    append_bvh_buffers(std::move(layout), pending);
  }
  if (scene->normals_) {
    pending.push_back(
        {"normals", SC_SSBO_NORMALS, as_words(std::span<const glm::vec3>(mesh.normals))});
  }
  if (scene->colors_) pending.push_back(packed_colors(mesh));
  pending.push_back(scene->cluster_cell_boxes(options));
  pending.push_back({"coverage boxes", SC_TEXTURE_COVERAGE_BOXES,
                     as_words(std::span<const glm::vec4>(coverage)), GL_RGBA32F, 4});
  scene->build_ms_ = milliseconds_since(build_start);

  if (absl::Status fits = scene->count_allocations(pending, device); !fits.ok()) return fits;
  if (absl::Status uploaded = scene->upload_buffers(pending); !uploaded.ok()) return uploaded;
  const glm::ivec3& n = scene->grid_resolution_;
  logger().info(
      "scene: {} triangles, {} vertices, {}, {} on the GPU (built in {:.1f} ms, uploaded in "
      "{:.1f} ms)",
      mesh.triangle_count(), mesh.vertex_count(),
      scene->walks_a_grid()
          ? fmt::format("grid {}x{}x{} with {} references", n.x, n.y, n.z, scene->grid_references_)
          : fmt::format("hierarchy of {} nodes, no grid", scene->bvh_node_count_),
      format_bytes(scene->uploaded_bytes_), scene->build_ms_, scene->upload_ms_);
  return scene;
}

absl::Status GpuScene::place(const scene::Mesh& mesh, const SceneUploadOptions& options) {
  scene_box_ = options.scene_box.value_or(mesh.bounds());
  if (!options.cluster_cells.empty()) {
    if (options.cluster_cell >= options.cluster_cells.size()) {
      return absl::InvalidArgumentError(
          fmt::format("cluster cell {} of {}", options.cluster_cell, options.cluster_cells.size()));
    }
    if (options.cluster_cells.size() >= SC_RAY_FROM_EYE) {
      return absl::InvalidArgumentError(fmt::format(
          "{} cluster cells; at most {}", options.cluster_cells.size(), SC_RAY_FROM_EYE - 1u));
    }
    cluster_cell_count_ = static_cast<std::uint32_t>(options.cluster_cells.size());
    cluster_cell_ = options.cluster_cell;
  }
  cell_ = !options.cluster_cells.empty() ? options.cluster_cells[options.cluster_cell]
                                         : options.cell.value_or(scene_box_);
  if (scene_box_.empty() || !finite(scene_box_) || cell_.empty() || !finite(cell_)) {
    return absl::InvalidArgumentError("the scene box or cell is empty or not finite");
  }
  origin_ = options.origin.value_or(rebasing_origin(scene_box_));
  normals_ = mesh.has_normals();
  colors_ = mesh.has_colors();
  traversals_ =
      options.traversals.empty() ? std::vector{scene::Traversal::kDda} : options.traversals;
  memory_budget_ = options.memory_budget;
  return absl::OkStatus();
}

scene::GridOptions GpuScene::capped_grid_options(const scene::GridOptions& options,
                                                 const DeviceInfo& device) const {
  // The SSBO limit caps the grid: no map (nor the offsets) may outgrow one block.
  scene::GridOptions capped = options;
  std::size_t widest_cell_bytes = 4;  // the offsets
  for (scene::Traversal t : traversals_) {
    widest_cell_bytes = std::max(widest_cell_bytes, scene::EmptySpaceMap::bytes_per_cell(t));
  }
  const auto cells_that_fit =
      static_cast<std::uint64_t>(device.max_shader_storage_block_size) / widest_cell_bytes;
  if (cells_that_fit < capped.max_cells) {
    logger().debug("grid capped at {} cells: {} per cell must fit one {} shader storage block",
                   cells_that_fit, widest_cell_bytes,
                   format_bytes(static_cast<std::uint64_t>(device.max_shader_storage_block_size)));
    capped.max_cells = std::max<std::uint64_t>(cells_that_fit, 1);
  }
  return capped;
}

void GpuScene::place_grid_box() {
  // The cell widened by the margin, rounded outward to float: the grid's first and last planes.
  const glm::dvec3 margin(cell_margin(scene_box_));
  round_outward(scene::Bounds3d(cell_.lo - margin - origin_, cell_.hi + margin - origin_), grid_lo_,
                grid_hi_);
}

absl::StatusOr<scene::UniformGrid> GpuScene::build_grid(const scene::Mesh& rebased,
                                                        const scene::GridOptions& options) {
  return scene::build_grid(rebased, grid_box(), options);
}

std::vector<glm::vec4> GpuScene::place_coverage(const std::vector<scene::Bounds3d>& parts,
                                                const glm::dvec3& cell_size) {
  coverage_margin_ = std::max({cell_size.x, cell_size.y, cell_size.z, hit_tolerance(scene_box_)});
  scene::Bounds3d bounds;
  std::vector<glm::vec4> boxes;
  for (const scene::Bounds3d& part : parts) {
    const scene::Bounds3d box(part.lo - coverage_margin_, part.hi + coverage_margin_);
    bounds.extend(box);
    boxes.push_back(outward(box.lo, -std::numeric_limits<float>::infinity()));
    boxes.push_back(outward(box.hi, std::numeric_limits<float>::infinity()));
  }
  coverage_box_count_ = static_cast<std::uint32_t>(parts.size());
  coverage_bounds_ = scene::Bounds3d(bounds.lo + origin_, bounds.hi + origin_);
  return boxes;
}

detail::PendingBuffer GpuScene::cluster_cell_boxes(const SceneUploadOptions& options) const {
  // Re-based in double exactly as the frame block's cell (gpu/renderer.cpp), so a cell's
  // exit is the same double whether the cell or its neighbour computes it.
  std::vector<glm::dvec4> cells;
  const std::vector<scene::Bounds3d> own = {cell_};
  for (const scene::Bounds3d& c : options.cluster_cells.empty() ? own : options.cluster_cells) {
    cells.push_back(glm::dvec4(c.lo - origin_, 0.0));
    cells.push_back(glm::dvec4(c.hi - origin_, 0.0));
  }
  return {"cluster cells", SC_SSBO_CELLS, as_words(std::span<const glm::dvec4>(cells))};
}

scene::Traversal GpuScene::widest_traversal() const {
  scene::Traversal widest = scene::Traversal::kDda;
  for (scene::Traversal t : traversals_) {
    if (scene::EmptySpaceMap::bytes_per_cell(t) > scene::EmptySpaceMap::bytes_per_cell(widest)) {
      widest = t;
    }
  }
  return widest;
}

std::uint64_t GpuScene::held_map_bytes() const {
  std::uint64_t bytes = 0;
  for (const HeldMap& m : maps_) bytes += m.bytes;
  return bytes;
}

std::uint64_t GpuScene::footprint_bytes() const {
  return uploaded_bytes_ - held_map_bytes() + map_bytes(widest_traversal());
}

absl::Status GpuScene::count_allocations(const std::vector<PendingBuffer>& pending,
                                         const DeviceInfo& device) {
  // Every allocation is checked before anything is uploaded, and beside them the widest map a
  // frame may ask for: a scene is not loaded where one of its traversals could not run.
  std::uint64_t total = 0;
  std::string largest_name;
  std::uint64_t largest_bytes = 0;
  std::string items;
  const auto count = [&](const std::string& name, std::uint64_t bytes) {
    total += bytes;
    if (bytes > largest_bytes) {
      largest_name = name;
      largest_bytes = bytes;
    }
    items += fmt::format("{}{} {}", items.empty() ? "" : ", ", name, format_bytes(bytes));
  };
  for (const PendingBuffer& p : pending) {
    allocations_.push_back({p.name, p.bytes()});
    count(p.name, p.bytes());
    if (p.texel_format == 0 &&
        p.bytes() > static_cast<std::uint64_t>(device.max_shader_storage_block_size)) {
      return absl::ResourceExhaustedError(fmt::format(
          "the {} ({}) exceed the largest shader storage block of {} ({})", p.name,
          format_bytes(p.bytes()), device.renderer,
          format_bytes(static_cast<std::uint64_t>(device.max_shader_storage_block_size))));
    }
    if (p.texel_format != 0 && p.words.size() / p.texel_words >
                                   static_cast<std::uint64_t>(device.max_texture_buffer_size)) {
      return absl::ResourceExhaustedError(fmt::format(
          "the {} ({} texels) exceed the largest buffer texture of {} ({} texels)", p.name,
          p.words.size() / p.texel_words, device.renderer, device.max_texture_buffer_size));
    }
  }
  const scene::Traversal widest = widest_traversal();
  if (widest != scene::Traversal::kDda) {
    count(fmt::format("{} (built on first use)", map_name(widest)), map_bytes(widest));
  }
  if (memory_budget_ != 0 && total > memory_budget_) {
    return absl::ResourceExhaustedError(fmt::format(
        "the scene needs {} of GPU memory, over the budget of {}: the {} ({}) would not fit "
        "beside the rest ({}); all items: {}",
        format_bytes(total), format_bytes(memory_budget_), largest_name,
        format_bytes(largest_bytes), format_bytes(total - largest_bytes), items));
  }
  return absl::OkStatus();
}

absl::Status GpuScene::upload_buffers(std::vector<PendingBuffer>& pending) {
  const Clock::time_point upload_start = Clock::now();
  for (PendingBuffer& p : pending) {
    GlBuffer buffer = make_buffer();
    glNamedBufferStorage(buffer.id(), static_cast<GLsizeiptr>(p.bytes()),
                         p.words.empty() ? nullptr : p.words.data(), 0);
    if (absl::Status gl =
            check_gl(fmt::format("uploading the {} ({})", p.name, format_bytes(p.bytes())));
        !gl.ok()) {
      return gl;
    }
    uploaded_bytes_ += p.bytes();
    GlTexture texture;
    if (p.texel_format != 0) {
      texture = make_texture(GL_TEXTURE_BUFFER);
      glTextureBuffer(texture.id(), p.texel_format, buffer.id());
      if (absl::Status gl = check_gl(fmt::format("making the {} a buffer texture", p.name));
          !gl.ok()) {
        return gl;
      }
    }
    common_buffers_.push_back({p.binding, std::move(buffer), std::move(texture),
                               p.image ? p.texel_format : 0, p.read_by});
    p.words = {};
  }
  glFinish();
  upload_ms_ = milliseconds_since(upload_start);
  return absl::OkStatus();
}

}  // namespace shardcast::gpu
