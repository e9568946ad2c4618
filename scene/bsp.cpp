#include "scene/bsp.h"

#include <algorithm>
#include <limits>
#include <numeric>

#include <fmt/format.h>

#include <cmath>

#include "scene/overlap.h"
#include "scene/ply.h"

namespace shardcast::scene {
namespace {

struct Builder {
  std::span<const glm::dvec3> points;
  std::vector<std::uint32_t> order;  // point indices, partitioned in place as nodes split
  BspTree tree;
  std::span<const double> weights;  // empty: every point weighs 1
  std::uint64_t max_cell_points = std::numeric_limits<std::uint64_t>::max();

  // Builds the subtree for order[begin, end) inside `box` with `cells` cells of `leaves_per_cell`
  // leaves each; returns its node index. The cells are cut first, as a tree of `cells` leaves
  // would cut them, then each cell into its leaves: a cell's leaves are consecutive, and one leaf
  // a cell is the tree of `cells` leaves itself.
  std::uint32_t build(std::size_t begin, std::size_t end, const Bounds3d& box, std::uint32_t cells,
                      std::uint32_t leaves_per_cell) {
    if (cells == 1 && leaves_per_cell > 1) return build(begin, end, box, leaves_per_cell, 1);
    const auto index = static_cast<std::uint32_t>(tree.nodes.size());
    tree.nodes.emplace_back();
    if (cells == 1) {
      tree.nodes[index].cell = static_cast<std::uint32_t>(tree.cells.size());
      tree.cells.push_back(box);
      return index;
    }
    const int axis = box.longest_axis();
    const std::uint32_t left_cells = (cells + 1) / 2;
    const double plane = split_plane(begin, end, box, axis, left_cells, cells);

    auto first_right = std::partition(
        order.begin() + static_cast<std::ptrdiff_t>(begin),
        order.begin() + static_cast<std::ptrdiff_t>(end),
        [&](std::uint32_t i) { return points[i][axis] < plane; });
    const auto middle = static_cast<std::size_t>(first_right - order.begin());

    Bounds3d left_box = box, right_box = box;
    left_box.hi[axis] = plane;
    right_box.lo[axis] = plane;
    const std::uint32_t left = build(begin, middle, left_box, left_cells, leaves_per_cell);
    const std::uint32_t right =
        build(middle, end, right_box, cells - left_cells, leaves_per_cell);
    BspNode& node = tree.nodes[index];
    node.axis = axis;
    node.plane = plane;
    node.left = left;
    node.right = right;
    return index;
  }

  // The division point of a weighted split: the first element of the right part once the
  // node's points are sorted (which this does), the left's weight within its leaves' share,
  // kept where both sides' cells can hold their points.
  std::size_t weighted_division(std::size_t begin, std::size_t end, std::uint32_t left_leaves,
                                std::uint32_t leaves, const auto& less) {
    auto first = order.begin() + static_cast<std::ptrdiff_t>(begin);
    auto last = order.begin() + static_cast<std::ptrdiff_t>(end);
    std::sort(first, last, less);
    double total = 0.0;
    for (auto i = first; i != last; ++i) total += weights[*i];
    const double share = total * left_leaves / leaves;
    std::size_t k = 0;
    double below = 0.0;
    // The left takes points while it stays within its share: with equal weights, the
    // unweighted split's floor(count * left_leaves / leaves).
    while (begin + k < end && below + weights[order[begin + k]] <= share) {
      below += weights[order[begin + k]];
      ++k;
    }
    const std::uint64_t count = end - begin;
    // The points the cells of `l` leaves can take, at most all of them (and no overflow).
    const auto room = [&](std::uint32_t l) {
      return max_cell_points >= (count + l - 1) / l ? count : max_cell_points * l;
    };
    const std::uint64_t lowest = count - room(leaves - left_leaves);
    const std::uint64_t highest = std::max(lowest, room(left_leaves));
    return static_cast<std::size_t>(std::clamp<std::uint64_t>(k, lowest, highest));
  }

