#include "gpu/bvh_layout.h"

#include <glm/common.hpp>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <limits>

namespace shardcast::gpu {
namespace {

constexpr int kBinCount = 16;
// A box test pair against a triangle test, in the SAH's units.
constexpr float kTraversalCost = 0.5f;
constexpr float kInfinity = std::numeric_limits<float>::infinity();

struct Box {
  glm::vec3 lo{kInfinity};
  glm::vec3 hi{-kInfinity};

  void grow(const glm::vec3& p) {
    lo = glm::min(lo, p);
    hi = glm::max(hi, p);
  }
  void grow(const Box& b) {
    lo = glm::min(lo, b.lo);
    hi = glm::max(hi, b.hi);
  }
  bool empty() const { return lo.x > hi.x; }
  // Half the surface area: the SAH compares ratios.
  float half_area() const {
    if (empty()) return 0.0f;
    const glm::vec3 e = hi - lo;
    return e.x * e.y + e.y * e.z + e.z * e.x;
  }
};

struct Node {
  Box box;
  std::uint32_t first = 0;  // first child, or first triangle of a leaf
  std::uint32_t count = 0;  // 0 for an interior node
};

struct Task {
  std::uint32_t node = 0;
  std::uint32_t begin = 0;
  std::uint32_t end = 0;
  int depth = 0;
};

class Builder {
 public:
  Builder(std::span<const glm::vec3> positions, std::span<const std::uint32_t> texels,
          std::span<const std::uint8_t> hittable) {
    const std::size_t triangles = hittable.size();
    for (std::size_t t = 0; t < triangles; ++t) {
      if (hittable[t] == 0) continue;
      Box box;
      for (int k = 0; k < 3; ++k) box.grow(positions[texels[4 * t + static_cast<std::size_t>(k)]]);
      order_.push_back(static_cast<std::uint32_t>(t));
      boxes_.push_back(box);
      centroids_.push_back(0.5f * (box.lo + box.hi));
    }
  }

  bool empty() const { return order_.empty(); }
  const std::vector<std::uint32_t>& order() const { return order_; }

  // The tree in pair order, depth first (the first child's subtree before the second's, so a
  // subtree's nodes and triangles lie close together).
  std::vector<Node> build(std::vector<std::uint32_t>& parents, int& depth) {
    std::vector<Node> nodes(1);
    std::vector<Task> stack = {{0, 0, static_cast<std::uint32_t>(order_.size()), 0}};
    depth = 0;
    while (!stack.empty()) {
      const Task task = stack.back();
      stack.pop_back();
      Box bounds, centroid_bounds;
      for (std::uint32_t i = task.begin; i < task.end; ++i) {
        bounds.grow(boxes_[i]);
        centroid_bounds.grow(centroids_[i]);
      }
      nodes[task.node].box = bounds;
      const std::uint32_t middle = split(task, bounds, centroid_bounds);
      if (middle == task.begin) {
        nodes[task.node].first = task.begin;
        nodes[task.node].count = task.end - task.begin;
        depth = std::max(depth, task.depth);
        continue;
      }
      const auto first_child = static_cast<std::uint32_t>(nodes.size());
      parents.push_back(task.node);
      nodes.resize(nodes.size() + 2);
      nodes[task.node].first = first_child;
      nodes[task.node].count = 0;
      stack.push_back({first_child + 1, middle, task.end, task.depth + 1});
      stack.push_back({first_child, task.begin, middle, task.depth + 1});
    }
    return nodes;
  }

