#include "scene/bvh_layout.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <glm/common.hpp>
#include <limits>
#include <thread>
#include <vector>

namespace shardcast::scene {
namespace {

constexpr int kBinCount = 16;
// A step (a pair of box tests) against a triangle test, in the SAH's units. On llvmpipe both are
// a few per-lane gathers: 2 gave the fastest frames of 0.5, 1 and 2 on the bunny at 1024^2 and
// 512^2 (interleaved, render_bench), and 0.72 positions a triangle where 0.5 gave 1.76.
constexpr float kTraversalCost = 2.0f;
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
  Box bounds;           // of the entries' boxes
  Box centroid_bounds;  // of their centroids
};

// A subtree built on its own: its nodes numbered from its root (0), its pairs' parents, and
// its deepest leaf's depth below the whole tree's root.
struct Subtree {
  std::vector<Node> nodes;
  std::vector<std::uint32_t> parents;
  int depth = 0;
};

// Entries at which the root's two subtrees are built on two threads; below, a thread costs
// more than it saves.
constexpr std::uint32_t kParallelEntries = 16384;

// Which of kBinCount bins along each axis a centroid falls in: a multiply, not a division, the
// same in the binning and the partition.
class Binning {
 public:
  Binning(const Box& centroid_bounds, int count) : lo_(centroid_bounds.lo), count_(count) {
    for (int k = 0; k < 3; ++k) {
      const float extent = centroid_bounds.hi[k] - centroid_bounds.lo[k];
      scale_[k] = extent > 0.0f ? static_cast<float>(count) / extent : 0.0f;
    }
  }
  int count() const { return count_; }
  bool splits(int axis) const { return scale_[axis] > 0.0f && std::isfinite(scale_[axis]); }
  int bin(int axis, float centroid) const {
    const float position = (centroid - lo_[axis]) * scale_[axis];
    return std::clamp(static_cast<int>(position), 0, count_ - 1);
  }

 private:
  glm::vec3 lo_;
  int count_;
  glm::vec3 scale_{0.0f};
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
  // subtree's nodes and triangles lie close together). With two threads and a large root,
  // the root's subtrees are built apart, each over its own range of the entries, and joined in
  // that same order: the tree is the one a thread builds, to the bit.
  std::vector<Node> build(std::vector<std::uint32_t>& parents, int& depth, int threads) {
    Task root;
    root.end = static_cast<std::uint32_t>(order_.size());
    grow_bounds(root);
    if (threads < 2 || root.end < kParallelEntries) {
      Subtree whole = build_subtree(root);
      parents = std::move(whole.parents);
      depth = whole.depth;
      return std::move(whole.nodes);
    }
    std::array<Task, 2> children;
    if (!split(root, children)) {
      depth = 0;
      return {leaf(root)};
    }
    Subtree first;
    std::thread builder([&] { first = build_subtree(children[0]); });
    Subtree second = build_subtree(children[1]);
    builder.join();
    // Node i >= 1 of the first subtree becomes 3 + i - 1, of the second 3 + |first| - 1 + i - 1;
    // each subtree's root becomes 1 or 2, its pair j the whole tree's 1 + j or 1 + |first| / 2
    // + j.
    const auto first_size = static_cast<std::uint32_t>(first.nodes.size());
    const auto global = [&](std::uint32_t side, std::uint32_t local) -> std::uint32_t {
      if (local == 0) return 1 + side;
      return (side == 0 ? 2 : 1 + first_size) + local;
    };
    std::vector<Node> nodes = {Node{root.bounds, 1, 0}};
    nodes.reserve(first.nodes.size() + second.nodes.size() + 1);
    parents = {0};
    for (std::uint32_t side = 0; side < 2; ++side) {
      const Subtree& sub = side == 0 ? first : second;
      Node subtree_root = sub.nodes[0];
      if (subtree_root.count == 0) subtree_root.first = global(side, subtree_root.first);
      nodes.push_back(subtree_root);
    }
    for (std::uint32_t side = 0; side < 2; ++side) {
      const Subtree& sub = side == 0 ? first : second;
      for (std::size_t i = 1; i < sub.nodes.size(); ++i) {
        Node node = sub.nodes[i];
        if (node.count == 0) node.first = global(side, node.first);
        nodes.push_back(node);
      }
      for (std::uint32_t parent : sub.parents) parents.push_back(global(side, parent));
    }
    depth = std::max(first.depth, second.depth);
    return nodes;
  }

