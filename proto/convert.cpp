#include "proto/convert.h"

#include <algorithm>
#include <limits>

namespace shardcast::wire {
namespace {

glm::dvec3 from_proto(const v1::Vec3& v) { return {v.x(), v.y(), v.z()}; }

void set(v1::Vec3& out, const glm::dvec3& v) {
  out.set_x(v.x);
  out.set_y(v.y);
  out.set_z(v.z);
}

}  // namespace

scene::Camera from_proto(const v1::Camera& camera) {
  scene::Camera out;
  out.eye = from_proto(camera.eye());
  out.target = from_proto(camera.target());
  if (camera.has_up()) out.up = from_proto(camera.up());
  if (camera.fov_y_deg() != 0.0) out.fov_y_deg = camera.fov_y_deg();
  out.width = camera.width();
  out.height = camera.height();
  return out;
}

v1::Camera to_proto(const scene::Camera& camera) {
  v1::Camera out;
  set(*out.mutable_eye(), camera.eye);
  set(*out.mutable_target(), camera.target);
  set(*out.mutable_up(), camera.up);
  out.set_fov_y_deg(camera.fov_y_deg);
  out.set_width(camera.width);
  out.set_height(camera.height);
  return out;
}

scene::Bounds3d from_proto(const v1::Bounds& bounds) {
  return {from_proto(bounds.min()), from_proto(bounds.max())};
}

v1::Bounds to_proto(const scene::Bounds3d& bounds) {
  v1::Bounds out;
  set(*out.mutable_min(), bounds.lo);
  set(*out.mutable_max(), bounds.hi);
  return out;
}

}  // namespace shardcast::wire

namespace shardcast::wire {

int frame_message_bytes(std::uint32_t max_side) {
  constexpr std::uint64_t kBytesPerPixel = 20;
  constexpr std::uint64_t kHeadroom = std::uint64_t{1} << 20;
  const std::uint64_t bytes = std::uint64_t{max_side} * max_side * kBytesPerPixel + kHeadroom;
  return static_cast<int>(std::min<std::uint64_t>(bytes, std::numeric_limits<int>::max()));
}

}  // namespace shardcast::wire
