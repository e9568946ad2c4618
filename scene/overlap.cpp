#include "scene/overlap.h"

#include <algorithm>
#include <cmath>

#include <glm/geometric.hpp>

namespace shardcast::scene {
namespace {

constexpr double kRelativeMargin = 1e-9;

// True when the projections of the triangle (p0..p2) and of the box (radius r around 0) on an
// axis are disjoint by more than the margin.
bool separated(double p0, double p1, double p2, double r, double margin) {
  const double lo = std::min({p0, p1, p2});
  const double hi = std::max({p0, p1, p2});
  return lo > r + margin || hi < -r - margin;
}

}  // namespace

bool triangle_overlaps_box(const glm::dvec3& a, const glm::dvec3& b, const glm::dvec3& c,
                           const Bounds3d& box) {
  // The box axes first, in the original coordinates: those comparisons are exact, and they are
  // the ones that decide the common case of a vertex lying exactly on a split plane.
  for (int k = 0; k < 3; ++k) {
    if (std::min({a[k], b[k], c[k]}) > box.hi[k]) return false;
    if (std::max({a[k], b[k], c[k]}) < box.lo[k]) return false;
  }
  // A corner inside the closed box is an overlap, and the common case of a box much larger
  // than the triangles (a worker's cell, read by box): the axes below could only agree.
  if (box.contains(a) || box.contains(b) || box.contains(c)) return true;

  const glm::dvec3 center = box.center();
  const glm::dvec3 half = 0.5 * box.extent();
  const glm::dvec3 v0 = a - center, v1 = b - center, v2 = c - center;
  const glm::dvec3 e0 = v1 - v0, e1 = v2 - v1, e2 = v0 - v2;

  // The scale that bounds every coordinate in the translated frame; margins are relative to it
  // (times the axis length, since axes are not normalised).
  const double scale = std::max({std::abs(v0.x), std::abs(v0.y), std::abs(v0.z), std::abs(v1.x),
                                 std::abs(v1.y), std::abs(v1.z), std::abs(v2.x), std::abs(v2.y),
                                 std::abs(v2.z), half.x, half.y, half.z});

  const glm::dvec3 edges[3] = {e0, e1, e2};
  for (const glm::dvec3& e : edges) {
    for (int k = 0; k < 3; ++k) {
      // axis = e x unit_k
      glm::dvec3 unit(0.0);
      unit[k] = 1.0;
      const glm::dvec3 axis = glm::cross(e, unit);
      const double r = half.x * std::abs(axis.x) + half.y * std::abs(axis.y) +
                       half.z * std::abs(axis.z);
      const double length = std::abs(axis.x) + std::abs(axis.y) + std::abs(axis.z);
      const double margin = kRelativeMargin * scale * length;
      if (separated(glm::dot(v0, axis), glm::dot(v1, axis), glm::dot(v2, axis), r, margin))
        return false;
    }
  }

  // The triangle's plane. All three corners are projected, not one: for a sliver the computed
  // normal is far from exact, and the corners' spread along it bounds that error, so a corner
  // inside the box always keeps the triangle.
  const glm::dvec3 normal = glm::cross(e0, e1);
  const double r = half.x * std::abs(normal.x) + half.y * std::abs(normal.y) +
                   half.z * std::abs(normal.z);
  const double length = std::abs(normal.x) + std::abs(normal.y) + std::abs(normal.z);
  return !separated(glm::dot(v0, normal), glm::dot(v1, normal), glm::dot(v2, normal), r,
                    kRelativeMargin * scale * length);
}

}  // namespace shardcast::scene
