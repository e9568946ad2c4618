#pragma once
// The camera flags every rendering program shares (shardcast-reference, shardcast-render, the
// server's batch mode), so a view is named the same way everywhere:
//   --view K | --orbit | --cameras FILE | --eye x,y,z --target x,y,z [--up x,y,z] [--fov DEG]
//   --width W --height H
// and each resolved view carries the file stem its outputs use: view_KK for orbit view K, the
// camera's NAME for a .cams line, "camera" for an explicit one.

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <CLI/CLI.hpp>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/camera.h"

namespace shardcast::cli {

struct CameraFlags {
  std::optional<int> view;
  bool orbit = false;
  std::filesystem::path cameras;
  std::optional<std::vector<double>> eye, target;
  std::vector<double> up{0.0, 1.0, 0.0};
  double fov_deg = 45.0;
  std::uint32_t width = 512;
  std::uint32_t height = 512;
};

// Registers the flags on `app`; the parsed values land in `flags`.
void add_camera_flags(CLI::App& app, CameraFlags& flags);

struct NamedView {
  std::string stem;  // output file name without extension
  scene::Camera camera;
};

// The views the flags ask for, for a scene whose box is `scene_box` (the orbit's centre and
// radius). At most one of --view, --orbit, --cameras, --eye/--target may be given; none means
// orbit view 0. A `.cams` camera keeps its own size. INVALID_ARGUMENT names the problem (and the camera is validated
// per the conventions); NOT_FOUND for a camera file that cannot be opened.
absl::StatusOr<std::vector<NamedView>> resolve_views(const CameraFlags& flags,
                                                     const scene::Bounds3d& scene_box);

// "256MiB", "1GiB", "1000000" (bytes; B, KiB, MiB, GiB); 0 means none. nullopt: not a size.
std::optional<std::uint64_t> parse_bytes(std::string_view text);

}  // namespace shardcast::cli