  double split_plane(std::size_t begin, std::size_t end, const Bounds3d& box, int axis,
                     std::uint32_t left_leaves, std::uint32_t leaves) {
    const std::size_t count = end - begin;
    if (count == 0) return box.center()[axis];  // nothing to balance; halve the box
    auto less = [&](std::uint32_t a, std::uint32_t b) {
      // The index breaks ties so that the selection, and with it the tree, is deterministic.
      return points[a][axis] < points[b][axis] ||
             (points[a][axis] == points[b][axis] && a < b);
    };
    // The division point: the first element of the right part in sorted order.
    const std::size_t k =
        weights.empty()
            ? static_cast<std::size_t>((std::uint64_t{count} * left_leaves) / leaves)  // < 2^32
            : weighted_division(begin, end, left_leaves, leaves, less);
    auto first = order.begin() + static_cast<std::ptrdiff_t>(begin);
    double plane;
    if (k == 0) {
      plane = points[*std::min_element(first, first + static_cast<std::ptrdiff_t>(count), less)][axis];
    } else {
      std::nth_element(first, first + static_cast<std::ptrdiff_t>(k),
                       first + static_cast<std::ptrdiff_t>(count), less);
      const double upper = k < count ? points[first[static_cast<std::ptrdiff_t>(k)]][axis]
                                     : box.hi[axis];
      const double lower =
          points[*std::max_element(first, first + static_cast<std::ptrdiff_t>(k), less)][axis];
      plane = lower < upper ? 0.5 * (lower + upper) : upper;
    }
    return std::clamp(plane, box.lo[axis], box.hi[axis]);
  }
};

}  // namespace

std::uint32_t BspTree::locate(const glm::dvec3& p) const {
  std::uint32_t n = 0;
  while (!nodes[n].is_leaf()) {
    const BspNode& node = nodes[n];
    n = p[node.axis] < node.plane ? node.left : node.right;
  }
  return nodes[n].cell;
}

std::uint32_t BspTree::locate(const glm::dvec3& p, const glm::dvec3& direction) const {
  std::uint32_t n = 0;
  while (!nodes[n].is_leaf()) {
    const BspNode& node = nodes[n];
    const double c = p[node.axis];
    const bool lower = c < node.plane || (c == node.plane && direction[node.axis] < 0.0);
    n = lower ? node.left : node.right;
  }
  return nodes[n].cell;
}

absl::StatusOr<BspTree> build_bsp(std::span<const glm::dvec3> points, const Bounds3d& root_box,
                                  std::uint32_t cells, std::uint32_t leaves_per_cell) {
  return build_weighted_bsp(points, {}, root_box, cells,
                            std::numeric_limits<std::uint64_t>::max(), leaves_per_cell);
}

absl::StatusOr<BspTree> build_weighted_bsp(std::span<const glm::dvec3> points,
                                           std::span<const double> weights,
                                           const Bounds3d& root_box, std::uint32_t cells,
                                           std::uint64_t max_cell_points,
                                           std::uint32_t leaves_per_cell) {
  if (!weights.empty() && weights.size() != points.size()) {
    return absl::InvalidArgumentError(
        fmt::format("{} weights for {} points", weights.size(), points.size()));
  }
  if (!std::all_of(weights.begin(), weights.end(),
                   [](double w) { return std::isfinite(w) && w >= 0.0; })) {
    return absl::InvalidArgumentError("a BSP weight is negative or not finite");
  }
  if (cells == 0) return absl::InvalidArgumentError("a BSP needs at least one cell");
  if (leaves_per_cell == 0 || leaves_per_cell > kMostLeavesPerCell) {
    return absl::InvalidArgumentError(fmt::format("{} leaves a cell: from 1 to {}",
                                                  leaves_per_cell, kMostLeavesPerCell));
  }
  if (leaves_per_cell > 1 &&
      (!weights.empty() || max_cell_points != std::numeric_limits<std::uint64_t>::max())) {
    return absl::InvalidArgumentError("a weighted or capped cut has one leaf a cell");
  }
  const std::uint64_t leaves = std::uint64_t{cells} * leaves_per_cell;
  if (leaves > points.size()) {
    return absl::InvalidArgumentError(fmt::format(
        "cannot cut {} triangles into {} cells: at most one cell per triangle", points.size(),
        leaves));
  }
  if (root_box.empty()) return absl::InvalidArgumentError("the scene box is empty");
  Builder builder{points, std::vector<std::uint32_t>(points.size()), {}, weights,
                  std::max<std::uint64_t>(max_cell_points, 1)};
  std::iota(builder.order.begin(), builder.order.end(), 0u);
  builder.tree.root_box = root_box;
  builder.tree.nodes.reserve(2 * leaves - 1);
  builder.tree.cells.reserve(leaves);
  builder.build(0, points.size(), root_box, cells, leaves_per_cell);
  return std::move(builder.tree);
}

std::vector<glm::dvec3> representative_points(const Mesh& mesh) {
  std::vector<glm::dvec3> points;
  points.reserve(mesh.triangle_count());
  for (const glm::uvec3& tri : mesh.triangles) points.push_back(mesh.positions[tri.x]);
  return points;
}

absl::StatusOr<PlySample> sample_ply_points(const std::filesystem::path& path,
                                            std::uint64_t max_points) {
  if (max_points == 0) return absl::InvalidArgumentError("a BSP needs max_points >= 1");
  absl::StatusOr<PlyHeaderInfo> header = read_ply_header(path);
  if (!header.ok()) return header.status();
  // Every face gives at least one triangle, so the header's face count is a lower bound of
  // the triangle count, exact for a triangle-only file: the first guess of the stride.
  auto stride_for = [max_points](std::uint64_t triangles) {
    return std::max<std::uint64_t>(1, (triangles + max_points - 1) / max_points);
  };
  const std::uint64_t first_stride = stride_for(header->face_count);

  PlySample sample;
  std::vector<glm::dvec3>& points = sample.points;
  points.reserve(std::min(max_points, header->face_count / first_stride + 1));
  bool overflowed = false;  // more points at first_stride than max_points: the stride is wrong
  absl::Status visited = visit_ply_triangles(
      path, [&](TriangleId id, const glm::dvec3& a, const glm::dvec3& b, const glm::dvec3& c) {
        sample.root_box.extend(a);
        sample.root_box.extend(b);
        sample.root_box.extend(c);
        ++sample.triangle_count;
        if (!overflowed && id % first_stride == 0) {
          if (points.size() == max_points) {
            overflowed = true;
            points = {};
          } else {
            points.push_back(a);
          }
        }
        return true;
      },
      &sample.face_index);
  if (!visited.ok()) return visited;
  sample.stride = first_stride;

  // The stride is right exactly when its points fit: ceil(T / first_stride) <= max_points.
  if (overflowed) {
    const std::uint64_t stride = stride_for(sample.triangle_count);
    points.reserve(sample.triangle_count / stride + 1);
    visited = visit_ply_triangles(path, [&](TriangleId id, const glm::dvec3& a,
                                            const glm::dvec3&, const glm::dvec3&) {
      if (id % stride == 0) points.push_back(a);
      return true;
    });
    if (!visited.ok()) return visited;
    sample.stride = stride;
  }
  return sample;
}

absl::StatusOr<StreamedBsp> build_bsp_from_ply(const std::filesystem::path& path,
                                               std::uint32_t cells, std::uint64_t max_points,
                                               std::uint32_t leaves_per_cell) {
  absl::StatusOr<PlySample> sample = sample_ply_points(path, max_points);
  if (!sample.ok()) return sample.status();
  StreamedBsp result;
  result.triangle_count = sample->triangle_count;
  result.points_used = sample->points.size();
  result.face_index = std::move(sample->face_index);
  absl::StatusOr<BspTree> tree =
      build_bsp(sample->points, sample->root_box, cells, leaves_per_cell);
  if (!tree.ok()) return tree.status();
  result.tree = *std::move(tree);
  return result;
}

BspAssignment assign_triangles(const BspTree& tree, const Mesh& mesh) {
  BspAssignment assignment;
  assignment.cell_triangles.resize(tree.cell_count());
  std::vector<std::uint32_t> stack;
  for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
    const TriangleCorners tri = corners(mesh, t);
    Bounds3d extent;
    extent.extend(tri.a);
    extent.extend(tri.b);
    extent.extend(tri.c);
    // Descend by the triangle's bounding box against each plane: those comparisons are exact
    // and are the first stage of the separating axis test, so they prune only cells the test
    // would reject. The leaf then decides with the test itself, so membership is exactly
    // triangle_overlaps_box(triangle, cell) and nothing else.
    stack.assign(1, 0u);
    while (!stack.empty()) {
      const BspNode& node = tree.nodes[stack.back()];
      stack.pop_back();
      if (node.is_leaf()) {
        const Bounds3d& cell = tree.cells[node.cell];
        const bool inside = cell.contains(extent.lo) && cell.contains(extent.hi);
        if (inside || triangle_overlaps_box(tri.a, tri.b, tri.c, cell))
          assignment.cell_triangles[node.cell].push_back(static_cast<std::uint32_t>(t));
        continue;
      }
      if (extent.hi[node.axis] >= node.plane) stack.push_back(node.right);
      if (extent.lo[node.axis] <= node.plane) stack.push_back(node.left);
    }
  }
  return assignment;
}

std::size_t BspAssignment::total_references() const {
  std::size_t total = 0;
  for (const auto& list : cell_triangles) total += list.size();
  return total;
}

double BspAssignment::duplication_ratio(std::size_t triangle_count) const {
  return triangle_count == 0 ? 1.0
                             : static_cast<double>(total_references()) /
                                   static_cast<double>(triangle_count);
}

double BspAssignment::imbalance() const {
  if (cell_triangles.empty()) return 1.0;
  std::size_t largest = 0;
  for (const auto& list : cell_triangles) largest = std::max(largest, list.size());
  const double mean =
      static_cast<double>(total_references()) / static_cast<double>(cell_triangles.size());
  return mean == 0.0 ? 1.0 : static_cast<double>(largest) / mean;
}

BspStatistics statistics(const BspAssignment& assignment, std::size_t triangle_count) {
  BspStatistics stats;
  for (const auto& list : assignment.cell_triangles) stats.cell_triangle_counts.push_back(list.size());
  stats.duplication_ratio = assignment.duplication_ratio(triangle_count);
  stats.imbalance = assignment.imbalance();
  return stats;
}

}  // namespace shardcast::scene
