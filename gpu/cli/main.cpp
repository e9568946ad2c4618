// shardcast-render: renders a PLY scene with the GPU caster (gpu/renderer.h) on a headless EGL
// context: the standard orbit or one view of it, an explicit camera, or the cameras of a .cams
// file; writes PNG + EXR frames (shared/conventions.md) and, with --json, one line of timings
// per view.
//
// Exit codes: 0 success; 1 a scene that cannot be loaded (or uploaded: over the memory budget)
// or a GPU failure; 2 a rejected option or camera. Each failure prints one line.

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <charconv>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "gpu/renderer.h"
#include "scene/camera.h"
#include "scene/cli/camera_flags.h"
#include "scene/generators.h"
#include "scene/image/image_io.h"
#include "scene/ply.h"

namespace {

using namespace shardcast;

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;

struct Options {
  std::string scene_path;  // empty: the embedded bunny
  cli::CameraFlags camera;
  std::string traversal = "bvh";  // the fastest for the fewest bytes (docs/design.md)
  std::string schedule = "single";
  std::string entry = "fragment";
  std::filesystem::path out;
  bool json = false;
  std::string memory_budget = "256MiB";
  std::optional<int> device;
  int repeat = 1;
};

int fail(int code, std::string_view message) {
  fmt::print(stderr, "shardcast-render: {}\n", message);
  return code;
}

nlohmann::json stats_json(const cli::NamedView& view, const gpu::FrameSettings& settings,
                          const gpu::GpuScene& gpu_scene, const gpu::FrameStats& stats,
                          const scene::Frame& frame) {
  nlohmann::json stages = nlohmann::json::object();
  for (const gpu::StageTiming& s : stats.stages) {
    stages[s.name] = {{"gpu_ms", s.gpu_ms}, {"cpu_ms", s.cpu_ms}};
  }
  // The stages' wall times (each up to its result): llvmpipe's GL_TIME_ELAPSED ends when the
  // draw is binned, before its rasterizer threads have run, so gpu_ms undercounts there.
  double kernel_ms = 0.0;
  for (const gpu::StageTiming& s : stats.stages) kernel_ms += s.cpu_ms;
  return {
      {"view", view.stem},
      {"width", view.camera.width},
      {"height", view.camera.height},
      {"traversal", scene::to_string(settings.traversal)},
      {"schedule", gpu::to_string(settings.schedule)},
      {"build_ms", gpu_scene.build_ms()},
      {"upload_ms", gpu_scene.upload_ms()},
      {"uploaded_bytes", gpu_scene.uploaded_bytes()},
      {"setup_ms", stats.setup_ms},
      {"stages", stages},
      {"readback_ms", stats.readback_ms},
      {"frame_ms", stats.frame_ms},
      {"passes", stats.passes},
      {"live_rays", stats.live_rays},
      {"hits", stats.hits},
      {"rays_cast", stats.rays_cast},
      {"mrays_per_s", stats.mrays_per_second()},
      {"primid_digest", scene::digest_hex(scene::primid_digest(frame))},
      {"z_digest", scene::digest_hex(scene::z_digest(frame))},
      {"kernel_mrays_per_s",
       kernel_ms > 0.0 ? static_cast<double>(stats.pixels) / (kernel_ms * 1e3) : 0.0},
  };
}

int run(const Options& o) {
  absl::StatusOr<scene::Traversal> traversal = scene::parse_traversal(o.traversal);
  if (!traversal.ok()) return fail(kExitUsage, std::string(traversal.status().message()));
  absl::StatusOr<gpu::Schedule> schedule = gpu::parse_schedule(o.schedule);
  if (!schedule.ok()) return fail(kExitUsage, std::string(schedule.status().message()));
  absl::StatusOr<gpu::Entry> entry = gpu::parse_entry(o.entry);
  if (!entry.ok()) return fail(kExitUsage, std::string(entry.status().message()));
  const std::optional<std::uint64_t> budget = cli::parse_bytes(o.memory_budget);
  if (!budget) {
    return fail(kExitUsage,
                fmt::format("--memory-budget \"{}\" is not a size (e.g. 256MiB)", o.memory_budget));
  }
  if (o.repeat < 1) return fail(kExitUsage, "--repeat must be at least 1");

  absl::StatusOr<scene::Mesh> mesh =
      o.scene_path.empty() ? scene::embedded_bunny() : scene::read_ply(o.scene_path);
  if (!mesh.ok()) return fail(kExitFailure, std::string(mesh.status().message()));
  absl::StatusOr<std::vector<cli::NamedView>> views = cli::resolve_views(o.camera, mesh->bounds());
  if (!views.ok()) return fail(kExitUsage, std::string(views.status().message()));
  if (!o.out.empty()) {
    std::error_code error;
    std::filesystem::create_directories(o.out, error);
    if (error) {
      return fail(kExitFailure,
                  fmt::format("cannot create {}: {}", o.out.string(), error.message()));
    }
  }

  gpu::ContextOptions context_options;
  context_options.device_index = o.device;
  absl::StatusOr<std::unique_ptr<gpu::Renderer>> renderer = gpu::Renderer::create(context_options);
  if (!renderer.ok()) return fail(kExitFailure, std::string(renderer.status().message()));
  (*renderer)->set_entry(*entry);
  gpu::SceneUploadOptions upload_options;
  upload_options.traversals = {*traversal};
  upload_options.memory_budget = *budget;
  absl::StatusOr<std::unique_ptr<gpu::GpuScene>> gpu_scene =
      (*renderer)->upload(*mesh, upload_options);
  if (!gpu_scene.ok()) return fail(kExitFailure, std::string(gpu_scene.status().message()));

  const gpu::FrameSettings settings{*traversal, *schedule};
  absl::Status warmed = (*renderer)->warm(**gpu_scene, settings);
  if (!warmed.ok()) {
    return fail(kExitFailure, std::string(warmed.message()));
  }
  // Frames are deterministic: a repeat renders the same pixels, and only its timings differ.
  scene::Frame frame;
  for (const cli::NamedView& view : *views) {
    std::optional<gpu::FrameStats> best;
    for (int r = 0; r < o.repeat; ++r) {
      absl::StatusOr<gpu::FrameStats> stats =
          (*renderer)->render(**gpu_scene, view.camera, settings, frame);
      if (!stats.ok()) {
        return fail(
            stats.status().code() == absl::StatusCode::kInvalidArgument ? kExitUsage : kExitFailure,
            fmt::format("{}: {}", view.stem, std::string(stats.status().message())));
      }
      if (!best || stats->frame_ms < best->frame_ms) best = *std::move(stats);
    }
    if (!o.out.empty()) {
      if (absl::Status written = scene::write_frame_files(o.out, view.stem, frame); !written.ok()) {
        return fail(kExitFailure, std::string(written.message()));
      }
    }
    if (o.json) {
      fmt::print("{}\n", stats_json(view, settings, **gpu_scene, *best, frame).dump());
    } else {
      spdlog::info("{} {}x{} {} {}: {:.2f} ms, {:.2f} Mrays/s, {} hits", view.stem,
                   view.camera.width, view.camera.height, o.traversal, o.schedule, best->frame_ms,
                   best->mrays_per_second(), best->hits);
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  Options o;
  CLI::App app{"Render a PLY scene with the GPU ray caster (headless EGL)."};
  app.add_option("scene", o.scene_path, "PLY scene (default: the embedded bunny)");
  cli::add_camera_flags(app, o.camera);
  app.add_option("--traversal", o.traversal, "dda, pc, acd, eacd or bvh")->capture_default_str();
  app.add_option("--schedule", o.schedule, "multipass or single")->capture_default_str();
  app.add_option("--entry", o.entry,
                 "the single-pass kernel from a fragment or a compute shader (fragment, compute)")
      ->capture_default_str();
  app.add_option("--out", o.out, "write NAME.png and NAME.exr here");
  app.add_flag("--json", o.json, "one JSON line of timings per view on stdout");
  app.add_option("--memory-budget", o.memory_budget,
                 "GPU memory budget (B, KiB, MiB, GiB; 0: none)")
      ->capture_default_str();
  app.add_option("--device", o.device,
                 "EGL device index (default: SHARDCAST_EGL_DEVICE, else auto)");
  app.add_option("--repeat", o.repeat, "render each view N times, report the fastest")
      ->capture_default_str();
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    return fail(kExitUsage, e.what());
  }
  spdlog::set_pattern("[%H:%M:%S.%e] [%n] %v");
  return run(o);
}
