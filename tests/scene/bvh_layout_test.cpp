// The hierarchy of the bvh traversal as laid out for the kernels (scene/bvh_layout.h): every
// hittable triangle in exactly one leaf, every box holding what lies below it widened by the
// margin, the sibling pairs and their parents consistent, the depth within the trail's bits, and
// the same tree from the same triangles.

#include "scene/bvh_layout.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <glm/vec3.hpp>
#include <limits>
#include <random>
#include <vector>

namespace shardcast::scene {
namespace {

struct Soup {
  std::vector<glm::vec3> positions;
  std::vector<std::uint32_t> texels;  // corners and id, four words a triangle
  std::vector<std::uint8_t> hittable;

  void add(const glm::vec3& a, const glm::vec3& b, const glm::vec3& c, bool can_be_hit = true) {
    const auto v = static_cast<std::uint32_t>(positions.size());
    positions.insert(positions.end(), {a, b, c});
    const auto id = static_cast<std::uint32_t>(hittable.size());
    texels.insert(texels.end(), {v, v + 1, v + 2, 1000 + id});
    hittable.push_back(can_be_hit ? 1 : 0);
  }
};

Soup random_soup(std::uint32_t triangles, std::uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<float> unit(0.0f, 1.0f);
  const auto point = [&] { return glm::vec3(unit(random), unit(random), unit(random)); };
  Soup soup;
  for (std::uint32_t t = 0; t < triangles; ++t) {
    const glm::vec3 centre = 10.0f * point();
    soup.add(centre + point(), centre + point(), centre + point(), t % 7 != 3);
  }
  return soup;
}

struct Box {
  glm::vec3 lo, hi;
};

Box box_of(const BvhLayout& layout, std::uint32_t node) {
  const std::uint32_t* n = &layout.nodes[8 * std::size_t{node}];
  return {{std::bit_cast<float>(n[0]), std::bit_cast<float>(n[1]), std::bit_cast<float>(n[2])},
          {std::bit_cast<float>(n[4]), std::bit_cast<float>(n[5]), std::bit_cast<float>(n[6])}};
}
std::uint32_t first_of(const BvhLayout& layout, std::uint32_t node) {
  return layout.nodes[8 * std::size_t{node} + 3];
}
std::uint32_t count_of(const BvhLayout& layout, std::uint32_t node) {
  return layout.nodes[8 * std::size_t{node} + 7];
}

bool holds(const Box& outer, const Box& inner) {
  for (int k = 0; k < 3; ++k) {
    if (!(outer.lo[k] <= inner.lo[k] && inner.hi[k] <= outer.hi[k])) return false;
  }
  return true;
}

// Walks the tree from the root and checks each node; returns the leaves' triangles' ids in leaf
// order and the deepest level.
void check_tree(const Soup& soup, const BvhLayout& layout, std::vector<std::uint32_t>& ids,
                int& deepest) {
  struct Pending {
    std::uint32_t node;
    int level;
  };
  std::vector<Pending> stack = {{0, 0}};
  std::uint32_t next_triangle = 0;
  deepest = 0;
  while (!stack.empty()) {
    const Pending p = stack.back();
    stack.pop_back();
    ASSERT_LT(p.node, layout.node_count());
    const Box box = box_of(layout, p.node);
    const std::uint32_t count = count_of(layout, p.node);
    if (count == 0) {
      const std::uint32_t pair = first_of(layout, p.node);
      ASSERT_GE(pair, 1u) << "node " << p.node << ": the root's pair is no node's children";
      const std::uint32_t first = 2 * pair;
      ASSERT_LT(first + 1, layout.node_count());
      EXPECT_EQ(layout.parents[pair], p.node);
      EXPECT_TRUE(holds(box, box_of(layout, first))) << "node " << p.node;
      EXPECT_TRUE(holds(box, box_of(layout, first + 1))) << "node " << p.node;
      stack.push_back({first + 1, p.level + 1});
      stack.push_back({first, p.level + 1});
      continue;
    }
    deepest = std::max(deepest, p.level);
    // Leaves come in leaf order, depth first, first child first.
    EXPECT_EQ(first_of(layout, p.node), next_triangle);
    next_triangle += count;
    for (std::uint32_t i = first_of(layout, p.node); i < first_of(layout, p.node) + count; ++i) {
      ASSERT_LT(i, layout.triangle_count());
      ids.push_back(layout.triangles[4 * std::size_t{i} + 3]);
      for (int c = 0; c < 3; ++c) {
        const glm::vec3 corner = soup.positions[layout.triangles[4 * std::size_t{i} + c]];
        // The box's margin is that of its largest magnitude, at least the corner's own.
        const double margin =
            bvh_box_margin(std::max({std::abs(corner.x), std::abs(corner.y), std::abs(corner.z)}));
        for (int k = 0; k < 3; ++k) {
          EXPECT_LE(static_cast<double>(box.lo[k]), static_cast<double>(corner[k]) - margin);
          EXPECT_GE(static_cast<double>(box.hi[k]), static_cast<double>(corner[k]) + margin);
        }
      }
    }
  }
  EXPECT_EQ(next_triangle, layout.triangle_count());
}

TEST(BvhLayout, EveryHittableTriangleIsInOneLeafAndEveryBoxHoldsWhatIsBelowIt) {
  const Soup soup = random_soup(5000, 7);
  const BvhLayout layout = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  std::vector<std::uint32_t> ids;
  int deepest = 0;
  check_tree(soup, layout, ids, deepest);
  EXPECT_EQ(deepest, layout.depth);
  EXPECT_LE(layout.depth, kBvhMaxDepth);
  std::vector<std::uint32_t> expected;
  for (std::uint32_t t = 0; t < soup.hittable.size(); ++t) {
    if (soup.hittable[t] != 0) expected.push_back(1000 + t);
  }
  std::sort(ids.begin(), ids.end());
  EXPECT_EQ(ids, expected);
  EXPECT_EQ(layout.parents.size(), layout.node_count() / 2);
  EXPECT_EQ(layout.bytes(),
            4 * (layout.nodes.size() + layout.parents.size() + layout.triangles.size()));
  EXPECT_LE(layout.bytes(), bvh_layout_bytes_bound(soup.hittable.size()));
  // Small leaves, so a ray tests few triangles.
  for (std::uint32_t n = 0; n < layout.node_count(); ++n) {
    EXPECT_LE(count_of(layout, n), kBvhLeafTriangles) << "node " << n;
  }
}

TEST(BvhLayout, TheSameTrianglesGiveTheSameTree) {
  const Soup soup = random_soup(3000, 11);
  const BvhLayout a = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  const BvhLayout b = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  EXPECT_EQ(a.nodes, b.nodes);
  EXPECT_EQ(a.parents, b.parents);
  EXPECT_EQ(a.triangles, b.triangles);
}

// The root's two subtrees built on two threads give the tree one thread builds.
TEST(BvhLayout, TwoThreadsBuildTheSameTree) {
  const Soup soup = random_soup(40000, 5);
  const BvhLayout one = build_bvh_layout(soup.positions, soup.texels, soup.hittable, 1);
  const BvhLayout two = build_bvh_layout(soup.positions, soup.texels, soup.hittable, 2);
  EXPECT_GT(one.node_count(), 20000u);
  EXPECT_EQ(one.nodes, two.nodes);
  EXPECT_EQ(one.parents, two.parents);
  EXPECT_EQ(one.triangles, two.triangles);
  EXPECT_EQ(one.depth, two.depth);
}

TEST(BvhLayout, NoHittableTriangleIsARootNoRayMeets) {
  Soup soup;
  soup.add({0, 0, 0}, {1, 0, 0}, {0, 1, 0}, false);
  const BvhLayout layout = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  ASSERT_EQ(layout.node_count(), 2u);
  EXPECT_EQ(layout.triangle_count(), 0u);
  const Box root = box_of(layout, 0);
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(root.lo[k], std::numeric_limits<float>::max());
    EXPECT_EQ(root.hi[k], std::numeric_limits<float>::max());
  }
}

TEST(BvhLayout, CoincidentCentroidsStillMakeSmallLeaves) {
  // Forty copies of one triangle: no plane separates them, so ranges are halved as they stand.
  Soup soup;
  for (int i = 0; i < 40; ++i) soup.add({0, 0, 0}, {1, 0, 0}, {0, 1, 0});
  const BvhLayout layout = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  std::vector<std::uint32_t> ids;
  int deepest = 0;
  check_tree(soup, layout, ids, deepest);
  EXPECT_EQ(ids.size(), 40u);
  for (std::uint32_t n = 0; n < layout.node_count(); ++n) {
    EXPECT_LE(count_of(layout, n), kBvhLeafTriangles) << "node " << n;
  }
}

TEST(BvhLayout, NoLeafLiesDeeperThanTheTrailHoldsBits) {
  // Triangles at x = 2^-i: each SAH split can only peel off the largest, a chain of 120 levels;
  // before the trail's bits run out, the rest is halved into small leaves instead.
  Soup soup;
  for (int i = 0; i < 120; ++i) {
    const float x = std::ldexp(1.0f, -i);
    soup.add({x, 0, 0}, {x, 1, 0}, {x, 0, 1});
  }
  const BvhLayout layout = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  std::vector<std::uint32_t> ids;
  int deepest = 0;
  check_tree(soup, layout, ids, deepest);
  EXPECT_EQ(ids.size(), 120u);
  EXPECT_LE(layout.depth, kBvhMaxDepth);
  EXPECT_EQ(deepest, layout.depth);
  for (std::uint32_t n = 0; n < layout.node_count(); ++n) {
    EXPECT_LE(count_of(layout, n), kBvhLeafTriangles) << "node " << n;
  }
}

TEST(BvhLayout, ABoxReachesPastItsCornersByAMarginOfItsOwnMagnitude) {
  // A small object far inside a large scene (hard/stadium.ply): the small triangles' boxes stay
  // small, so the walk can tell them apart, and the large ones reach past their corners by more.
  Soup soup;
  for (int i = 0; i < 16; ++i) {
    const float x = 1e-3f * static_cast<float>(i);
    soup.add({x, 0, 0}, {x + 1e-4f, 0, 0}, {x, 1e-4f, 0});
  }
  soup.add({-1e3f, -1e3f, 1e3f}, {1e3f, -1e3f, 1e3f}, {1e3f, 1e3f, 1e3f});
  const BvhLayout layout = build_bvh_layout(soup.positions, soup.texels, soup.hittable);
  std::vector<std::uint32_t> ids;
  int deepest = 0;
  check_tree(soup, layout, ids, deepest);
  for (std::uint32_t n = 0; n < layout.node_count(); ++n) {
    if (count_of(layout, n) == 0) continue;
    const Box box = box_of(layout, n);
    const bool wall = box.hi.z > 1.0f;
    if (wall) {
      EXPECT_LE(static_cast<double>(box.lo.x), -1e3 - bvh_box_margin(1e3)) << "node " << n;
    } else {
      EXPECT_LT(box.hi.x - box.lo.x, 2e-2f) << "node " << n << ": a leaf of small triangles";
    }
  }
}

}  // namespace
}  // namespace shardcast::scene
