#include "scene/cli/camera_flags.h"

#include <charconv>

#include <fmt/format.h>

namespace shardcast::cli {
namespace {

glm::dvec3 to_vec3(const std::vector<double>& v) { return {v[0], v[1], v[2]}; }

}  // namespace

void add_camera_flags(CLI::App& app, CameraFlags& flags) {
  app.add_option("--view", flags.view, "Standard orbit view K (0..35)")
      ->check(CLI::Range(0, scene::kOrbitViews - 1));
  app.add_flag("--orbit", flags.orbit, "All 36 views of the standard orbit");
  app.add_option("--cameras", flags.cameras, "A .cams file: NAME eye target up FOV WxH a line")
      ->check(CLI::ExistingFile);
  app.add_option("--eye", flags.eye, "Explicit camera: eye x,y,z")->delimiter(',')->expected(3);
  app.add_option("--target", flags.target, "Explicit camera: target x,y,z")
      ->delimiter(',')->expected(3);
  app.add_option("--up", flags.up, "Explicit camera: up x,y,z (default 0,1,0)")
      ->delimiter(',')->expected(3);
  app.add_option("--fov", flags.fov_deg, "Explicit camera: vertical field of view, degrees");
  app.add_option("--width", flags.width, "Image width in pixels")
      ->check(CLI::Range(1u, scene::kMaxImageSide));
  app.add_option("--height", flags.height, "Image height in pixels")
      ->check(CLI::Range(1u, scene::kMaxImageSide));
}

absl::StatusOr<std::vector<NamedView>> resolve_views(const CameraFlags& flags,
                                                     const scene::Bounds3d& scene_box) {
  const bool explicit_camera = flags.eye.has_value() || flags.target.has_value();
  const int choices = flags.view.has_value() + flags.orbit + !flags.cameras.empty() +
                      explicit_camera;
  if (choices > 1) {
    return absl::InvalidArgumentError(
        "--view, --orbit, --cameras and --eye/--target exclude each other");
  }
  std::vector<NamedView> views;
  if (choices == 0 || flags.view || flags.orbit) {
    const int first = flags.view.value_or(0);
    const int last = flags.view.value_or(scene::kOrbitViews - 1);
    for (int k = first; k <= last; ++k) {
      views.push_back({fmt::format("view_{:02}", k),
                       scene::orbit_camera(scene_box, k, flags.width, flags.height)});
    }
  } else if (!flags.cameras.empty()) {
    absl::StatusOr<std::vector<scene::NamedCamera>> cameras = scene::read_cameras(flags.cameras);
    if (!cameras.ok()) return cameras.status();
    for (scene::NamedCamera& named : *cameras) views.push_back({named.name, named.camera});
  } else {
    if (!flags.eye || !flags.target) {
      return absl::InvalidArgumentError("an explicit camera needs both --eye and --target");
    }
    scene::Camera camera;
    camera.eye = to_vec3(*flags.eye);
    camera.target = to_vec3(*flags.target);
    camera.up = to_vec3(flags.up);
    camera.fov_y_deg = flags.fov_deg;
    camera.width = flags.width;
    camera.height = flags.height;
    views.push_back({"camera", camera});
  }
  for (const NamedView& view : views) {
    if (absl::Status valid = scene::validate(view.camera); !valid.ok()) {
      return absl::InvalidArgumentError(
          fmt::format("{}: {}", view.stem, std::string(valid.message())));
    }
  }
  return views;
}

std::optional<std::uint64_t> parse_bytes(std::string_view text) {
  std::uint64_t value = 0;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), value);
  if (error != std::errc()) return std::nullopt;
  const std::string_view unit(end, static_cast<std::size_t>(text.data() + text.size() - end));
  if (unit.empty() || unit == "B") return value;
  if (unit == "KiB") return value << 10;
  if (unit == "MiB") return value << 20;
  if (unit == "GiB") return value << 30;
  return std::nullopt;
}

}  // namespace shardcast::cli
