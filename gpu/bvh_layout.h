#pragma once
// The bounding volume hierarchy of the bvh traversal (gpu/kernels/bvh.glsl): built on the CPU
// over the re-based float corners that the kernels intersect, and laid out as they read it.
//
// Layout. A binary tree whose two children are siblings in the node array: the root is node 0
// and sibling pair k is nodes 2k + 1 and 2k + 2, so a node's sibling is a matter of arithmetic
// and a pair's parent is one word. The kernels walk it without a stack, which would be a
// per-lane indexed array (llvmpipe runs those lane by lane): the way back up is the parents,
// and which children are still to be visited is one bit a level in a 64-bit trail (the
// bitstack of Afra & Szirmay-Kalos, "Stackless multi-BVH traversal", 2014). No leaf lies deeper
// than kBvhMaxDepth levels: the builder makes a leaf of whatever is left at that depth.
//
// Boxes. A node's box holds its triangles' float corners widened by `margin` on every side (the
// hit tolerance of gpu/upload_plan.h), rounded outward to float. Every hit a triangle test can
// report lies within a few float spacings of the float ray, and the margin is far wider, so a
// ray meets the box of every node above a triangle it hits within its window: culling by box is
// conservative, and the walk finds the nearest hit of the window that the grid walks find.
//
// Build. Binned SAH (Wald, "On fast construction of SAH-based bounding volume hierarchies",
// 2007): 16 bins an axis over the centroids, leaves of at most kBvhLeafTriangles unless every
// centroid coincides or the depth limit is reached. Deterministic: the same triangles give the
// same tree.

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include <glm/vec3.hpp>

namespace shardcast::gpu {

inline constexpr int kBvhMaxDepth = 64;  // the trail's bits
inline constexpr std::uint32_t kBvhLeafTriangles = 4;

struct BvhLayout {
  // Eight words a node, two RGBA32UI texels (SC_IMAGE_BVH_NODES): the box's lo as float bits and
  // the node's first child (interior) or its first triangle (leaf); the box's hi and 0 for an
  // interior node or the leaf's triangle count.
  std::vector<std::uint32_t> nodes;
  std::vector<std::uint32_t> parents;  // a word a sibling pair (SC_IMAGE_BVH_PARENTS)
  // Four words a triangle in leaf order, as the grid's list entries (SC_IMAGE_CELL_TRIANGLES):
  // the corners' indices in canonical order and the global id.
  std::vector<std::uint32_t> triangles;
  int depth = 0;  // the deepest leaf's level; the root's is 0

  std::size_t node_count() const { return nodes.size() / 8; }
  std::size_t triangle_count() const { return triangles.size() / 4; }
  std::uint64_t bytes() const {
    return 4 * (std::uint64_t{nodes.size()} + parents.size() + triangles.size());
  }
};

// The hierarchy over the triangles of `triangle_texels` (four words each, as in BvhLayout) whose
// `hittable` entry is not 0, on the re-based float `positions`. Where no triangle is hittable,
// a root alone whose box no ray meets.
BvhLayout build_bvh_layout(std::span<const glm::vec3> positions,
                           std::span<const std::uint32_t> triangle_texels,
                           std::span<const std::uint8_t> hittable, double margin);

// The most bytes build_bvh_layout can return for `triangles` triangles: what a plan counts
// before the part is read (a tree of single-triangle leaves).
std::uint64_t bvh_layout_bytes_bound(std::uint64_t triangles);

}  // namespace shardcast::gpu
