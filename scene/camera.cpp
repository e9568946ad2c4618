#include "scene/camera.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>

#include <glm/geometric.hpp>

#include <charconv>

#include <fmt/format.h>

namespace shardcast::scene {
namespace {

bool finite(const glm::dvec3& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

double radians(double degrees) { return degrees * (std::numbers::pi / 180.0); }

// v / |v| written out, as a checker computing the conventions in numpy does (glm::normalize
// multiplies by an inverse square root, which rounds differently in the last bit).
glm::dvec3 unit(const glm::dvec3& v) { return v / std::sqrt(v.x * v.x + v.y * v.y + v.z * v.z); }

std::string to_string(const glm::dvec3& v) { return fmt::format("{},{},{}", v.x, v.y, v.z); }

// Splits on any of `separators`, dropping empty fields.
std::vector<std::string_view> split(std::string_view text, std::string_view separators) {
  std::vector<std::string_view> fields;
  std::size_t start = 0;
  while (start <= text.size()) {
    const std::size_t end = std::min(text.find_first_of(separators, start), text.size());
    if (end > start) fields.push_back(text.substr(start, end - start));
    start = end + 1;
  }
  return fields;
}

// The whole of `text` as one number, or false.
template <typename T>
bool parse_number(std::string_view text, T& out) {
  const char* end = text.data() + text.size();
  const auto [ptr, ec] = std::from_chars(text.data(), end, out);
  return ec == std::errc() && ptr == end;
}

bool parse_vec3(std::string_view text, glm::dvec3& out) {
  if (std::count(text.begin(), text.end(), ',') != 2) return false;
  const std::vector<std::string_view> parts = split(text, ",");
  if (parts.size() != 3) return false;
  for (int k = 0; k < 3; ++k) {
    if (!parse_number(parts[k], out[k])) return false;
  }
  return true;
}

}  // namespace

absl::Status validate(const Camera& c) {
  if (!finite(c.eye) || !finite(c.target) || !finite(c.up) || !std::isfinite(c.fov_y_deg)) {
    return absl::InvalidArgumentError(
        fmt::format("camera holds a NaN or an infinity (eye {}, target {}, up {}, fov {})",
                    to_string(c.eye), to_string(c.target), to_string(c.up), c.fov_y_deg));
  }
  if (!(c.fov_y_deg > 0.0 && c.fov_y_deg < 180.0)) {
    return absl::InvalidArgumentError(
        fmt::format("camera fov_y_deg {} is outside (0, 180)", c.fov_y_deg));
  }
  if (c.width == 0 || c.height == 0 || c.width > kMaxImageSide || c.height > kMaxImageSide) {
    return absl::InvalidArgumentError(fmt::format("image size {}x{} is outside 1..{} per side",
                                                  c.width, c.height, kMaxImageSide));
  }
  const glm::dvec3 forward = c.target - c.eye;
  const double distance = glm::length(forward);
  if (!(distance > 0.0) || !std::isfinite(distance)) {
    return absl::InvalidArgumentError(
        fmt::format("camera eye equals its target ({})", to_string(c.eye)));
  }
  const glm::dvec3 f = forward / distance;
  const double up_length = glm::length(c.up);
  // Parallel (or zero) up leaves the right vector undefined; compare the sine of the angle
  // between them against a tolerance well above rounding.
  if (!(up_length > 0.0) || glm::length(glm::cross(f, c.up / up_length)) < 1e-9) {
    return absl::InvalidArgumentError(fmt::format(
        "camera up {} is zero or parallel to the view direction", to_string(c.up)));
  }
  return absl::OkStatus();
}

CameraBasis basis(const Camera& c) {
  CameraBasis b;
  b.f = unit(c.target - c.eye);
  b.r = unit(glm::cross(b.f, c.up));
  b.u = glm::cross(b.r, b.f);
  b.aspect = static_cast<double>(c.width) / static_cast<double>(c.height);
  b.s = std::tan(radians(c.fov_y_deg) / 2.0);
  return b;
}

glm::dvec3 ray_direction(const CameraBasis& b, const Camera& c, std::uint32_t x,
                         std::uint32_t y) {
  const double px = (2.0 * (x + 0.5) / c.width - 1.0) * b.s * b.aspect;
  const double py = (1.0 - 2.0 * (y + 0.5) / c.height) * b.s;
  return unit(b.f + px * b.r + py * b.u);
}

Camera reduced_camera(const Camera& camera, double reduction) {
  Camera out = camera;
  const auto side = [&](std::uint32_t n) {
    return std::max<std::uint32_t>(1, static_cast<std::uint32_t>(std::lround(n / reduction)));
  };
  out.width = side(camera.width);
  out.height = side(camera.height);
  return out;
}

Camera orbit_camera(const Bounds3d& box, int view, std::uint32_t width, std::uint32_t height) {
  const glm::dvec3 c = box.center();
  const double radius = 0.5 * glm::length(box.extent());
  const double d = radius / std::sin(radians(22.5));
  const double theta = radians(10.0 * view);
  Camera camera;
  camera.eye = c + d * glm::dvec3(std::sin(theta), 0.0, std::cos(theta));
  camera.target = c;
  camera.up = glm::dvec3(0.0, 1.0, 0.0);
  camera.fov_y_deg = 45.0;
  camera.width = width;
  camera.height = height;
  return camera;
}

absl::StatusOr<std::vector<NamedCamera>> read_cameras(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(fmt::format("{}: cannot open camera file", path.string()));
  std::vector<NamedCamera> cameras;
  std::string line;
  for (int line_number = 1; std::getline(in, line); ++line_number) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::vector<std::string_view> fields = split(line, " \t");
    if (fields.empty() || fields[0].front() == '#') continue;
    auto bad = [&](std::string_view why) {
      return absl::InvalidArgumentError(
          fmt::format("{}:{}: {} (expected NAME ex,ey,ez tx,ty,tz ux,uy,uz FOV_Y_DEG WxH)",
                      path.string(), line_number, why));
    };
    if (fields.size() != 6) return bad(fmt::format("{} fields, not 6", fields.size()));
    NamedCamera named;
    named.name = std::string(fields[0]);
    Camera& cam = named.camera;
    if (!parse_vec3(fields[1], cam.eye)) return bad("bad eye");
    if (!parse_vec3(fields[2], cam.target)) return bad("bad target");
    if (!parse_vec3(fields[3], cam.up)) return bad("bad up");
    if (!parse_number(fields[4], cam.fov_y_deg)) return bad("bad fov");
    const std::vector<std::string_view> size = split(fields[5], "x");
    if (size.size() != 2 || !parse_number(size[0], cam.width) ||
        !parse_number(size[1], cam.height)) {
      return bad("bad image size");
    }
    if (absl::Status valid = validate(cam); !valid.ok()) return bad(std::string(valid.message()));
    cameras.push_back(std::move(named));
  }
  return cameras;
}

}  // namespace shardcast::scene
