#pragma once
// The bounding volume hierarchy of the bvh traversal (gpu/kernels/bvh.glsl): built on the CPU
// over the re-based float corners that the kernels intersect, and laid out as they read it.
//
// Layout. A binary tree stored by sibling pairs, each node at a position: pair p holds
// positions 2p and 2p + 1, the root is position 0 and its pair's other position is a node no walk
// reaches. A node's texels hold its box and what the walk needs once it stands on it: the pair of
// its children (interior) or its first triangle and count (leaf). Stepping down reads one pair,
// both children's boxes, and nothing of the node itself (Aila & Laine, "Understanding the
// efficiency of ray traversal on GPUs", 2009, keep the children's boxes in the parent for the
// same reason); a node's sibling is position ^ 1 and a pair's parent one word. The kernels walk
// it without a stack, which would be a per-lane indexed array (llvmpipe runs those lane by
// lane): the way back up is the parents, and which children are still to be visited is one bit
// a level in a 64-bit trail (the bitstack of Afra & Szirmay-Kalos, "Stackless multi-BVH
// traversal", 2014). No leaf lies deeper than kBvhMaxDepth levels.
//
// Boxes. A node's box holds its triangles' float corners widened on every side by
// bvh_box_margin of the box's largest coordinate magnitude, rounded outward to float. The margin
// is relative to where the box lies, not to the scene: a ray's float origin is the point of its
// line nearest the re-basing origin (gpu/kernels/ray.glsl), so near a point p of the line both
// that origin and the ray parameter are at most about |p|, and every rounding between the float
// ray, the box test, the float triangle test and the double retest is a few float spacings of
// |p|. The margin is 256 of them (the same factor as the hit tolerance of gpu/upload_plan.h has
// to the scene's radius), so a ray meets the box of every node above a triangle it hits within
// its window: culling by box is conservative, and the walk finds the nearest hit of the window
// that the grid walks find. A margin of the scene's size would make a small object in a large
// scene (hard/stadium.ply: a bunny 2e5 times smaller than its walls) one box for every ray near
// it.
//
// Build. Binned SAH (Wald, "On fast construction of SAH-based bounding volume hierarchies",
// 2007): 16 bins over the centroids' longest axis, leaves of at most kBvhLeafTriangles. Where no
// plane separates the centroids, or where the levels left before kBvhMaxDepth would not be enough
// to halve the range down to leaves, the range is halved as it stands, so no leaf ever holds more
// and a walk's step (one leaf) has a bound. Deterministic: the same triangles give the same tree.

#include <cstddef>
#include <cstdint>
#include <glm/vec3.hpp>
#include <span>
#include <vector>

namespace shardcast::scene {

inline constexpr int kBvhMaxDepth = 64;  // the trail's bits
inline constexpr std::uint32_t kBvhLeafTriangles = 4;

// How far a box reaches past the corners it holds, for a box whose largest coordinate magnitude
// (re-based) is `magnitude`: 2^-16 of it, and never less than a spacing far above float's
// smallest normal.
inline double bvh_box_margin(double magnitude) { return 0x1p-16 * magnitude + 0x1p-100; }

struct BvhLayout {
  // Eight words a position, two RGBA32UI texels (SC_IMAGE_BVH_NODES): the box's lo as float
  // bits and the node's children's pair (interior) or its first triangle (leaf); the box's hi
  // and 0 for an interior node or the leaf's triangle count.
  std::vector<std::uint32_t> nodes;
  // A word a pair (SC_IMAGE_BVH_PARENTS): the parent's position (0 for the root's pair).
  std::vector<std::uint32_t> parents;
  // Four words a triangle in leaf order, as the grid's list entries (SC_IMAGE_CELL_TRIANGLES):
  // the corners' indices in canonical order and the global id.
  std::vector<std::uint32_t> triangles;
  int depth = 0;  // the deepest leaf's level; the root's is 0

  std::size_t node_count() const { return nodes.size() / 8; }  // positions
  std::size_t triangle_count() const { return triangles.size() / 4; }
  std::uint64_t bytes() const {
    return 4 * (std::uint64_t{nodes.size()} + parents.size() + triangles.size());
  }
};

// The hierarchy over the triangles of `triangle_texels` (four words each, as in BvhLayout) whose
// `hittable` entry is not 0, on the re-based float `positions`. Where no triangle is hittable,
// a root alone whose box no ray meets. With `threads` 2 or more, a large root's two subtrees are
// built at once; the layout is the same for any `threads`.
BvhLayout build_bvh_layout(std::span<const glm::vec3> positions,
                           std::span<const std::uint32_t> triangle_texels,
                           std::span<const std::uint8_t> hittable, int threads = 1);

// The most bytes build_bvh_layout can return for `triangles` triangles: what a plan counts
// before the part is read (a tree of single-triangle leaves).
std::uint64_t bvh_layout_bytes_bound(std::uint64_t triangles);

}  // namespace shardcast::scene
