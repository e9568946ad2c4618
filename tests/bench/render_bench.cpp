// render_bench: the GPU caster against the float64 reference (accuracy) and against Embree
// (speed), on the standard orbit, per size, traversal and schedule.
//
//   render_bench [SCENE.ply] [--levels L] [--sizes 256,512,1024] [--views N] [--repeats R]
//                [--traversals dda,pc,acd,eacd,bvh] [--schedules single,multipass] [--threads T]
//                [--embree-single] [--json] [--counters]
//
// Without a scene it renders the embedded bunny subdivided `--levels` times (default 4:
// 940,544 triangles, the floor scene). Kernels are warmed before timing, so no frame
// pays a shader JIT. One traversal at a time, each view is rendered by its schedules and by
// Embree in turn before the next view. Each row: median over the views of each view's frame
// time (best of --repeats; Embree's over its samples of every traversal's turn), Mrays/s at
// that median, passes, and the primid mismatch over all views' pixels; the last column is the
// ratio to Embree's packets (the strongest ordinary use of it for primary rays).

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <glm/vec3.hpp>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "gpu/renderer.h"
#include "scene/bvh.h"
#include "scene/generators.h"
#include "scene/ply.h"
#include "scene/reference_caster.h"
#include "scene/timing.h"
#ifdef SHARDCAST_HAVE_EMBREE
#include "tests/bench/embree_caster.h"
#endif

namespace {

using namespace shardcast;

int fail(int code, const absl::Status& status) {
  fmt::print(stderr, "render_bench: {}\n", std::string(status.message()));
  return code;
}

struct Row {
  std::string caster;  // "gpu" or "embree"
  std::string traversal, schedule;
  std::uint32_t size = 0;
  double median_ms = 0.0;
  double mrays = 0.0;
  int passes = 0;
  double primid_mismatch = 0.0;  // fraction of all pixels of all views
  std::size_t hit_miss_mismatches = 0;
};

// Accumulates one caster's views into its row: each view's best time and its difference from
// the reference.
struct RowBuilder {
  explicit RowBuilder(Row first) : row(std::move(first)) {}

  Row row;
  std::vector<double> times;
  std::size_t mismatches = 0;