 private:
  // Where [begin, end) splits (its entries reordered so), or `begin` for a leaf.
  std::uint32_t split(const Task& task, const Box& bounds, const Box& centroid_bounds) {
    const std::uint32_t count = task.end - task.begin;
    if (count <= 1) return task.begin;
    // Halving takes bit_width(count - 1) - 2 levels to leaves of 4 or fewer; once the levels
    // left come to that, halve, whatever the SAH would do.
    if (kBvhMaxDepth - task.depth <= static_cast<int>(std::bit_width(count - 1u))) {
      return count <= kBvhLeafTriangles ? task.begin : task.begin + count / 2;
    }

    struct Bin {
      Box box;
      std::uint32_t count = 0;
    };
    float best_cost = kInfinity;
    int best_axis = -1;
    int best_bin = 0;
    for (int axis = 0; axis < 3; ++axis) {
      const float lo = centroid_bounds.lo[axis];
      const float extent = centroid_bounds.hi[axis] - lo;
      if (!(extent > 0.0f)) continue;
      std::array<Bin, kBinCount> bins{};
      for (std::uint32_t i = task.begin; i < task.end; ++i) {
        Bin& bin = bins[static_cast<std::size_t>(bin_of(centroids_[i][axis], lo, extent))];
        bin.box.grow(boxes_[i]);
        ++bin.count;
      }
      // Sweep from above: the cost of the boxes above each plane, then from below.
      std::array<float, kBinCount> above_cost{};
      Box above;
      std::uint32_t above_count = 0;
      for (int b = kBinCount - 1; b > 0; --b) {
        above.grow(bins[static_cast<std::size_t>(b)].box);
        above_count += bins[static_cast<std::size_t>(b)].count;
        above_cost[static_cast<std::size_t>(b)] =
            above.half_area() * static_cast<float>(above_count);
      }
      Box below;
      std::uint32_t below_count = 0;
      for (int b = 1; b < kBinCount; ++b) {
        below.grow(bins[static_cast<std::size_t>(b - 1)].box);
        below_count += bins[static_cast<std::size_t>(b - 1)].count;
        if (below_count == 0 || below_count == count) continue;
        const float cost =
            below.half_area() * static_cast<float>(below_count) + above_cost[static_cast<std::size_t>(b)];
        if (cost < best_cost) {
          best_cost = cost;
          best_axis = axis;
          best_bin = b;
        }
      }
    }

    const float area = bounds.half_area();
    const float leaf_cost = static_cast<float>(count);
    const float split_cost = kTraversalCost + (area > 0.0f ? best_cost / area : 0.0f);
    if (count <= kBvhLeafTriangles && (best_axis < 0 || leaf_cost <= split_cost)) {
      return task.begin;
    }
    if (best_axis < 0) {
      // Every centroid coincides: no plane separates them, and a big leaf would be slow, so
      // halve the range as it stands.
      return task.begin + count / 2;
    }
    const float lo = centroid_bounds.lo[best_axis];
    const float extent = centroid_bounds.hi[best_axis] - lo;
    std::uint32_t middle = task.begin;
    for (std::uint32_t i = task.begin; i < task.end; ++i) {
      if (bin_of(centroids_[i][best_axis], lo, extent) < best_bin) {
        std::swap(order_[i], order_[middle]);
        std::swap(boxes_[i], boxes_[middle]);
        std::swap(centroids_[i], centroids_[middle]);
        ++middle;
      }
    }
    return middle;
  }

  static int bin_of(float centroid, float lo, float extent) {
    const double position =
        (static_cast<double>(centroid) - lo) / static_cast<double>(extent) * kBinCount;
    return std::clamp(static_cast<int>(position), 0, kBinCount - 1);
  }

  std::vector<std::uint32_t> order_;  // entry i: the triangle (index into the texels)
  std::vector<Box> boxes_;            // entry i's float box
  std::vector<glm::vec3> centroids_;
};

// `box` widened by its margin (bvh_box_margin) on every side, each bound rounded outward.
Box widened(const Box& box) {
  float magnitude = 0.0f;
  for (int k = 0; k < 3; ++k) {
    magnitude = std::max({magnitude, std::abs(box.lo[k]), std::abs(box.hi[k])});
  }
  const double margin = bvh_box_margin(magnitude);
  Box out;
  for (int k = 0; k < 3; ++k) {
    const double lo = static_cast<double>(box.lo[k]) - margin;
    const double hi = static_cast<double>(box.hi[k]) + margin;
    out.lo[k] = static_cast<float>(lo);
    if (static_cast<double>(out.lo[k]) > lo) out.lo[k] = std::nextafter(out.lo[k], -kInfinity);
    out.hi[k] = static_cast<float>(hi);
    if (static_cast<double>(out.hi[k]) < hi) out.hi[k] = std::nextafter(out.hi[k], kInfinity);
  }
  return out;
}

}  // namespace

BvhLayout build_bvh_layout(std::span<const glm::vec3> positions,
                           std::span<const std::uint32_t> triangle_texels,
                           std::span<const std::uint8_t> hittable) {
  BvhLayout layout;
  Builder builder(positions, triangle_texels, hittable);
  if (builder.empty()) {
    // A root whose box is a point no ray reaches within a scene's reach: the walk ends at once.
    const auto far = std::bit_cast<std::uint32_t>(std::numeric_limits<float>::max());
    layout.nodes = {far, far, far, 0, far, far, far, 0};
    return layout;
  }
  const std::vector<Node> nodes = builder.build(layout.parents, layout.depth);

  layout.nodes.reserve(8 * nodes.size());
  for (const Node& node : nodes) {
    const Box box = widened(node.box);
    for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.lo[k]));
    layout.nodes.push_back(node.first);
    for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.hi[k]));
    layout.nodes.push_back(node.count);
  }
  const std::vector<std::uint32_t>& order = builder.order();
  layout.triangles.reserve(4 * order.size());
  for (std::uint32_t t : order) {
    const auto texel = triangle_texels.subspan(4 * std::size_t{t}, 4);
    layout.triangles.insert(layout.triangles.end(), texel.begin(), texel.end());
  }
  return layout;
}

std::uint64_t bvh_layout_bytes_bound(std::uint64_t triangles) {
  if (triangles == 0) return 0;
  const std::uint64_t nodes = 2 * triangles - 1;
  const std::uint64_t pairs = triangles - 1;
  return 4 * (8 * nodes + pairs + 4 * triangles);
}

}  // namespace shardcast::gpu
