#include "client/bench/report.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <sys/utsname.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <functional>
#include <map>
#include <numeric>
#include <array>
#include <memory>
#include <optional>
#include <thread>

#include "absl/status/statusor.h"
#include "client/bench/local_cluster.h"
#include "client/bench/report_results.h"
#include "client/bench/report_tables.h"
#include "client/connection.h"
#include "gpu/upload_plan.h"
#include "proto/convert.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/generators.h"
#include "scene/image/image_io.h"
#include "scene/image/image_ops.h"
#include "scene/ply.h"
#include "scene/reference_caster.h"
#include "scene/timing.h"

namespace shardcast::bench {
namespace {

constexpr std::uint64_t kWorkerBudget = std::uint64_t{256} << 20;  // the thesis's cards
constexpr auto kCallDeadline = std::chrono::minutes(5);

Variant variant(v1::Traversal traversal, v1::Schedule schedule, v1::Strategy strategy,
                bool overlap, bool balance = true) {
  Variant v;
  v.settings.set_traversal(traversal);
  v.settings.set_schedule(schedule);
  v.settings.set_strategy(strategy);
  v.settings.set_no_overlap(!overlap);
  v.settings.set_balance(balance);
  v.label = fmt::format("{} {} {} {}{}", scene::to_string(*wire::from_proto(traversal)),
                        gpu::to_string(*wire::from_proto(schedule)),
                        worker::to_string(*wire::from_proto(strategy)),
                        overlap ? "overlap" : "no-overlap", balance ? "" : " unbalanced");
  return v;
}

// The variant every table is measured with, and the others are compared against: a grid
// traversal, as the thesis's experiments are. The service's default (bvh, served alone) has
// rows of its own.
Variant base_variant() {
  return variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, true);
}

// The same settings with balance off (worker/balance.h).
Variant unbalanced(const Variant& v) {
  return variant(v.settings.traversal(), v.settings.schedule(), v.settings.strategy(),
                 !v.settings.no_overlap(), false);
}

Plan make_plan(const ReportOptions& o) {
  Plan p;
  p.repeats = o.repeats;
  const auto bunny = [] { return scene::embedded_bunny(); };
  const auto bunny_sub = [](int levels) {
    return [levels]() -> absl::StatusOr<scene::Mesh> {
      absl::StatusOr<scene::Mesh> base = scene::embedded_bunny();
      if (!base.ok()) return base.status();
      return scene::subdivide(*base, levels);
    };
  };
  if (o.quick) {
    p.scenes = {
        {"bunny", "the bunny itself (decimated, shared/scenes)", 0, bunny},
        {"lattice_small", "the lattice, 6^3 nodes", 0, [] { return scene::make_lattice(6); }},
        {"sphere_small", "the sphere, 8k triangles", 0,
         [] { return scene::make_sphere(8192, true); }},
    };
    p.primary = "bunny";
    p.sizes = {64, 96};
    p.sweep_size = 64;
    p.workers = {1, 2};
    p.views = {0, 9, 18, 27};
    p.error_views = {0, 18};
    p.densities = {1.0};
    p.jpeg_qualities = {50, 90};
    p.reductions = {2.0, 4.0};
    p.load_timeout = std::chrono::seconds(90);
  } else {
    p.scenes = {
        {"bunny", "the bunny itself (3,674 triangles, shared/scenes)", 0, bunny},
        {"bunny_sub4", "the subdivided bunny (thesis ~1.46M; 4 levels is the nearest)", 2,
         bunny_sub(4)},
        {"lattice", "the lattice (thesis ~627k)", 2, [] { return scene::make_lattice(26); }},
        {"sphere", "the sphere (thesis ~1.33M)", 2,
         [] { return scene::make_sphere(1'327'104, true); }},
        {"turbine", "the turbine blade scan (thesis ~1.77M): a generated hub and 24 blades", 3,
         [] { return scene::make_turbine(1'770'000); }},
        {"manuscript", "the manuscript scan (thesis ~4.31M): a generated engraved page", 4,
         [] { return scene::make_manuscript(1468); }},
    };
    p.primary = "bunny_sub4";
    p.sizes = {256, 512, 1024};
    p.sweep_size = 512;
    p.workers = {1, 2, 3, 4};
    p.views.resize(36);
    for (std::uint32_t k = 0; k < 36; ++k) p.views[k] = k;
    p.error_views = {0, 9, 18, 27};
    p.densities = {1.0, 4.0};
    p.jpeg_qualities = {30, 50, 70, 90, 100};
    p.reductions = {1.5, 2.0, 3.0, 4.0, 8.0};
  }
  if (!o.workers.empty()) p.workers = o.workers;
  std::sort(p.workers.begin(), p.workers.end());
  return p;
}

constexpr const char* kFarNote = "bunny_far_double (+1e5 on every axis)";

// "bunny" for the opened "bunny.ply".
std::string scene_name(const v1::SceneInfo& info) {
  return std::filesystem::path(info.scene()).stem().string();
}

std::uint64_t largest_cell_bytes(const v1::SceneInfo& info) {
  std::uint64_t bytes = 0;
  for (const v1::CellInfo& cell : info.cells()) bytes = std::max(bytes, cell.gpu_bytes());
  return bytes;
}

// A traversal row's note: primary rays a second at `size`, and what the cells' uploads take
// (every traversal the cluster serves, and the widest empty-space map among them), with the
// hierarchy's part and its slowest build where it is served.
std::string traversal_note(const v1::SceneInfo& info, std::uint32_t size, double frame_ms) {
  std::uint64_t bytes = 0, triangles = 0, bvh_bytes = 0;
  double bvh_build_ms = 0.0;
  for (const v1::CellInfo& cell : info.cells()) {
    bytes += cell.gpu_bytes();
    triangles += cell.triangles();
    bvh_bytes += cell.bvh_bytes();
    bvh_build_ms = std::max(bvh_build_ms, cell.bvh_build_ms());
  }
  const auto per_triangle = [&](std::uint64_t b) {
    return static_cast<double>(b) / static_cast<double>(std::max<std::uint64_t>(triangles, 1));
  };
  std::string note = fmt::format(
      "{:.2f} Mrays/s (primary); {:.1f} bytes a triangle on the GPU",
      static_cast<double>(size) * size / (frame_ms * 1e3), per_triangle(bytes));
  if (bvh_bytes > 0) {
    note += fmt::format(", the hierarchy {:.1f} of them, built in {:.0f} ms at most",
                        per_triangle(bvh_bytes), bvh_build_ms);
  }
  return note;
}

// The run: clusters, scenes, references, and every row measured so far.
class Report {
 public:
  Report(const ReportOptions& options, Plan plan) : o_(options), plan_(results_.plan) {
    results_.plan = std::move(plan);
    results_.base = base_variant();
    results_.quick = options.quick;
    results_.command = options.command;
  }
  absl::Status run();