 private:
  void grow_bounds(Task& task) const {
    task.bounds = Box{};
    task.centroid_bounds = Box{};
    for (std::uint32_t i = task.begin; i < task.end; ++i) {
      task.bounds.grow(boxes_[i]);
      task.centroid_bounds.grow(centroids_[i]);
    }
  }

  static Node leaf(const Task& task) {
    return Node{task.bounds, task.begin, task.end - task.begin};
  }

  // The subtree under `root` (its bounds set), numbered from it; entries stay in its range.
  Subtree build_subtree(const Task& root) {
    Subtree sub;
    sub.nodes.resize(1);
    Task top = root;
    top.node = 0;
    std::vector<Task> stack = {top};
    while (!stack.empty()) {
      const Task task = stack.back();
      stack.pop_back();
      std::array<Task, 2> children;
      if (!split(task, children)) {
        sub.nodes[task.node] = leaf(task);
        sub.depth = std::max(sub.depth, task.depth);
        continue;
      }
      const auto first_child = static_cast<std::uint32_t>(sub.nodes.size());
      sub.parents.push_back(task.node);
      sub.nodes.resize(sub.nodes.size() + 2);
      sub.nodes[task.node] = Node{task.bounds, first_child, 0};
      children[0].node = first_child;
      children[1].node = first_child + 1;
      stack.push_back(children[1]);
      stack.push_back(children[0]);
    }
    return sub;
  }

  // Splits `task`'s range in two (its entries reordered so) and sets the children's ranges,
  // depths and bounds; false for a leaf. The bounds come from a scan of each child's entries:
  // on the 0.94M-triangle bunny that is faster than carrying the centroids' bounds in the
  // bins (520 against 670 ms).
  bool split(const Task& task, std::array<Task, 2>& children) {
    const std::uint32_t middle = split_point(task);
    if (middle == task.begin) return false;
    children[0].begin = task.begin;
    children[0].end = middle;
    children[1].begin = middle;
    children[1].end = task.end;
    for (Task& child : children) {
      child.depth = task.depth + 1;
      grow_bounds(child);
    }
    return true;
  }

