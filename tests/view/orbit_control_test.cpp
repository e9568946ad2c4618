// The viewer's camera control: it starts at the standard orbit (to the bit), drags and zooms
// move it the documented way, its limits hold, and every camera it makes is one the server
// accepts (scene::validate).

#include "client/view/orbit_control.h"

#include <gtest/gtest.h>

#include <cmath>
#include <glm/geometric.hpp>
#include <limits>

namespace shardcast::view {
namespace {

const scene::Bounds3d kBox({-1.0, 0.0, -2.0}, {3.0, 2.0, 4.0});

void expect_same(const scene::Camera& a, const scene::Camera& b) {
  EXPECT_EQ(a.eye, b.eye);
  EXPECT_EQ(a.target, b.target);
  EXPECT_EQ(a.up, b.up);
  EXPECT_EQ(a.fov_y_deg, b.fov_y_deg);
  EXPECT_EQ(a.width, b.width);
  EXPECT_EQ(a.height, b.height);
}

TEST(OrbitControl, StartsAtOrbitViewZeroExactly) {
  const OrbitControl control(kBox);
  expect_same(control.camera(640, 480), scene::orbit_camera(kBox, 0, 640, 480));
  EXPECT_EQ(control.centre(), kBox.center());
}

TEST(OrbitControl, YawOfTenKDegreesIsOrbitViewK) {
  OrbitControl control(kBox);
  for (int k : {1, 9, 17, 18}) {
    control.set_angles(10.0 * k, 0.0);
    const scene::Camera got = control.camera(320, 240);
    const scene::Camera want = scene::orbit_camera(kBox, k, 320, 240);
    for (int axis = 0; axis < 3; ++axis) {
      EXPECT_NEAR(got.eye[axis], want.eye[axis], 1e-12) << "view " << k << " axis " << axis;
    }
    EXPECT_EQ(got.target, want.target);
  }
}

TEST(OrbitControl, DragRightTurnsTheEyeLeftAndDragDownRaisesIt) {
  OrbitControl control(kBox);
  const glm::dvec3 c = kBox.center();
  control.drag(40.0, 0.0);
  EXPECT_DOUBLE_EQ(control.yaw_deg(), -40.0 * OrbitControl::kDegreesPerPixel);
  EXPECT_DOUBLE_EQ(control.pitch_deg(), 0.0);
  // Yaw below zero puts the eye on the -X side of the centre (view 0 looks along -Z).
  EXPECT_LT(control.camera(64, 48).eye.x, c.x);

  control.drag(0.0, 20.0);
  EXPECT_DOUBLE_EQ(control.pitch_deg(), 20.0 * OrbitControl::kDegreesPerPixel);
  EXPECT_GT(control.camera(64, 48).eye.y, c.y);
}

TEST(OrbitControl, DistanceIsKeptWhileOrbiting) {
  OrbitControl control(kBox);
  const double d = control.distance();
  for (int i = 0; i < 50; ++i) {
    control.drag(37.0, -11.0);
    const scene::Camera camera = control.camera(64, 48);
    EXPECT_NEAR(glm::length(camera.eye - camera.target), d, 1e-9 * d);
  }
}

TEST(OrbitControl, PitchIsClampedSoTheCameraStaysValid) {
  OrbitControl control(kBox);
  control.drag(0.0, 1e6);
  EXPECT_DOUBLE_EQ(control.pitch_deg(), OrbitControl::kMaxPitchDeg);
  EXPECT_TRUE(scene::validate(control.camera(64, 48)).ok());
  control.drag(0.0, -3e6);
  EXPECT_DOUBLE_EQ(control.pitch_deg(), -OrbitControl::kMaxPitchDeg);
  EXPECT_TRUE(scene::validate(control.camera(64, 48)).ok());
}

TEST(OrbitControl, YawWrapsWithoutDrift) {
  OrbitControl control(kBox);
  control.drag(-4.0 * 360.0 / OrbitControl::kDegreesPerPixel, 0.0);  // four full turns
  EXPECT_NEAR(control.yaw_deg(), 0.0, 1e-9);
  EXPECT_LE(std::abs(control.yaw_deg()), 180.0);
  control.set_angles(190.0, 0.0);
  EXPECT_DOUBLE_EQ(control.yaw_deg(), -170.0);
}

TEST(OrbitControl, NonFiniteDragsAreIgnored) {
  OrbitControl control(kBox);
  control.drag(std::numeric_limits<double>::quiet_NaN(), 1.0);
  control.drag(std::numeric_limits<double>::infinity(), 0.0);
  EXPECT_DOUBLE_EQ(control.yaw_deg(), 0.0);
  EXPECT_DOUBLE_EQ(control.pitch_deg(), 0.0);
}

TEST(OrbitControl, WheelZoomsInAndOutWithinLimits) {
  OrbitControl control(kBox);
  const double d = control.distance();
  control.zoom(1.0);
  EXPECT_DOUBLE_EQ(control.distance(), d / OrbitControl::kZoomPerStep);
  control.zoom(-2.0);
  EXPECT_NEAR(control.distance(), d * OrbitControl::kZoomPerStep, 1e-12 * d);
  control.zoom(1000.0);
  EXPECT_DOUBLE_EQ(control.distance(), OrbitControl::kMinZoom * d);
  EXPECT_TRUE(scene::validate(control.camera(64, 48)).ok());
  control.zoom(-1000.0);
  EXPECT_DOUBLE_EQ(control.distance(), OrbitControl::kMaxZoom * d);
  control.reset();
  EXPECT_DOUBLE_EQ(control.distance(), d);
}

TEST(OrbitControl, ResolutionScaleStepsAndClamps) {
  OrbitControl control(kBox);
  EXPECT_DOUBLE_EQ(control.scale(), 1.0);
  control.step_scale(+1);
  EXPECT_DOUBLE_EQ(control.scale(), 1.0);
  control.step_scale(-1);
  EXPECT_DOUBLE_EQ(control.scale(), 0.75);
  scene::Camera camera = control.camera(640, 480);
  EXPECT_EQ(camera.width, 480u);
  EXPECT_EQ(camera.height, 360u);
  control.step_scale(-10);
  EXPECT_DOUBLE_EQ(control.scale(), 0.25);
  camera = control.camera(640, 480);
  EXPECT_EQ(camera.width, 160u);
  EXPECT_EQ(camera.height, 120u);
  // A minimised window still gives a valid image.
  camera = control.camera(0, 0);
  EXPECT_EQ(camera.width, 1u);
  EXPECT_EQ(camera.height, 1u);
}

TEST(OrbitControl, ServerCapShrinksKeepingTheAspect) {
  const OrbitControl control(kBox);
  scene::Camera camera = control.camera(1600, 900, 800);
  EXPECT_EQ(camera.width, 800u);
  EXPECT_EQ(camera.height, 450u);
  camera = control.camera(300, 2000, 1000);
  EXPECT_EQ(camera.width, 150u);
  EXPECT_EQ(camera.height, 1000u);
  camera = control.camera(100, 100, 1000);
  EXPECT_EQ(camera.width, 100u);
}

TEST(OrbitControl, DegenerateBoxesStillGiveValidCameras) {
  for (const scene::Bounds3d& box :
       {scene::Bounds3d(), scene::Bounds3d({1.0, 1.0, 1.0}, {1.0, 1.0, 1.0}),
        scene::Bounds3d({0.0, 0.0, 0.0}, {std::numeric_limits<double>::infinity(), 1.0, 1.0})}) {
    const OrbitControl control(box);
    EXPECT_TRUE(scene::validate(control.camera(64, 48)).ok());
  }
}

}  // namespace
}  // namespace shardcast::view