 private:
  absl::Status prepare_scenes();
  absl::StatusOr<std::unique_ptr<LocalCluster>> start_cluster(std::uint32_t workers,
                                                              const std::string& scene,
                                                              std::vector<std::string> flags,
                                                              const std::string& name);
  absl::StatusOr<v1::SceneInfo> open(const LocalCluster& cluster, const std::string& scene);
  absl::StatusOr<v1::Frame> render(const LocalCluster& cluster, const scene::Camera& camera,
                                   const v1::RenderSettings& settings, v1::FrameFormat format,
                                   double& roundtrip_ms);
  absl::Status time_orbit(const LocalCluster& cluster, const v1::SceneInfo& info,
                          std::uint32_t workers, std::uint32_t size, const Variant& v,
                          const std::vector<std::uint32_t>& views);
  absl::StatusOr<const scene::Frame*> reference(const std::string& scene,
                                                const scene::Camera& camera, int view);
  absl::StatusOr<ErrorRow> errors(const LocalCluster& cluster, const v1::SceneInfo& info,
                                  std::uint32_t size, const v1::RenderSettings& settings);
  absl::Status speed_against_error(const LocalCluster& cluster, const v1::SceneInfo& info,
                                   std::uint32_t workers);
  absl::StatusOr<scene::Frame> render_exr(const LocalCluster& cluster, const scene::Camera& camera,
                                          const v1::RenderSettings& settings);
  // The bvh traversal as a service serves it by default, alone (no grid beside it), on the
  // primary scene at the most workers: its orbit and its traversal row of speed against error.
  absl::Status time_hierarchy();
  // Opens `scene` on `cluster`, adds its error row (knob = value) and returns the scene's info.
  absl::StatusOr<v1::SceneInfo> add_error_row(const LocalCluster& cluster, const std::string& scene,
                                              const std::string& knob, const std::string& value,
                                              const std::string& note);

