#pragma once
// The BSP partition of the thesis (Topcu 2008, Algorithm 3): one cell per worker, balanced by
// triangle count.
//
// At each node the split axis is the longest axis of the node's box; the node's triangles are
// ordered by one representative point each (their first vertex, as the thesis sorts "based on
// only one vertex") along that axis, and the plane is put where the ordered list divides in
// proportion to the leaves each side must still make: n/2 : n/2 for an even count n, (n+1)/2 :
// n/2 for an odd one. The plane lies midway between the two points that straddle the division
// (or on them where they coincide).
//
// Where the thesis sorts (Combsort11), we select (nth_element): only the dividing element is
// needed, and selection is O(n) and deterministic.
//
// Cells are the disjoint boxes cut by the split planes: they tile the root box exactly, which
// is what ray passing between workers needs (a ray leaving one cell enters exactly one other,
// found by walking the tree). A triangle belongs to every cell it overlaps (the exact closed-box
// test of overlap.h), so a triangle crossing a plane is held by both sides.
//
// The tree is built from points alone, so the master can build it from a streaming pass that
// keeps a point per triangle, and each worker can then read only its own cell's triangles.

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <limits>
#include <span>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/mesh.h"
#include "scene/ply.h"

namespace shardcast::scene {

// Leaves finer than workers (docs/design.md, "Leaves"): the tree may cut each of the N cells
// that it would cut for N workers into K leaves, by the same rule within the cell. Its leaves are
// then the unit of everything cell-wise (uploads, replicas, ray passing, the split): `cells`
// below are leaves, N x K of them, cell w's leaves the K consecutive ones from w x K. K = 1 is
// the tree of N cells itself.
inline constexpr std::uint32_t kMostLeavesPerCell = 64;

struct BspNode {
  // Inner node: split axis (0, 1, 2) and plane; children index into BspTree::nodes.
  // Leaf: axis = -1, cell = the leaf's index.
  int axis = -1;
  double plane = 0.0;
  std::uint32_t left = 0;   // points with p[axis] < plane
  std::uint32_t right = 0;  // points with p[axis] >= plane
  std::uint32_t cell = 0;

  bool is_leaf() const { return axis < 0; }
};

struct BspTree {
  Bounds3d root_box;
  std::vector<BspNode> nodes;    // nodes[0] is the root
  std::vector<Bounds3d> cells;   // leaf boxes, in left-to-right leaf order

  std::size_t cell_count() const { return cells.size(); }

  // The cell containing p (p inside root_box). A point on a split plane belongs to the right
  // (upper) side, so every point has exactly one cell.
  std::uint32_t locate(const glm::dvec3& p) const;

  // The cell a ray enters at p, moving along `direction`: on a split plane the side the ray
  // moves into wins (upper when the component is positive, lower when negative, and the
  // upper side by the rule above when the ray runs in the plane).
  std::uint32_t locate(const glm::dvec3& p, const glm::dvec3& direction) const;
};

// Builds the tree over the triangles' representative points: `cells` cells of
// `leaves_per_cell` leaves each. Fails for 0 cells, leaves a cell outside [1,
// kMostLeavesPerCell], or more leaves than points.
absl::StatusOr<BspTree> build_bsp(std::span<const glm::dvec3> points, const Bounds3d& root_box,
                                  std::uint32_t cells, std::uint32_t leaves_per_cell = 1);

// The same split toward cost (a plane move, server/master.cpp): each plane divides the node's
// points where their weights (>= 0, finite) divide in proportion to the leaves each side
// makes, moved only as far as keeps every cell at `max_cell_points` points or fewer where the
// node's points allow. Equal weights and no cap give build_bsp's tree but for ties. Fails as
// build_bsp, for weights that are not one per point, negative or not finite, and for weights or
// a cap with more than one leaf a cell (a plane move cuts cells of one leaf).
absl::StatusOr<BspTree> build_weighted_bsp(
    std::span<const glm::dvec3> points, std::span<const double> weights, const Bounds3d& root_box,
    std::uint32_t cells,
    std::uint64_t max_cell_points = std::numeric_limits<std::uint64_t>::max(),
    std::uint32_t leaves_per_cell = 1);

// The representative point of each triangle of a mesh (its first vertex).
std::vector<glm::dvec3> representative_points(const Mesh& mesh);

// The master's pass: the tree built from a PLY file streamed (visit_ply_triangles), never
// loaded. The root box is that of every triangle corner (a vertex no face uses does not
// count, where Mesh::bounds() counts it); the points are the triangles' representative points,
// all of them for a file of at most `max_points` triangles, else every k-th triangle's from
// triangle 0, k = ceil(triangles / max_points), so the sample is deterministic. Memory: at most
// max_points + 1 points (24 bytes each) beside the mapped file (visit_ply_triangles holds no
// positions); the file is streamed once, or twice for a file with polygons (its header counts
// faces, not the triangles they fan into) whose triangle count changes k. sample_ply_points is
// that pass alone.
struct PlySample {
  Bounds3d root_box;
  std::uint64_t triangle_count = 0;
  std::uint64_t stride = 1;         // a point every `stride` triangles, from triangle 0
  std::vector<glm::dvec3> points;   // representative points
  PlyFaceIndex face_index;          // made by the same pass, for the workers' reads by box
};
absl::StatusOr<PlySample> sample_ply_points(const std::filesystem::path& path,
                                            std::uint64_t max_points);
struct StreamedBsp {
  BspTree tree;
  std::uint64_t triangle_count = 0;
  std::uint64_t points_used = 0;
  PlyFaceIndex face_index;
};
absl::StatusOr<StreamedBsp> build_bsp_from_ply(const std::filesystem::path& path,
                                               std::uint32_t cells,
                                               std::uint64_t max_points = std::uint64_t{1} << 24,
                                               std::uint32_t leaves_per_cell = 1);

// Which triangles each cell holds: cell_triangles[c] lists local triangle indices of the mesh
// in increasing order.
struct BspAssignment {
  std::vector<std::vector<std::uint32_t>> cell_triangles;

  std::size_t total_references() const;
  // References per triangle: 1.0 when no triangle crosses a plane.
  double duplication_ratio(std::size_t triangle_count) const;
  // Largest cell over the mean: 1.0 is a perfect balance.
  double imbalance() const;
};
BspAssignment assign_triangles(const BspTree& tree, const Mesh& mesh);

// A summary for logs and `shardcast-scene info`.
struct BspStatistics {
  std::vector<std::size_t> cell_triangle_counts;
  double duplication_ratio = 1.0;
  double imbalance = 1.0;
};
BspStatistics statistics(const BspAssignment& assignment, std::size_t triangle_count);

}  // namespace shardcast::scene
