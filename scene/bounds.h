#pragma once
// Axis-aligned boxes in double precision. Everything CPU-side that decides membership (BSP
// cells, grid cells, read-by-box) works in double so that a decision never depends on which
// rank made it or on float rounding of the file's coordinates.

#include <algorithm>
#include <limits>

#include <glm/vec3.hpp>

namespace shardcast::scene {

struct Bounds3d {
  // An empty box has lo > hi on every axis, so extending it by a point gives that point.
  glm::dvec3 lo{std::numeric_limits<double>::infinity()};
  glm::dvec3 hi{-std::numeric_limits<double>::infinity()};

  Bounds3d() = default;
  Bounds3d(const glm::dvec3& lo_, const glm::dvec3& hi_) : lo(lo_), hi(hi_) {}

  bool empty() const { return lo.x > hi.x || lo.y > hi.y || lo.z > hi.z; }
  glm::dvec3 extent() const { return hi - lo; }
  glm::dvec3 center() const { return 0.5 * (lo + hi); }
  // Corner i of 8: bit k of i picks hi over lo on axis k.
  glm::dvec3 corner(int i) const {
    return glm::dvec3((i & 1) != 0 ? hi.x : lo.x, (i & 2) != 0 ? hi.y : lo.y,
                      (i & 4) != 0 ? hi.z : lo.z);
  }

  void extend(const glm::dvec3& p) {
    lo = glm::dvec3(std::min(lo.x, p.x), std::min(lo.y, p.y), std::min(lo.z, p.z));
    hi = glm::dvec3(std::max(hi.x, p.x), std::max(hi.y, p.y), std::max(hi.z, p.z));
  }
  void extend(const Bounds3d& b) {
    extend(b.lo);
    extend(b.hi);
  }

  // The axis along which the box is longest; ties go to the lower axis so the choice is
  // deterministic (x before y before z).
  int longest_axis() const {
    const glm::dvec3 e = extent();
    if (e.x >= e.y && e.x >= e.z) return 0;
    return e.y >= e.z ? 1 : 2;
  }

  // Closed-box containment: points on a face belong to the box.
  bool contains(const glm::dvec3& p) const {
    return p.x >= lo.x && p.x <= hi.x && p.y >= lo.y && p.y <= hi.y && p.z >= lo.z &&
           p.z <= hi.z;
  }
  bool overlaps(const Bounds3d& b) const {
    return lo.x <= b.hi.x && b.lo.x <= hi.x && lo.y <= b.hi.y && b.lo.y <= hi.y &&
           lo.z <= b.hi.z && b.lo.z <= hi.z;
  }

  friend bool operator==(const Bounds3d&, const Bounds3d&) = default;
};

}  // namespace shardcast::scene
