#include "client/view/orbit_control.h"

#include <algorithm>
#include <cmath>
#include <glm/geometric.hpp>
#include <numbers>

namespace shardcast::view {
namespace {

// As scene/camera.cpp converts, so that yaw 10k gives the orbit's view k to the bit.
double radians(double degrees) { return degrees * (std::numbers::pi / 180.0); }

bool finite(const glm::dvec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

}  // namespace

OrbitControl::OrbitControl(const scene::Bounds3d& box) {
  double radius = 0.0;
  if (!box.empty() && finite(box.lo) && finite(box.hi)) {
    centre_ = box.center();
    radius = 0.5 * glm::length(box.extent());
  }
  if (!(radius > 0.0) || !std::isfinite(radius)) radius = 1.0;
  orbit_distance_ = radius / std::sin(radians(22.5));
  distance_ = orbit_distance_;
}

void OrbitControl::drag(double dx_px, double dy_px) {
  set_angles(yaw_deg_ - kDegreesPerPixel * dx_px, pitch_deg_ + kDegreesPerPixel * dy_px);
}

void OrbitControl::zoom(double steps) {
  distance_ = std::clamp(distance_ * std::pow(kZoomPerStep, -steps), kMinZoom * orbit_distance_,
                         kMaxZoom * orbit_distance_);
}

void OrbitControl::step_scale(int steps) {
  scale_step_ = std::clamp(scale_step_ + steps, 1, kScaleSteps);
}

void OrbitControl::reset() {
  yaw_deg_ = 0.0;
  pitch_deg_ = 0.0;
  distance_ = orbit_distance_;
}

void OrbitControl::set_angles(double yaw_deg, double pitch_deg) {
  if (!std::isfinite(yaw_deg) || !std::isfinite(pitch_deg)) return;
  // remainder is exact, so an angle within (-180, 180] is kept bit for bit.
  yaw_deg_ = std::remainder(yaw_deg, 360.0);
  pitch_deg_ = std::clamp(pitch_deg, -kMaxPitchDeg, kMaxPitchDeg);
}

scene::Camera OrbitControl::camera(std::uint32_t width, std::uint32_t height,
                                   std::uint32_t max_side) const {
  const double cap =
      max_side == 0 ? scene::kMaxImageSide : std::min(max_side, scene::kMaxImageSide);
  double w = std::max(1.0, std::round(scale() * width));
  double h = std::max(1.0, std::round(scale() * height));
  if (std::max(w, h) > cap) {
    const double shrink = cap / std::max(w, h);
    w = std::clamp(std::round(w * shrink), 1.0, cap);
    h = std::clamp(std::round(h * shrink), 1.0, cap);
  }
  const double yaw = radians(yaw_deg_);
  const double pitch = radians(pitch_deg_);
  scene::Camera camera;
  camera.eye = centre_ + distance_ * glm::dvec3(std::sin(yaw) * std::cos(pitch), std::sin(pitch),
                                                std::cos(yaw) * std::cos(pitch));
  camera.target = centre_;
  camera.up = glm::dvec3(0.0, 1.0, 0.0);
  camera.fov_y_deg = 45.0;
  camera.width = static_cast<std::uint32_t>(w);
  camera.height = static_cast<std::uint32_t>(h);
  return camera;
}

}  // namespace shardcast::view