  void add_view(double best_ms, const scene::Frame& frame, const scene::Frame& reference) {
    times.push_back(best_ms);
    const scene::FrameDifference d = scene::compare(frame, reference);
    mismatches += d.primid_mismatches;
    row.hit_miss_mismatches += d.hit_miss_mismatches;
  }
  Row finish(double pixels_per_view) {
    row.median_ms = median(times);
    row.mrays = pixels_per_view / (row.median_ms * 1e3);
    row.primid_mismatch =
        static_cast<double>(mismatches) / (pixels_per_view * static_cast<double>(times.size()));
    return row;
  }
};

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"render_bench: GPU caster vs reference (accuracy) and Embree (speed)"};
  std::filesystem::path scene_path;
  int levels = 4;
  std::vector<std::uint32_t> sizes = {256, 512, 1024};
  int view_count = scene::kOrbitViews;
  int repeats = 1;
  bool json = false;
  unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  bool embree_single = false;
  bool counters = false;
  std::vector<std::string> traversal_names = {"dda", "pc", "acd", "eacd", "bvh"};
  std::vector<std::string> schedule_names = {"single", "multipass"};
  std::vector<std::string> entry_names = {"fragment"};
  app.add_option("scene", scene_path, "A PLY file (default: the embedded bunny, subdivided)");
  app.add_option("--levels", levels, "Subdivisions of the embedded bunny")->check(CLI::Range(0, 6));
  app.add_option("--sizes", sizes, "Square image sizes")->delimiter(',');
  app.add_option("--views", view_count, "Orbit views, spread over the 36")
      ->check(CLI::Range(1, scene::kOrbitViews));
  app.add_option("--repeats", repeats, "Frames per view; the best is kept")
      ->check(CLI::Range(1, 100));
  app.add_option("--traversals", traversal_names, "Traversals to run")->delimiter(',');
  app.add_option("--schedules", schedule_names, "Schedules to run")->delimiter(',');
  app.add_option("--entries", entry_names,
                 "The single-pass kernel's entry points: fragment, compute (a row gpu-compute)")
      ->delimiter(',');
  app.add_option("--threads", threads, "Embree's threads (default: every core)")
      ->check(CLI::Range(1u, 1024u));
  app.add_flag("--embree-single", embree_single,
               "Also time Embree one ray at a time (rtcIntersect1), a weaker second row");
  app.add_flag("--json", json, "One JSON object per row instead of the table");
  app.add_flag("--counters", counters,
               "Also count, per ray, each traversal's steps, leaves or listed cells and triangle "
               "tests (a counting kernel, single-pass; frames unchanged)");
  CLI11_PARSE(app, argc, argv);

  absl::StatusOr<scene::Mesh> mesh = [&]() -> absl::StatusOr<scene::Mesh> {
    if (!scene_path.empty()) return scene::read_ply(scene_path);
    absl::StatusOr<scene::Mesh> bunny = scene::embedded_bunny();
    if (!bunny.ok()) return bunny.status();
    return scene::subdivide(*bunny, levels);
  }();
  if (!mesh.ok()) return fail(1, mesh.status());
  std::vector<scene::Traversal> traversals;
  for (const std::string& name : traversal_names) {
    absl::StatusOr<scene::Traversal> t = scene::parse_traversal(name);
    if (!t.ok()) return fail(2, t.status());
    traversals.push_back(*t);
  }
  std::vector<gpu::Schedule> schedules;
  for (const std::string& name : schedule_names) {
    absl::StatusOr<gpu::Schedule> s = gpu::parse_schedule(name);
    if (!s.ok()) return fail(2, s.status());
    schedules.push_back(*s);
  }

  std::vector<gpu::Entry> entries;
  for (const std::string& name : entry_names) {
    absl::StatusOr<gpu::Entry> e = gpu::parse_entry(name);
    if (!e.ok()) return fail(2, e.status());
    entries.push_back(*e);
  }

  const scene::Bounds3d box = mesh->bounds();
  std::vector<int> views;
  for (int i = 0; i < view_count; ++i) views.push_back(i * scene::kOrbitViews / view_count);

  absl::StatusOr<std::unique_ptr<gpu::Renderer>> renderer = gpu::Renderer::create();
  if (!renderer.ok()) return fail(1, renderer.status());
  gpu::SceneUploadOptions upload;
  upload.traversals = traversals;
  upload.memory_budget = 0;
  absl::StatusOr<std::unique_ptr<gpu::GpuScene>> gpu_scene = (*renderer)->upload(*mesh, upload);
  if (!gpu_scene.ok()) return fail(1, gpu_scene.status());
  const scene::Bvh bvh = scene::Bvh::build(*mesh);
#ifdef SHARDCAST_HAVE_EMBREE
  absl::StatusOr<std::unique_ptr<bench::EmbreeCaster>> embree =
      bench::EmbreeCaster::create(*mesh, (*gpu_scene)->origin());
  if (!embree.ok()) spdlog::warn("Embree: {}", std::string(embree.status().message()));
