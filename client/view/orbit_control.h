#pragma once
// The viewer's camera control: orbit about the scene's centre, zoom, and the resolution scale,
// as plain math (no GL, no window) so that it is unit-tested and the window code only forwards
// mouse deltas and key presses to it.
//
// The parametrisation extends the standard orbit of shared/conventions.md: yaw is the orbit's
// angle about +Y (view k of the orbit is yaw 10k degrees), pitch lifts the eye above (positive)
// or below the equator, and distance starts at the orbit's d = R / sin(22.5 degrees). At yaw 0,
// pitch 0 and the initial distance the camera is the orbit's view 0 to the bit, so the first
// frame a viewer shows is the same picture as `shardcast-render --orbit` view 0.
//
//     eye = c + distance * (sin(yaw) cos(pitch), sin(pitch), cos(yaw) cos(pitch)),
//     target = c, up = +Y, fov_y = 45 degrees.

#include <cstdint>

#include "scene/bounds.h"
#include "scene/camera.h"

namespace shardcast::view {

class OrbitControl {
 public:
  // Degrees of orbit per pixel dragged: a drag across a 640-pixel window turns the scene 160
  // degrees, enough to see the back in one sweep yet fine enough for small adjustments.
  static constexpr double kDegreesPerPixel = 0.25;
  // |pitch| stays below this so that the view direction never gets parallel to up (+Y), where
  // the camera's right vector is undefined and the server would refuse the camera.
  static constexpr double kMaxPitchDeg = 85.0;
  // One wheel notch scales the distance by this (in: divided; out: multiplied).
  static constexpr double kZoomPerStep = 1.1;
  // The distance stays within these multiples of the initial (orbit) distance: closer than
  // that the eye sits inside most meshes; farther, the scene is a few pixels wide.
  static constexpr double kMinZoom = 0.05;
  static constexpr double kMaxZoom = 20.0;
  // Resolution scale of the window, in steps of 1/kScaleSteps: 0.25, 0.5, 0.75, 1.
  static constexpr int kScaleSteps = 4;

  // At the standard orbit's view 0 of `scene_box`. A box that is empty, a point or not finite
  // gets a unit radius about its centre (or the origin), so the camera is always valid.
  explicit OrbitControl(const scene::Bounds3d& scene_box);

  // A mouse drag of (dx, dy) window pixels, y downwards, as grabbing the scene: dragging right
  // turns the scene to the right (the eye moves left, yaw decreases); dragging down tilts its
  // top towards the viewer (the eye rises, pitch increases).
  void drag(double dx_px, double dy_px);
  // Wheel steps, positive away from the user (GLFW's y offset): zoom in.
  void zoom(double steps);
  // +1 / -1: one resolution step up or down, clamped to [1/kScaleSteps, 1].
  void step_scale(int steps);
  // Back to view 0 at the orbit's distance; the scale is kept.
  void reset();
  // Sets the angles directly (pitch clamped), e.g. to start at another orbit view.
  void set_angles(double yaw_deg, double pitch_deg);

  double yaw_deg() const { return yaw_deg_; }
  double pitch_deg() const { return pitch_deg_; }
  double distance() const { return distance_; }
  double scale() const { return static_cast<double>(scale_step_) / kScaleSteps; }
  const glm::dvec3& centre() const { return centre_; }

  // The camera for a window of `width` x `height` pixels: the image is the window times the
  // scale, rounded, at least 1 pixel a side, and shrunk keeping its aspect so that no side
  // exceeds `max_side` (the server's cap; 0: scene::kMaxImageSide).
  scene::Camera camera(std::uint32_t width, std::uint32_t height, std::uint32_t max_side = 0) const;

 private:
  glm::dvec3 centre_{0.0};
  double orbit_distance_ = 1.0;
  double yaw_deg_ = 0.0;
  double pitch_deg_ = 0.0;
  double distance_ = 1.0;
  int scale_step_ = kScaleSteps;
};

}  // namespace shardcast::view