  const ReportOptions& o_;
  Results results_;
  const Plan& plan_;  // results_.plan
  std::filesystem::path scene_root_;
  std::map<std::string, std::pair<scene::Mesh, scene::Bvh>> meshes_;  // for the references
  std::map<std::string, scene::Frame> references_;  // "scene size view"
  int clusters_started_ = 0;
};

absl::Status Report::prepare_scenes() {
  scene_root_ = o_.work / "scenes";
  std::filesystem::create_directories(scene_root_);
  for (const SceneSpec& spec : plan_.scenes) {
    const std::filesystem::path file = scene_root_ / (spec.name + ".ply");
    if (!std::filesystem::exists(file)) {
      absl::StatusOr<scene::Mesh> mesh = spec.make();
      if (!mesh.ok()) return mesh.status();
      if (absl::Status written = scene::write_ply(file, *mesh); !written.ok()) return written;
      spdlog::info("wrote {} ({} triangles)", file.string(), mesh->triangle_count());
    }
    // The counts the master plans with (Master::plan reads the header too).
    absl::StatusOr<scene::PlyHeaderInfo> header = scene::read_ply_header(file);
    if (!header.ok()) return header.status();
    // As the service plans it (server/main.cpp): frames up to 1024 a side, every map.
    gpu::WorkerMemory planning;
    planning.budget = kWorkerBudget;
    planning.frame_width = planning.frame_height = 1024;
    absl::StatusOr<std::uint32_t> needed =
        gpu::workers_needed(header->face_count, header->vertex_count, planning);
    if (!needed.ok()) return needed.status();
    results_.fits.push_back({spec.name, header->face_count, header->vertex_count, *needed, {}, {}});
  }
  // The far bunny (float vs re-based coordinates) comes from shared/scenes.
  const std::filesystem::path far = o_.shared_scenes / "hard" / "bunny_far_double.ply";
  if (!std::filesystem::exists(far)) {
    return absl::NotFoundError(fmt::format("{} is missing (--shared-scenes)", far.string()));
  }
  std::filesystem::copy_file(far, scene_root_ / "bunny_far_double.ply",
                             std::filesystem::copy_options::overwrite_existing);
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<LocalCluster>> Report::start_cluster(
    std::uint32_t workers, const std::string& scene, std::vector<std::string> flags,
    const std::string& name) {
  ClusterLaunch launch;
  launch.server = SHARDCAST_SERVER_PATH;
  launch.worker = SHARDCAST_WORKER_PATH;
  launch.scene_root = scene_root_;
  launch.scene = scene + ".ply";
  launch.workers = workers;
  // The thesis's four grid traversals, where `flags` name none: the report's tables compare
  // them.
  if (std::find(flags.begin(), flags.end(), "--traversal") == flags.end()) {
    launch.server_flags = {"--traversal", "dda,pc,acd,eacd"};
  }
  launch.server_flags.insert(launch.server_flags.end(), flags.begin(), flags.end());
  launch.run_dir = o_.work / fmt::format("cluster_{}_{}", clusters_started_++, name);
  launch.load_timeout = plan_.load_timeout;
  return LocalCluster::start(launch);
}

absl::StatusOr<v1::SceneInfo> Report::open(const LocalCluster& cluster, const std::string& scene) {
  v1::OpenSceneRequest request;
  request.set_scene(scene + ".ply");
  v1::SceneInfo info;
  auto context = cluster.connection().context(kCallDeadline);
  if (grpc::Status st = cluster.connection().stub().OpenScene(context.get(), request, &info);
      !st.ok()) {
    return client::to_status(st);
  }
  if (results_.device.empty() && info.cells_size() > 0) {
    results_.device = info.cells(0).device();
  }
  return info;
}

absl::StatusOr<v1::Frame> Report::render(const LocalCluster& cluster, const scene::Camera& camera,
                                         const v1::RenderSettings& settings,
                                         v1::FrameFormat format, double& roundtrip_ms) {
  v1::RenderFrameRequest request;
  *request.mutable_camera() = wire::to_proto(camera);
  *request.mutable_settings() = settings;
  *request.mutable_format() = format;
  v1::Frame frame;
  auto context = cluster.connection().context(kCallDeadline);
  const Clock::time_point start = Clock::now();
  if (grpc::Status st = cluster.connection().stub().RenderFrame(context.get(), request, &frame);
      !st.ok()) {
    return client::to_status(st);
  }
  roundtrip_ms = milliseconds_since(start);
  return frame;
}

v1::FrameFormat jpeg(int quality) {
  v1::FrameFormat format;
  format.set_encoding(v1::ENCODING_JPEG);
  format.set_jpeg_quality(static_cast<std::uint32_t>(quality));
  return format;
}

v1::FrameFormat exr() {
  v1::FrameFormat format;
  format.set_encoding(v1::ENCODING_EXR);
  return format;
}

absl::Status Report::time_orbit(const LocalCluster& cluster, const v1::SceneInfo& info,
                                std::uint32_t workers, std::uint32_t size, const Variant& v,
                                const std::vector<std::uint32_t>& views) {
  const scene::Bounds3d box = wire::from_proto(info.bounds());
  const Clock::time_point start = Clock::now();
  for (std::uint32_t view : views) {
    const scene::Camera camera = scene::orbit_camera(box, static_cast<int>(view), size, size);
    ViewTiming best;
    for (int r = 0; r < plan_.repeats; ++r) {
      double roundtrip = 0.0;
      // JPEG at 90: what a streaming viewer gets (its encode and transport are in the frame).
      absl::StatusOr<v1::Frame> frame = render(cluster, camera, v.settings, jpeg(90), roundtrip);
      if (!frame.ok()) return frame.status();
      if (r == 0 || frame->stats().cluster_ms() < best.stats.cluster_ms()) {
        best.stats = frame->stats();
        best.roundtrip_ms = roundtrip;
      }
    }
    best.scene = scene_name(info);
    best.workers = workers;
    best.size = size;
    best.variant = v.label;
    best.view = view;
    results_.timings.push_back(std::move(best));
  }
  spdlog::info("{} on {} workers, {}², {}: median {:.1f} ms ({:.0f} s)", info.scene(), workers,
               size, v.label,
               results_.median_cluster_ms(scene_name(info), workers, size, v.label),
               milliseconds_since(start) / 1000.0);
  return absl::OkStatus();
}

absl::StatusOr<scene::Frame> Report::render_exr(const LocalCluster& cluster,
                                                const scene::Camera& camera,
                                                const v1::RenderSettings& settings) {
  double roundtrip = 0.0;
  absl::StatusOr<v1::Frame> frame = render(cluster, camera, settings, exr(), roundtrip);
  if (!frame.ok()) return frame.status();
  const auto* bytes = reinterpret_cast<const std::uint8_t*>(frame->data().data());
  return scene::decode_exr({bytes, frame->data().size()});
}

absl::StatusOr<const scene::Frame*> Report::reference(const std::string& scene,
                                                      const scene::Camera& camera, int view) {
  const std::string key = fmt::format("{} {} {}", scene, camera.width, view);
  if (auto it = references_.find(key); it != references_.end()) return &it->second;
  auto mesh_it = meshes_.find(scene);
  if (mesh_it == meshes_.end()) {
    absl::StatusOr<scene::Mesh> mesh = scene::read_ply(scene_root_ / (scene + ".ply"));
    if (!mesh.ok()) return mesh.status();
    scene::Bvh bvh = scene::Bvh::build(*mesh);
    mesh_it = meshes_.emplace(scene, std::make_pair(*std::move(mesh), std::move(bvh))).first;
  }
  absl::StatusOr<scene::Frame> frame =
      scene::render_reference(mesh_it->second.first, mesh_it->second.second, camera);
  if (!frame.ok()) return frame.status();
  return &references_.emplace(key, *std::move(frame)).first->second;
}

// The error of `settings` over the error views at `size`, against the reference, and the
// median best cluster time of those views (each the best of the repeats).
absl::StatusOr<ErrorRow> Report::errors(const LocalCluster& cluster, const v1::SceneInfo& info,
                                        std::uint32_t size, const v1::RenderSettings& settings) {
  const std::string scene = scene_name(info);
  const scene::Bounds3d box = wire::from_proto(info.bounds());
  ErrorRow row;
  std::vector<double> times, mismatch, holes, z99, psnrs;
  for (std::uint32_t view : plan_.error_views) {
    const scene::Camera camera = scene::orbit_camera(box, static_cast<int>(view), size, size);
    double best = 0.0;
    for (int r = 0; r < plan_.repeats; ++r) {
      double roundtrip = 0.0;
      absl::StatusOr<v1::Frame> timed = render(cluster, camera, settings, jpeg(90), roundtrip);
      if (!timed.ok()) return timed.status();
      if (r == 0 || timed->stats().cluster_ms() < best) best = timed->stats().cluster_ms();
    }
    times.push_back(best);
    absl::StatusOr<scene::Frame> decoded = render_exr(cluster, camera, settings);
    if (!decoded.ok()) return decoded.status();
    absl::StatusOr<const scene::Frame*> ref = reference(scene, camera, static_cast<int>(view));
    if (!ref.ok()) return ref.status();
    const scene::FrameDifference d = scene::compare(*decoded, **ref);
    mismatch.push_back(static_cast<double>(d.primid_mismatches) / static_cast<double>(d.pixels));
    holes.push_back(static_cast<double>(d.hit_miss_mismatches));
    z99.push_back(d.z_relative_error_p99);
    absl::StatusOr<double> db = scene::psnr(scene::to_srgb8(*decoded), scene::to_srgb8(**ref));
    if (!db.ok()) return db.status();
    psnrs.push_back(*db);
  }
  const auto mean = [](const std::vector<double>& v) {
    double sum = 0.0;
    for (double x : v) sum += x;
    return v.empty() ? 0.0 : sum / static_cast<double>(v.size());
  };
  row.frame_ms = percentile(times, 0.5);
  row.primid_mismatch = mean(mismatch);
  row.holes = mean(holes);
  row.z_p99 = *std::max_element(z99.begin(), z99.end());
  row.psnr_db = *std::min_element(psnrs.begin(), psnrs.end());
  return row;
}

// Traversal, resolution and JPEG quality on the primary scene (the cluster's default grid).
absl::Status Report::speed_against_error(const LocalCluster& cluster, const v1::SceneInfo& info,
                                         std::uint32_t workers) {
  const std::string scene = scene_name(info);
  for (v1::Traversal t : {v1::TRAVERSAL_DDA, v1::TRAVERSAL_PC, v1::TRAVERSAL_ACD,
                          v1::TRAVERSAL_EACD}) {
    const Variant v = variant(t, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, true);
    absl::StatusOr<ErrorRow> row = errors(cluster, info, plan_.sweep_size, v.settings);
    if (!row.ok()) return row.status();
    row->knob = "traversal";
    row->value = v.label.substr(0, v.label.find(' '));
    row->note = traversal_note(info, plan_.sweep_size, row->frame_ms);
    results_.errors.push_back(*row);
  }
  // Resolution: each size's frame box-filtered down to the smallest, against the reference at
  // the largest size filtered the same way (what a lower resolution loses).
  const scene::Bounds3d box = wire::from_proto(info.bounds());
  const std::uint32_t largest = plan_.sizes.back();
  std::uint32_t common = largest;  // every size is a multiple of it
  for (std::uint32_t size : plan_.sizes) common = std::gcd(common, size);
  for (std::uint32_t size : plan_.sizes) {
    std::vector<double> psnrs;
    for (std::uint32_t view : plan_.error_views) {
      const scene::Camera camera = scene::orbit_camera(box, static_cast<int>(view), size, size);
      absl::StatusOr<scene::Frame> decoded =
          render_exr(cluster, camera, base_variant().settings);
      if (!decoded.ok()) return decoded.status();
      const scene::Camera fine = scene::orbit_camera(box, static_cast<int>(view), largest, largest);
      absl::StatusOr<const scene::Frame*> ref = reference(scene, fine, static_cast<int>(view));
      if (!ref.ok()) return ref.status();
      absl::StatusOr<double> db = scene::psnr(scene::downsample(scene::to_srgb8(*decoded), size / common),
                                       scene::downsample(scene::to_srgb8(**ref), largest / common));
      if (!db.ok()) return db.status();
      psnrs.push_back(*db);
    }
    ErrorRow row;
    row.knob = "resolution";
    row.value = fmt::format("{}²", size);
    row.frame_ms = results_.median_cluster_ms(scene, workers, size, base_variant().label);
    row.psnr_db = *std::min_element(psnrs.begin(), psnrs.end());
    row.note = fmt::format("PSNR at {}² against the float64 reference at {}², box-filtered",
                           common, largest);
    results_.errors.push_back(row);
  }
  // JPEG quality: what streaming costs (client round trip, bytes) against what it loses.
  for (int quality : plan_.jpeg_qualities) {
    std::vector<double> roundtrips, psnrs, sizes;
    for (std::uint32_t view : plan_.error_views) {
      const scene::Camera camera =
          scene::orbit_camera(box, static_cast<int>(view), plan_.sweep_size, plan_.sweep_size);
      double best = 0.0;
      std::optional<v1::Frame> kept;
      for (int r = 0; r < plan_.repeats; ++r) {
        double roundtrip = 0.0;
        absl::StatusOr<v1::Frame> frame =
            render(cluster, camera, base_variant().settings, jpeg(quality), roundtrip);
        if (!frame.ok()) return frame.status();
        if (r == 0 || roundtrip < best) best = roundtrip;
        kept = *std::move(frame);
      }
      const auto* bytes = reinterpret_cast<const std::uint8_t*>(kept->data().data());
      absl::StatusOr<scene::Rgb8Image> image = scene::decode_rgb8({bytes, kept->data().size()}, "jpeg");
      if (!image.ok()) return image.status();
      absl::StatusOr<const scene::Frame*> ref = reference(scene, camera, static_cast<int>(view));
      if (!ref.ok()) return ref.status();
      roundtrips.push_back(best);
      absl::StatusOr<double> db = scene::psnr(*image, scene::to_srgb8(**ref));
      if (!db.ok()) return db.status();
      psnrs.push_back(*db);
      sizes.push_back(static_cast<double>(kept->data().size()) / 1024.0);
    }
    ErrorRow row;
    row.knob = "jpeg quality";
    row.value = std::to_string(quality);
    row.frame_ms = percentile(roundtrips, 0.5);
    row.psnr_db = *std::min_element(psnrs.begin(), psnrs.end());
    row.note = fmt::format("client round trip; {:.1f} KiB a frame", percentile(sizes, 0.5));
    results_.errors.push_back(row);
  }
  // An interactive stream's reduction while the camera moves: the frame at 1/r per side,
  // stretched bilinearly as shardcast-view shows it, against the full frame of the same camera
  // (the one that follows at rest).
  for (double reduction : plan_.reductions) {
    std::vector<double> times, psnrs;
    for (std::uint32_t view : plan_.error_views) {
      const scene::Camera camera =
          scene::orbit_camera(box, static_cast<int>(view), plan_.sweep_size, plan_.sweep_size);
      const scene::Camera reduced = scene::reduced_camera(camera, reduction);
      double best = 0.0;
      std::optional<scene::Frame> frame;
      for (int r = 0; r < plan_.repeats; ++r) {
        double roundtrip = 0.0;
        absl::StatusOr<v1::Frame> encoded =
            render(cluster, reduced, base_variant().settings, exr(), roundtrip);
        if (!encoded.ok()) return encoded.status();
        if (r == 0 || encoded->stats().cluster_ms() < best) {
          best = encoded->stats().cluster_ms();
          const auto* bytes = reinterpret_cast<const std::uint8_t*>(encoded->data().data());
          absl::StatusOr<scene::Frame> decoded = scene::decode_exr({bytes, encoded->data().size()});
          if (!decoded.ok()) return decoded.status();
          frame = *std::move(decoded);
        }
      }
      absl::StatusOr<scene::Frame> full = render_exr(cluster, camera, base_variant().settings);
      if (!full.ok()) return full.status();
      absl::StatusOr<double> db = scene::psnr(
          scene::resize_bilinear(scene::to_srgb8(*frame), camera.width, camera.height),
          scene::to_srgb8(*full));
      if (!db.ok()) return db.status();
      times.push_back(best);
      psnrs.push_back(*db);
    }
    const scene::Camera reduced = scene::reduced_camera(
        scene::orbit_camera(box, 0, plan_.sweep_size, plan_.sweep_size), reduction);
    ErrorRow row;
    row.knob = "interactive reduction";
    row.value = fmt::format("1/{:g}", reduction);
    row.frame_ms = percentile(times, 0.5);
    row.psnr_db = *std::min_element(psnrs.begin(), psnrs.end());
    row.note = fmt::format("{}x{}, stretched bilinearly; PSNR against the full frame", reduced.width,
                           reduced.height);
    results_.errors.push_back(row);
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::SceneInfo> Report::add_error_row(const LocalCluster& cluster,
                                                    const std::string& scene,
                                                    const std::string& knob,
                                                    const std::string& value,
                                                    const std::string& note) {
  absl::StatusOr<v1::SceneInfo> info = open(cluster, scene);
  if (!info.ok()) return info.status();
  absl::StatusOr<ErrorRow> row =
      errors(cluster, *info, plan_.sweep_size, base_variant().settings);
  if (!row.ok()) return row.status();
  row->knob = knob;
  row->value = value;
  row->note = note;
  results_.errors.push_back(*std::move(row));
  return info;
}

absl::Status Report::time_hierarchy() {
  const std::uint32_t most = plan_.workers.back();
  absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
      start_cluster(most, plan_.primary, {"--traversal", "bvh"}, "bvh");
  if (!cluster.ok()) return cluster.status();
  absl::StatusOr<v1::SceneInfo> info = open(**cluster, plan_.primary);
  if (!info.ok()) return info.status();
  const Variant v =
      variant(v1::TRAVERSAL_BVH, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, true);
  if (absl::Status s = time_orbit(**cluster, *info, most, plan_.sweep_size, v, plan_.views);
      !s.ok()) {
    return s;
  }
  absl::StatusOr<ErrorRow> row = errors(**cluster, *info, plan_.sweep_size, v.settings);
  if (!row.ok()) return row.status();
  row->knob = "traversal";
  row->value = "bvh";
  row->note = traversal_note(*info, plan_.sweep_size, row->frame_ms) + "; served alone";
  // Beside the grid traversals' rows.
  const auto last_traversal = std::find_if(results_.errors.rbegin(), results_.errors.rend(),
                                           [](const ErrorRow& r) { return r.knob == "traversal"; });
  results_.errors.insert(last_traversal.base(), *std::move(row));
  return absl::OkStatus();
}

absl::Status Report::run() {
  if (absl::Status prepared = prepare_scenes(); !prepared.ok()) return prepared;
  const std::uint32_t most = plan_.workers.back();
  const Variant base = base_variant();
  // The most workers' cluster with the default flags, kept for the default density's row.
  std::unique_ptr<LocalCluster> most_default;
  for (std::uint32_t n : plan_.workers) {
    // Every cluster starts on the smallest scene, then opens the others in turn.
    absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
        start_cluster(n, plan_.scenes.front().name, {}, "default");
    if (!cluster.ok()) return cluster.status();
    for (const SceneSpec& spec : plan_.scenes) {
      absl::StatusOr<v1::SceneInfo> info = open(**cluster, spec.name);
      SceneFit& fit = *std::find_if(results_.fits.begin(), results_.fits.end(),
                                    [&](const SceneFit& f) { return f.scene == spec.name; });
      if (!info.ok()) {
        if (info.status().code() != absl::StatusCode::kResourceExhausted) return info.status();
        spdlog::info("{} does not fit {} workers: {}", spec.name, n, std::string(info.status().message()));
        continue;
      }
      double load_ms = 0.0;
      for (const v1::CellInfo& cell : info->cells()) load_ms = std::max(load_ms, cell.load_ms());
      fit.max_gpu_bytes[n] = largest_cell_bytes(*info);
      fit.load_ms[n] = load_ms;
      std::vector<std::uint32_t> sizes = {plan_.sweep_size};
      if (n == most) sizes = plan_.sizes;
      for (std::uint32_t size : sizes) {
        if (absl::Status s = time_orbit(**cluster, *info, n, size, base, plan_.views); !s.ok()) {
          return s;
        }
      }
      if (n == most) {
        // Balance off on the same cluster: the thesis's cells, each its own worker's rays.
        for (const v1::CellInfo& cell : info->cells()) {
          if (cell.holders_size() > 1) {
            fit.replicas += static_cast<std::uint32_t>(cell.holders_size() - 1);
            fit.replica_bytes += static_cast<std::uint64_t>(cell.holders_size() - 1) * cell.gpu_bytes();
          }
        }
        if (absl::Status s = time_orbit(**cluster, *info, n, plan_.sweep_size, unbalanced(base),
                                        plan_.views);
            !s.ok()) {
          return s;
        }
      }
      if (spec.name != plan_.primary) continue;
      std::vector<Variant> variants = {
          variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, false),
          variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_SORT_LAST, true),
          variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_SORT_LAST, false)};
      if (n == most) {
        for (v1::Traversal t : {v1::TRAVERSAL_DDA, v1::TRAVERSAL_PC, v1::TRAVERSAL_ACD}) {
          variants.push_back(variant(t, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, true));
        }
        variants.push_back(
            variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_MULTI_PASS, v1::STRATEGY_RAY_PASSING, true));
      }
      for (const Variant& v : variants) {
        if (absl::Status s = time_orbit(**cluster, *info, n, plan_.sweep_size, v, plan_.views);
            !s.ok()) {
          return s;
        }
      }
      if (n == most) {
        if (absl::Status s = speed_against_error(**cluster, *info, n); !s.ok()) return s;
      }
    }
    // Re-based (the default) on the far bunny, at the most workers.
    if (n == most) {
      absl::StatusOr<v1::SceneInfo> far =
          add_error_row(**cluster, "bunny_far_double", "coordinates", "re-based", kFarNote);
      if (!far.ok()) return far.status();
      most_default = *std::move(cluster);
    }
  }
  // Grid density and float (world) coordinates need clusters of their own, but for the
  // default density, which is the default cluster's.
  const std::uint32_t n = most;
  std::vector<double> densities = plan_.densities;
  densities.push_back(scene::GridOptions{}.density);
  std::sort(densities.begin(), densities.end());
  for (double density : densities) {
    const bool is_default = density == scene::GridOptions{}.density;
    absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
        is_default && most_default != nullptr
            ? std::move(most_default)
            : start_cluster(n, plan_.primary, {"--grid-density", fmt::format("{}", density)},
                            fmt::format("density_{}", density));
    if (!cluster.ok()) return cluster.status();
    absl::StatusOr<v1::SceneInfo> info =
        add_error_row(**cluster, plan_.primary, "grid density",
                      fmt::format("{}{}", density, is_default ? " (default)" : ""), "");
    if (!info.ok()) return info.status();
    results_.errors.back().note =
        fmt::format("{:.1f} MiB GPU memory on the largest worker",
                    static_cast<double>(largest_cell_bytes(*info)) / (1 << 20));
  }
  {
    absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
        start_cluster(n, "bunny_far_double", {"--no-rebase"}, "no_rebase");
    if (!cluster.ok()) return cluster.status();
    absl::StatusOr<v1::SceneInfo> info = add_error_row(**cluster, "bunny_far_double", "coordinates",
                                                       "float (world origin)", kFarNote);
    if (!info.ok()) return info.status();
  }
  if (absl::Status s = time_hierarchy(); !s.ok()) return s;
  if (absl::Status s = write_tables(o_.out, results_); !s.ok()) return s;
  return write_markdown(o_.out, results_);
}

}  // namespace

absl::Status write_report(const ReportOptions& options) {
  Report report(options, make_plan(options));
  if (absl::Status s = report.run(); !s.ok()) return s;
  if (!options.plots) return absl::OkStatus();
  const std::string command = fmt::format("{} {} {}", SHARDCAST_PYTHON3, SHARDCAST_PLOT_SCRIPT,
                                          options.out.string());
  if (std::system(command.c_str()) != 0) {
    return absl::InternalError(fmt::format("the plots failed: {}", command));
  }
  return absl::OkStatus();
}

}  // namespace shardcast::bench