  // Where [begin, end) splits (its entries reordered so), or `begin` for a leaf.
  std::uint32_t split_point(const Task& task) {
    const Box& bounds = task.bounds;
    const Box& centroid_bounds = task.centroid_bounds;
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
    // The centroids' longest axis alone is binned, as pbrt-v4's builder does: 0.67-0.80x the
    // build of all three on the 0.94M-triangle bunny, for 5 % more nodes. A range of fewer
    // entries than kBinCount gets a bin an entry (most ranges are a few triangles, near the
    // leaves).
    const Binning binning(centroid_bounds, static_cast<int>(std::min<std::uint32_t>(
                                               kBinCount, std::max<std::uint32_t>(count, 2))));
    const glm::vec3 extent = centroid_bounds.hi - centroid_bounds.lo;
    const int axis =
        extent.x >= extent.y ? (extent.x >= extent.z ? 0 : 2) : (extent.y >= extent.z ? 1 : 2);
    std::array<Bin, kBinCount> axis_bins;
    float best_cost = kInfinity;
    int best_axis = -1;
    int best_bin = 0;
    if (binning.splits(axis)) {
      for (std::uint32_t i = task.begin; i < task.end; ++i) {
        Bin& bin = axis_bins[static_cast<std::size_t>(binning.bin(axis, centroids_[i][axis]))];
        bin.box.grow(boxes_[i]);
        ++bin.count;
      }
      // Sweep from above: the cost of the boxes above each plane, then from below.
      std::array<float, kBinCount> above_cost;
      Box above;
      std::uint32_t above_count = 0;
      for (int b = binning.count() - 1; b > 0; --b) {
        above.grow(axis_bins[static_cast<std::size_t>(b)].box);
        above_count += axis_bins[static_cast<std::size_t>(b)].count;
        above_cost[static_cast<std::size_t>(b)] =
            above.half_area() * static_cast<float>(above_count);
      }
      Box below;
      std::uint32_t below_count = 0;
      for (int b = 1; b < binning.count(); ++b) {
        below.grow(axis_bins[static_cast<std::size_t>(b - 1)].box);
        below_count += axis_bins[static_cast<std::size_t>(b - 1)].count;
        if (below_count == 0 || below_count == count) continue;
        const float cost = below.half_area() * static_cast<float>(below_count) +
                           above_cost[static_cast<std::size_t>(b)];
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
    std::uint32_t middle = task.begin;
    for (std::uint32_t i = task.begin; i < task.end; ++i) {
      if (binning.bin(best_axis, centroids_[i][best_axis]) < best_bin) {
        std::swap(order_[i], order_[middle]);
        std::swap(boxes_[i], boxes_[middle]);
        std::swap(centroids_[i], centroids_[middle]);
        ++middle;
      }
    }
    return middle;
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

// A point no ray reaches within a scene's reach.
Box unreachable_box() {
  Box box;
  box.lo = box.hi = glm::vec3(std::numeric_limits<float>::max());
  return box;
}

}  // namespace

BvhLayout build_bvh_layout(std::span<const glm::vec3> positions,
                           std::span<const std::uint32_t> triangle_texels,
                           std::span<const std::uint8_t> hittable, int threads) {
  BvhLayout layout;
  Builder builder(positions, triangle_texels, hittable);
  if (builder.empty()) {
    // A root no ray meets, and the walk ends at once; its pair as any other.
    for (int i = 0; i < 2; ++i) {
      const Box box = unreachable_box();
      for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.lo[k]));
      layout.nodes.push_back(0);
      for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.hi[k]));
      layout.nodes.push_back(0);
    }
    layout.parents = {0};
    return layout;
  }
  std::vector<std::uint32_t> build_parents;
  const std::vector<Node> nodes = builder.build(build_parents, layout.depth, threads);

  // The build numbers the root 0 and pair k's nodes 2k + 1 and 2k + 2; the layout puts node
  // n >= 1 at position n + 1, so that pair k + 1 holds positions 2k + 2 and 2k + 3, and the
  // root's pair (0) holds the root and a node no walk reaches.
  const auto position = [](std::uint32_t n) { return n == 0 ? 0 : n + 1; };
  const auto emit = [&layout](const Box& box, std::uint32_t ref, std::uint32_t count) {
    for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.lo[k]));
    layout.nodes.push_back(ref);
    for (int k = 0; k < 3; ++k) layout.nodes.push_back(std::bit_cast<std::uint32_t>(box.hi[k]));
    layout.nodes.push_back(count);
  };
  layout.nodes.reserve(8 * (nodes.size() + 1));
  for (std::size_t n = 0; n < nodes.size(); ++n) {
    const Node& node = nodes[n];
    // An interior node refers to its children's pair, a leaf to its first triangle.
    emit(widened(node.box), node.count == 0 ? position(node.first) / 2 : node.first, node.count);
    if (n == 0) emit(unreachable_box(), 0, 0);
  }
  layout.parents.reserve(build_parents.size() + 1);
  layout.parents.push_back(0);  // the root's pair has no parent
  for (std::uint32_t parent : build_parents) layout.parents.push_back(position(parent));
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
  const std::uint64_t nodes = 2 * triangles;  // the root's pair's second position too
  const std::uint64_t pairs = triangles;
  return 4 * (8 * nodes + pairs + 4 * triangles);
}

}  // namespace shardcast::scene