#endif
  if (!json) {
    const gpu::DeviceInfo& device = (*renderer)->device();
    const glm::ivec3& n = (*gpu_scene)->grid_resolution();
    fmt::print("scene: {} triangles; device: {} ({}); {}; upload {:.1f} ms, build {:.1f} ms\n",
               mesh->triangle_count(), device.renderer, device.egl_platform,
               (*gpu_scene)->walks_a_grid() ? fmt::format("grid {}x{}x{}", n.x, n.y, n.z)
                                            : std::string("no grid (bvh alone)"),
               (*gpu_scene)->upload_ms(), (*gpu_scene)->build_ms());
    // What each structure costs a triangle: the grid's lists, offsets and splits against the
    // hierarchy's nodes, parents and triangles (the positions, shared, apart).
    std::uint64_t grid_bytes = 0;
    for (const gpu::GpuAllocation& a : (*gpu_scene)->allocations()) {
      if (a.name.starts_with("grid")) grid_bytes += a.bytes;
    }
    const auto per_triangle = [&](std::uint64_t bytes) {
      return static_cast<double>(bytes) / static_cast<double>(mesh->triangle_count());
    };
    if ((*gpu_scene)->walks_a_grid()) {
      fmt::print("grid: {:.1f} bytes a triangle; ", per_triangle(grid_bytes));
    }
    if ((*gpu_scene)->supports(scene::Traversal::kBvh)) {
      fmt::print(
          "bvh: {} nodes ({:.2f} a triangle), {} levels, {:.1f} bytes a triangle, built in "
          "{:.1f} ms",
          (*gpu_scene)->bvh_node_count(),
          static_cast<double>((*gpu_scene)->bvh_node_count()) /
              static_cast<double>(mesh->triangle_count()),
          (*gpu_scene)->bvh_depth() + 1, per_triangle((*gpu_scene)->bvh_bytes()),
          (*gpu_scene)->bvh_build_ms());
    }
    fmt::print("\n");
  }

  std::vector<Row> rows;
  // One frame for every render of every caster: no render pays first-touch page faults.
  scene::Frame frame;
  for (std::uint32_t size : sizes) {
    std::vector<scene::Frame> references;
    for (int k : views) {
      absl::StatusOr<scene::Frame> reference =
          scene::render_reference(*mesh, bvh, scene::orbit_camera(box, k, size, size));
      if (!reference.ok()) return fail(1, reference.status());
      references.push_back(*std::move(reference));
    }
    const double pixels = static_cast<double>(size) * size;
    // One traversal at a time, its schedules and Embree rendering each view in turn before the
    // next view starts, so that the machine's drift (on this VM, times move by tens of percent
    // within minutes) meets the rows of a traversal and Embree alike: the ratio is of renders
    // made in the same minutes, and Embree's row gathers a sample of every view for each
    // traversal. Traversals do not alternate view by view: llvmpipe keeps at most 2M LLVM
    // instructions of fragment shaders a context, about two single-pass kernels, and a third
    // evicted one, to be compiled again at its next draw (EACD's single pass read 657-815 ms a
    // frame at 256-1024² that way, against ~180 ms alone).
    struct GpuCaster {
      gpu::FrameSettings settings;
      gpu::Entry entry = gpu::Entry::kFragment;
      RowBuilder builder;
      bool usable = true;  // its kernels built
    };
    std::vector<GpuCaster> casters;
    for (scene::Traversal traversal : traversals) {
      for (gpu::Schedule schedule : schedules) {
        for (gpu::Entry entry : entries) {
          // Multi-pass frames draw fragment passes whatever the entry.
          if (entry == gpu::Entry::kCompute && schedule != gpu::Schedule::kSinglePass) continue;
          const std::string caster = entry == gpu::Entry::kCompute ? "gpu-compute" : "gpu";
          casters.push_back({gpu::FrameSettings{traversal, schedule}, entry,
                             RowBuilder(Row{caster, std::string(scene::to_string(traversal)),
                                            std::string(gpu::to_string(schedule)), size})});
        }
      }
    }
#ifdef SHARDCAST_HAVE_EMBREE
    // The baseline (packets, coherent) and, named as such, the single-ray use of it.
    struct EmbreeRow {
      bench::EmbreeRays rays;
      RowBuilder builder;
    };
    std::vector<EmbreeRow> embree_rows;
    if (embree.ok()) {
      for (bench::EmbreeRays rays : {bench::EmbreeRays::kPacket, bench::EmbreeRays::kSingle}) {
        if (rays == bench::EmbreeRays::kSingle && !embree_single) continue;
        embree_rows.push_back(
            {rays, RowBuilder(Row{rays == bench::EmbreeRays::kPacket ? "embree" : "embree-single",
                                  "bvh", std::string((*embree)->method(rays)), size})});
        // Warmed like the kernels: one frame untimed.
        (*embree)->render(scene::orbit_camera(box, views.front(), size, size), threads, rays,
                          frame);
      }
    }
#endif
    for (scene::Traversal traversal : traversals) {
      for (std::size_t c = 0; c < casters.size(); ++c) {
        if (casters[c].settings.traversal != traversal) continue;
        (*renderer)->set_entry(casters[c].entry);
        if (absl::Status warm = (*renderer)->warm(**gpu_scene, casters[c].settings); !warm.ok()) {
          spdlog::warn("{} {}: {}", scene::to_string(traversal),
                       gpu::to_string(casters[c].settings.schedule), std::string(warm.message()));
          casters[c].usable = false;
        }
      }
      for (std::size_t v = 0; v < views.size(); ++v) {
        const scene::Camera camera = scene::orbit_camera(box, views[v], size, size);
        for (std::size_t c = 0; c < casters.size(); ++c) {
          if (casters[c].settings.traversal != traversal || !casters[c].usable) continue;
          GpuCaster& caster = casters[c];
          (*renderer)->set_entry(caster.entry);
          double best = 1e300;
          for (int r = 0; r < repeats; ++r) {
            absl::StatusOr<gpu::FrameStats> stats =
                (*renderer)->render(**gpu_scene, camera, caster.settings, frame);
            if (!stats.ok()) return fail(1, stats.status());
            best = std::min(best, stats->frame_ms);
            caster.builder.row.passes = std::max(caster.builder.row.passes, stats->passes);
          }
          caster.builder.add_view(best, frame, references[v]);
        }
#ifdef SHARDCAST_HAVE_EMBREE
        for (EmbreeRow& e : embree_rows) {
          double best = 1e300;
          for (int r = 0; r < repeats; ++r) {
            const auto start = Clock::now();
            (*embree)->render(camera, threads, e.rays, frame);
            best = std::min(
                best, std::chrono::duration<double, std::milli>(Clock::now() - start).count());
          }
          e.builder.add_view(best, frame, references[v]);
        }
#endif
      }
    }
    for (GpuCaster& caster : casters) {
      if (caster.usable) rows.push_back(caster.builder.finish(pixels));
    }
#ifdef SHARDCAST_HAVE_EMBREE
    for (EmbreeRow& e : embree_rows) rows.push_back(e.builder.finish(pixels));
#endif
  }

  if (json) {
    for (const Row& r : rows) {
      fmt::print("{}\n", nlohmann::json{{"caster", r.caster},
                                        {"traversal", r.traversal},
                                        {"schedule", r.schedule},
                                        {"size", r.size},
                                        {"median_ms", r.median_ms},
                                        {"mrays_per_s", r.mrays},
                                        {"passes", r.passes},
                                        {"primid_mismatch", r.primid_mismatch},
                                        {"hit_miss_mismatches", r.hit_miss_mismatches}}
                             .dump());
    }
    return 0;
  }
  if (counters) {
    // A counting kernel per traversal, outside the timed renders: its counts are the same
    // walks the timed kernels take (kernels/intersect.glsl's SC_COUNTERS).
    fmt::print(
        "Per ray cast, over the {} views (steps: boxes tested by bvh, cells stepped "
        "through by a grid walk; block: llvmpipe's 4x2 pixels, its largest count over "
        "its mean)\n\n",
        views.size());
    fmt::print(
        "| size | traversal | rays | steps | leaves or listed cells | triangle tests | "
        "steps block max/mean | tests block max/mean |\n|---|---|---|---|---|---|---|---|\n");
    for (std::uint32_t size : sizes) {
      for (scene::Traversal traversal : traversals) {
        gpu::WalkCounts total;
        for (int k : views) {
          absl::StatusOr<gpu::WalkCounts> c = (*renderer)->count_walks(
              **gpu_scene, scene::orbit_camera(box, k, size, size), traversal, frame);
          if (!c.ok()) return fail(1, c.status());
          const double n = static_cast<double>(views.size());
          total.rays += c->rays;
          total.steps += c->steps / n;
          total.visits += c->visits / n;
          total.tests += c->tests / n;
          total.steps_block_max_over_mean += c->steps_block_max_over_mean / n;
          total.tests_block_max_over_mean += c->tests_block_max_over_mean / n;
        }
        fmt::print("| {} | {} | {} | {:.1f} | {:.2f} | {:.1f} | {:.2f} | {:.2f} |\n", size,
                   scene::to_string(traversal), total.rays, total.steps, total.visits, total.tests,
                   total.steps_block_max_over_mean, total.tests_block_max_over_mean);
      }
    }
    fmt::print("\n");
  }
  fmt::print("{} views of the standard orbit, best of {} per view\n\n", views.size(), repeats);
  fmt::print(
      "| size | caster | traversal | schedule | median ms | Mrays/s | passes | primid mismatch | "
      "hit/miss | vs Embree |\n");
  fmt::print("|---|---|---|---|---|---|---|---|---|---|\n");
  for (const Row& r : rows) {
    double embree_mrays = 0.0;
    for (const Row& e : rows)
      if (e.caster == "embree" && e.size == r.size) embree_mrays = e.mrays;
    fmt::print("| {} | {} | {} | {} | {:.1f} | {:.2f} | {} | {:.2e} | {} | {} |\n", r.size,
               r.caster, r.traversal, r.schedule, r.median_ms, r.mrays, r.passes, r.primid_mismatch,
               r.hit_miss_mismatches,
               embree_mrays > 0.0 ? fmt::format("{:.2f}x", r.mrays / embree_mrays) : "-");
  }
  return 0;
}
