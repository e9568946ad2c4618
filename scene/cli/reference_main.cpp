// shardcast-reference: renders views of a scene with the float64 reference caster and writes
// the frames of the conventions (PNG and OpenEXR with Z and primid). The accuracy oracle, as a
// program: what every other caster's output can be checked against.
//
// Exit codes: 0 success, 1 a scene that cannot be loaded or a frame that cannot be written,
// 2 a rejected camera or option; each failure is one line on stderr.

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "scene/bvh.h"
#include "scene/cli/camera_flags.h"
#include "scene/image/image_io.h"
#include "scene/ply.h"
#include "scene/reference_caster.h"
#include "scene/timing.h"

namespace {

using namespace shardcast;

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;

int fail(int code, const std::string& message) {
  fmt::print(stderr, "shardcast-reference: {}\n", message);
  return code;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"shardcast-reference: render views with the float64 reference caster"};
  std::filesystem::path scene_path;
  std::filesystem::path out_dir;
  bool json = false;
  unsigned threads = 0;
  cli::CameraFlags camera_flags;
  app.add_option("scene", scene_path, "A PLY file")->required();
  cli::add_camera_flags(app, camera_flags);
  app.add_option("--out", out_dir, "Write NAME.png and NAME.exr here");
  app.add_option("--threads", threads, "Render threads (0: one per core)");
  app.add_flag("--json", json, "Print one JSON line per view");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : kExitUsage;
  }

  const auto load_start = Clock::now();
  absl::StatusOr<scene::Mesh> mesh = scene::read_ply(scene_path);
  if (!mesh.ok()) return fail(kExitFailure, std::string(mesh.status().message()));
  absl::StatusOr<std::vector<cli::NamedView>> views =
      cli::resolve_views(camera_flags, mesh->bounds());
  if (!views.ok()) return fail(kExitUsage, std::string(views.status().message()));
  const scene::Bvh bvh = scene::Bvh::build(*mesh);
  const double setup_ms = milliseconds_since(load_start);

  if (!out_dir.empty()) {
    std::error_code error;
    std::filesystem::create_directories(out_dir, error);
    if (error) return fail(kExitFailure, fmt::format("{}: {}", out_dir.string(), error.message()));
  }
  for (const cli::NamedView& view : *views) {
    const auto start = Clock::now();
    absl::StatusOr<scene::Frame> frame =
        scene::render_reference(*mesh, bvh, view.camera, {.threads = threads});
    if (!frame.ok()) return fail(kExitUsage, std::string(frame.status().message()));
    const double render_ms = milliseconds_since(start);
    if (!out_dir.empty()) {
      if (absl::Status written = scene::write_frame_files(out_dir, view.stem, *frame);
          !written.ok()) {
        return fail(kExitFailure, std::string(written.message()));
      }
    }
    std::size_t hits = 0;
    for (scene::TriangleId id : frame->primid) hits += id != scene::kNoTriangle;
    if (json) {
      const double rays = static_cast<double>(frame->pixel_count());
      fmt::print("{}\n", nlohmann::json{{"view", view.stem},
                                        {"width", frame->width},
                                        {"height", frame->height},
                                        {"hits", hits},
                                        {"setup_ms", setup_ms},
                                        {"render_ms", render_ms},
                                        {"mrays_per_s", rays / (render_ms * 1e3)}}
                             .dump());
    }
  }
  return 0;
}
