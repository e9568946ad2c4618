#pragma once
// The camera of shared/conventions.md, to the bit: every caster (the float64 reference, the
// GLSL kernels, every worker) derives its rays from this one definition.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "scene/bounds.h"

namespace shardcast::scene {

struct Camera {
  glm::dvec3 eye{0.0};
  glm::dvec3 target{0.0, 0.0, -1.0};
  glm::dvec3 up{0.0, 1.0, 0.0};
  double fov_y_deg = 45.0;  // vertical field of view in degrees, in (0, 180)
  std::uint32_t width = 0;  // pixels
  std::uint32_t height = 0;
};

// The largest image side a caster accepts; a request beyond it is refused, not attempted.
inline constexpr std::uint32_t kMaxImageSide = 16384;

// OK for a camera that may be rendered; INVALID_ARGUMENT naming the problem otherwise (eye
// equal to target, up parallel to the view direction, NaN or infinity anywhere, fov outside
// (0, 180), a zero or oversized image).
absl::Status validate(const Camera& camera);

// The orthonormal frame and screen scale of a valid camera.
struct CameraBasis {
  glm::dvec3 f, r, u;  // forward, right, up
  double s = 0.0;       // tan(fov_y / 2)
  double aspect = 0.0;  // width / height
};
CameraBasis basis(const Camera& camera);

// The unit direction of the primary ray through pixel (x, y), y = 0 the top row.
glm::dvec3 ray_direction(const CameraBasis& basis, const Camera& camera, std::uint32_t x,
                         std::uint32_t y);

// `camera` at a reduction (>= 1): the same eye, target, up and field of view, its width and
// height divided by the reduction and rounded (at least 1 pixel each). What an interactive
// stream renders while the camera moves (server/interaction.h).
Camera reduced_camera(const Camera& camera, double reduction);

// The standard orbit: view k of 36 around +Y through the box's centre.
inline constexpr int kOrbitViews = 36;
Camera orbit_camera(const Bounds3d& scene_box, int view, std::uint32_t width,
                    std::uint32_t height);

// A named camera of a `.cams` file (shared/scenes/README.md):
//   NAME ex,ey,ez tx,ty,tz ux,uy,uz FOV_Y_DEG WxH
struct NamedCamera {
  std::string name;
  Camera camera;
};
// Blank lines and lines starting with '#' are skipped; any other malformed line is an
// INVALID_ARGUMENT naming the file and line. Cameras are validated as they are read.
absl::StatusOr<std::vector<NamedCamera>> read_cameras(const std::filesystem::path& path);

}  // namespace shardcast::scene
