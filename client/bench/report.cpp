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
#include "client/connection.h"
#include "proto/convert.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/generators.h"
#include "scene/image/image_io.h"
#include "scene/ply.h"
#include "scene/reference_caster.h"
#include "scene/timing.h"
#include "server/master.h"

namespace shardcast::bench {
namespace {

namespace v1 = shardcast::v1;
using Clock = std::chrono::steady_clock;

constexpr std::uint64_t kWorkerBudget = std::uint64_t{256} << 20;  // the thesis's cards
constexpr auto kCallDeadline = std::chrono::minutes(5);

double milliseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

struct SceneSpec {
  std::string name;        // the file is NAME.ply under the scene root
  std::string stands_for;  // what of the thesis it stands in for
  int thesis_workers = 0;  // the fewest GPUs the thesis needed (0: not in the thesis)
  std::function<absl::StatusOr<scene::Mesh>()> make;
};

// A settings combination; `label` names it in tables ("eacd single passing overlap").
struct Variant {
  std::string label;
  v1::RenderSettings settings;
};

Variant variant(v1::Traversal traversal, v1::Schedule schedule, v1::Strategy strategy,
                bool overlap) {
  Variant v;
  v.settings.set_traversal(traversal);
  v.settings.set_schedule(schedule);
  v.settings.set_strategy(strategy);
  v.settings.set_no_overlap(!overlap);
  const std::string traversal_name = traversal == v1::TRAVERSAL_DDA  ? "dda"
                                     : traversal == v1::TRAVERSAL_PC ? "pc"
                                     : traversal == v1::TRAVERSAL_ACD ? "acd"
                                                                      : "eacd";
  v.label = fmt::format("{} {} {} {}", traversal_name,
                        schedule == v1::SCHEDULE_MULTI_PASS ? "multipass" : "single",
                        strategy == v1::STRATEGY_SORT_LAST ? "sort-last" : "passing",
                        overlap ? "overlap" : "no-overlap");
  return v;
}

Variant default_variant() {
  return variant(v1::TRAVERSAL_EACD, v1::SCHEDULE_SINGLE_PASS, v1::STRATEGY_RAY_PASSING, true);
}

struct Plan {
  std::vector<SceneSpec> scenes;
  std::string primary;                 // variants and speed against error
  std::vector<std::uint32_t> sizes;    // frame time against angle, at the most workers
  std::uint32_t sweep_size = 512;      // speedup, variants, knobs
  std::vector<std::uint32_t> workers;
  std::vector<std::uint32_t> views;        // timed
  std::vector<std::uint32_t> error_views;  // compared with the reference
  std::vector<double> densities;           // besides the default 2
  std::vector<int> jpeg_qualities;
  int repeats = 10;
  // A cluster that has not loaded its scene by then is an error carrying the server's log. The
  // quick run's scenes load in seconds even under the sanitizers, so it gives up well before a
  // test's own timeout would kill it with no log.
  std::chrono::seconds load_timeout{600};
};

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

// One view's best frame of the repeats.
struct ViewTiming {
  std::string scene;
  std::uint32_t workers = 0;
  std::uint32_t size = 0;
  std::string variant;
  std::string cluster = "default";  // the cluster's flags (the orbits run on default ones)
  std::uint32_t view = 0;
  double roundtrip_ms = 0.0;  // the client's: request sent to frame received
  v1::FrameStats stats;       // of the frame with the least cluster time
};

struct SceneFit {
  std::string scene;
  std::uint64_t triangles = 0;
  std::uint64_t vertices = 0;
  std::uint32_t fewest_workers = 0;                 // under kWorkerBudget (the planner's)
  std::map<std::uint32_t, std::uint64_t> max_gpu_bytes;  // by worker count; absent: did not fit
  std::map<std::uint32_t, double> load_ms;               // slowest worker's load
};

struct ErrorRow {
  std::string knob;
  std::string value;
  double frame_ms = 0.0;     // median over the views of the best cluster (or client) time
  double primid_mismatch = -1.0;  // fraction of pixels; < 0: not applicable
  double holes = -1.0;            // pixels where the reference hits and this misses, per frame
  double z_p99 = -1.0;            // relative
  double psnr_db = 0.0;           // sRGB8 against the reference's
  std::string note;
};

// PSNR of two images of the same size (INTERNAL otherwise: a bug of the caller).
absl::StatusOr<double> psnr(const scene::Rgb8Image& a, const scene::Rgb8Image& b) {
  if (a.width != b.width || a.height != b.height) {
    return absl::InternalError(fmt::format("PSNR of a {}x{} and a {}x{} image", a.width, a.height,
                                           b.width, b.height));
  }
  double sum = 0.0;
  for (std::size_t i = 0; i < a.rgb.size(); ++i) {
    const double d = static_cast<double>(a.rgb[i]) - static_cast<double>(b.rgb[i]);
    sum += d * d;
  }
  const double mse = sum / static_cast<double>(std::max<std::size_t>(a.rgb.size(), 1));
  // Identical images: capped, so tables and plots stay finite.
  return mse == 0.0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 / mse);
}

// Box-filters an image down by an integer factor.
scene::Rgb8Image downsample(const scene::Rgb8Image& image, std::uint32_t factor) {
  scene::Rgb8Image out;
  out.width = image.width / factor;
  out.height = image.height / factor;
  out.rgb.resize(std::size_t{out.width} * out.height * 3);
  for (std::uint32_t y = 0; y < out.height; ++y) {
    for (std::uint32_t x = 0; x < out.width; ++x) {
      for (int c = 0; c < 3; ++c) {
        std::uint32_t sum = 0;
        for (std::uint32_t j = 0; j < factor; ++j) {
          for (std::uint32_t i = 0; i < factor; ++i) {
            sum += image.rgb[(std::size_t{y * factor + j} * image.width + x * factor + i) * 3 +
                             static_cast<std::size_t>(c)];
          }
        }
        out.rgb[(std::size_t{y} * out.width + x) * 3 + static_cast<std::size_t>(c)] =
            static_cast<std::uint8_t>((sum + factor * factor / 2) / (factor * factor));
      }
    }
  }
  return out;
}

// The run: clusters, scenes, references, and every row measured so far.
class Report {
 public:
  Report(const ReportOptions& options, Plan plan) : o_(options), plan_(std::move(plan)) {}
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
  // The timed views of one scene, worker count, size and settings.
  std::vector<const ViewTiming*> timings_of(const std::string& scene, std::uint32_t workers,
                                            std::uint32_t size, const std::string& variant) const;
  double median_cluster_ms(const std::string& scene, std::uint32_t workers, std::uint32_t size,
                           const std::string& variant) const;
  absl::StatusOr<scene::Frame> render_exr(const LocalCluster& cluster, const scene::Camera& camera,
                                          const v1::RenderSettings& settings);
  // Opens `scene` on `cluster`, adds its error row (knob = value) and returns the scene's info.
  absl::StatusOr<v1::SceneInfo> add_error_row(const LocalCluster& cluster, const std::string& scene,
                                              const std::string& knob, const std::string& value,
                                              const std::string& note);
  const SceneSpec& spec_of(const std::string& name) const;
  absl::Status write_tables() const;
  absl::Status write_markdown(const std::string& device) const;

  const ReportOptions& o_;
  Plan plan_;
  std::filesystem::path scene_root_;
  std::vector<SceneFit> fits_;
  std::vector<ViewTiming> timings_;
  std::vector<ErrorRow> error_rows_;
  std::map<std::string, std::pair<scene::Mesh, scene::Bvh>> meshes_;  // for the references
  std::map<std::string, scene::Frame> references_;  // "scene size view"
  std::string device_;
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
    server::ClusterOptions planning;
    planning.worker_memory = kWorkerBudget;
    planning.frame_width = planning.frame_height = 1024;
    absl::StatusOr<std::uint32_t> needed =
        server::Master::workers_needed(header->face_count, header->vertex_count, planning);
    if (!needed.ok()) return needed.status();
    fits_.push_back({spec.name, header->face_count, header->vertex_count, *needed, {}, {}});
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
  launch.server_flags = std::move(flags);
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
  if (device_.empty() && info.cells_size() > 0) device_ = info.cells(0).device();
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
    timings_.push_back(std::move(best));
  }
  spdlog::info("{} on {} workers, {}², {}: median {:.1f} ms ({:.0f} s)", info.scene(), workers,
               size, v.label, median_cluster_ms(scene_name(info), workers, size, v.label),
               milliseconds_since(start) / 1000.0);
  return absl::OkStatus();
}

std::vector<const ViewTiming*> Report::timings_of(const std::string& scene,
                                                  std::uint32_t workers, std::uint32_t size,
                                                  const std::string& variant) const {
  std::vector<const ViewTiming*> chosen;
  for (const ViewTiming& t : timings_) {
    if (t.scene == scene && t.workers == workers && t.size == size && t.variant == variant) {
      chosen.push_back(&t);
    }
  }
  return chosen;
}

double Report::median_cluster_ms(const std::string& scene, std::uint32_t workers,
                                 std::uint32_t size, const std::string& variant) const {
  std::vector<double> values;
  for (const ViewTiming* t : timings_of(scene, workers, size, variant)) {
    values.push_back(t->stats.cluster_ms());
  }
  return values.empty() ? 0.0 : percentile(values, 0.5);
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

const SceneSpec& Report::spec_of(const std::string& name) const {
  return *std::find_if(plan_.scenes.begin(), plan_.scenes.end(),
                       [&](const SceneSpec& s) { return s.name == name; });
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
    absl::StatusOr<double> db = psnr(scene::to_srgb8(*decoded), scene::to_srgb8(**ref));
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
    error_rows_.push_back(*row);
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
          render_exr(cluster, camera, default_variant().settings);
      if (!decoded.ok()) return decoded.status();
      const scene::Camera fine = scene::orbit_camera(box, static_cast<int>(view), largest, largest);
      absl::StatusOr<const scene::Frame*> ref = reference(scene, fine, static_cast<int>(view));
      if (!ref.ok()) return ref.status();
      absl::StatusOr<double> db = psnr(downsample(scene::to_srgb8(*decoded), size / common),
                                       downsample(scene::to_srgb8(**ref), largest / common));
      if (!db.ok()) return db.status();
      psnrs.push_back(*db);
    }
    ErrorRow row;
    row.knob = "resolution";
    row.value = fmt::format("{}²", size);
    row.frame_ms = median_cluster_ms(scene, workers, size, default_variant().label);
    row.psnr_db = *std::min_element(psnrs.begin(), psnrs.end());
    row.note = fmt::format("PSNR at {}² against the float64 reference at {}², box-filtered",
                           common, largest);
    error_rows_.push_back(row);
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
            render(cluster, camera, default_variant().settings, jpeg(quality), roundtrip);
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
      absl::StatusOr<double> db = psnr(*image, scene::to_srgb8(**ref));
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
    error_rows_.push_back(row);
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
      errors(cluster, *info, plan_.sweep_size, default_variant().settings);
  if (!row.ok()) return row.status();
  row->knob = knob;
  row->value = value;
  row->note = note;
  error_rows_.push_back(*std::move(row));
  return info;
}

absl::Status Report::run() {
  if (absl::Status prepared = prepare_scenes(); !prepared.ok()) return prepared;
  const std::uint32_t most = plan_.workers.back();
  const Variant base = default_variant();
  for (std::uint32_t n : plan_.workers) {
    // Every cluster starts on the smallest scene, then opens the others in turn.
    absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
        start_cluster(n, plan_.scenes.front().name, {}, "default");
    if (!cluster.ok()) return cluster.status();
    for (const SceneSpec& spec : plan_.scenes) {
      absl::StatusOr<v1::SceneInfo> info = open(**cluster, spec.name);
      SceneFit& fit = *std::find_if(fits_.begin(), fits_.end(),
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
    }
  }
  // Grid density and float (world) coordinates need clusters of their own.
  const std::uint32_t n = most;
  std::vector<double> densities = plan_.densities;
  densities.push_back(scene::GridOptions{}.density);
  std::sort(densities.begin(), densities.end());
  for (double density : densities) {
    const bool is_default = density == scene::GridOptions{}.density;
    absl::StatusOr<std::unique_ptr<LocalCluster>> cluster =
        start_cluster(n, plan_.primary, {"--grid-density", fmt::format("{}", density)},
                      fmt::format("density_{}", density));
    if (!cluster.ok()) return cluster.status();
    absl::StatusOr<v1::SceneInfo> info =
        add_error_row(**cluster, plan_.primary, "grid density",
                      fmt::format("{}{}", density, is_default ? " (default)" : ""), "");
    if (!info.ok()) return info.status();
    error_rows_.back().note =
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
  if (absl::Status s = write_tables(); !s.ok()) return s;
  return write_markdown(device_);
}

// ---- Output -------------------------------------------------------------------------------

absl::Status Report::write_tables() const {
  std::error_code ec;
  std::filesystem::create_directories(o_.out, ec);
  if (ec) return absl::InternalError(fmt::format("cannot create {}: {}", o_.out.string(), ec.message()));
  {
    std::ofstream out(o_.out / "plan.csv");
    out << "key,value\n";
    out << fmt::format("primary,{}\nsweep_size,{}\nmost_workers,{}\nrepeats,{}\nquick,{}\n",
                       plan_.primary, plan_.sweep_size, plan_.workers.back(), plan_.repeats,
                       o_.quick ? 1 : 0);
  }
  {
    std::ofstream out(o_.out / "scenes.csv");
    out << "scene,triangles,vertices,fewest_workers_256mib,thesis_workers,workers,"
           "max_gpu_mib,load_ms\n";
    for (const SceneFit& f : fits_) {
      const SceneSpec& spec = spec_of(f.scene);
      for (std::uint32_t n : plan_.workers) {
        const auto it = f.max_gpu_bytes.find(n);
        out << fmt::format("{},{},{},{},{},{},{},{}\n", f.scene, f.triangles, f.vertices,
                           f.fewest_workers, spec.thesis_workers, n,
                           it == f.max_gpu_bytes.end()
                               ? std::string("")
                               : fmt::format("{:.2f}", static_cast<double>(it->second) / (1 << 20)),
                           it == f.max_gpu_bytes.end() ? std::string("")
                                                       : fmt::format("{:.0f}", f.load_ms.at(n)));
      }
    }
  }
  {
    std::ofstream out(o_.out / "frames.csv");
    out << "scene,workers,size,variant,cluster,view,cluster_ms,cast_ms,passing_ms,composite_ms,"
           "encode_ms,server_ms,roundtrip_ms,max_busy_ms,mean_busy_ms,imbalance,rounds\n";
    for (const ViewTiming& t : timings_) {
      const v1::FrameStats& s = t.stats;
      out << fmt::format("{},{},{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},"
                         "{:.3f},{:.3f},{:.4f},{}\n",
                         t.scene, t.workers, t.size, t.variant, t.cluster, t.view, s.cluster_ms(),
                         s.cast_ms(), s.passing_ms(), s.composite_ms(), s.encode_ms(),
                         s.server_ms(), t.roundtrip_ms, s.max_busy_ms(), s.mean_busy_ms(),
                         s.imbalance(), s.rounds());
    }
  }
  {
    std::ofstream out(o_.out / "ranks.csv");
    out << "scene,workers,size,variant,cluster,view,rank,busy_ms,cast_ms,idle_ms,routing_ms,"
           "upload_ms,rays_in,rays_passed,bytes_sent\n";
    for (const ViewTiming& t : timings_) {
      for (const v1::RankStats& r : t.stats.ranks()) {
        out << fmt::format("{},{},{},{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{},{},{}\n",
                           t.scene, t.workers, t.size, t.variant, t.cluster, t.view, r.rank(),
                           r.busy_ms(), r.cast_ms(), r.idle_ms(), r.routing_ms(), r.upload_ms(),
                           r.rays_in(), r.rays_passed(), r.bytes_sent());
      }
    }
  }
  {
    std::ofstream out(o_.out / "speed_vs_error.csv");
    out << "knob,value,frame_ms,primid_mismatch,holes,z_p99,psnr_db,note\n";
    const auto optional = [](double v, const char* format) {
      return v < 0.0 ? std::string("") : fmt::format(fmt::runtime(format), v);
    };
    for (const ErrorRow& r : error_rows_) {
      out << fmt::format("{},{},{:.3f},{},{},{},{:.2f},\"{}\"\n", r.knob, r.value, r.frame_ms,
                         optional(r.primid_mismatch, "{:.3e}"), optional(r.holes, "{:.1f}"),
                         optional(r.z_p99, "{:.3e}"), r.psnr_db, r.note);
    }
  }
  for (const char* name : {"plan.csv", "scenes.csv", "frames.csv", "ranks.csv", "speed_vs_error.csv"}) {
    if (std::filesystem::file_size(o_.out / name, ec) == 0 || ec) {
      return absl::InternalError(fmt::format("cannot write {}", (o_.out / name).string()));
    }
  }
  return absl::OkStatus();
}

std::string run_text(const std::string& command) {
  std::string text;
  if (FILE* pipe = popen(command.c_str(), "r")) {
    char buffer[512];
    while (std::fgets(buffer, sizeof(buffer), pipe) != nullptr) text += buffer;
    pclose(pipe);
  }
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return text;
}

absl::Status Report::write_markdown(const std::string& device) const {
  const Plan& p = plan_;
  const std::uint32_t most = p.workers.back();
  const Variant base = default_variant();
  std::string md;
  const auto add = [&md](std::string_view text) { md += text; };
  add("# shardcast results report\n\n");
  add(fmt::format("{}Generated by `{}`. Every frame was requested through the gRPC client from a "
                  "localhost cluster started with mpiexec (the server as rank 0 and the "
                  "workers), so the times are what a user gets.\n\n",
                  o_.quick ? "**Quick run** (small scenes and sizes: checks the pipeline; its "
                             "timings mean nothing). "
                           : "",
                  o_.command));
  add("## Machine\n\n");
  add(fmt::format("- CPU: {} ({} cores online)\n",
                  run_text("sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1"),
                  std::thread::hardware_concurrency()));
  add(fmt::format("- memory: {}\n", run_text("awk '/MemTotal/ {printf \"%.1f GiB\", $2 / 1048576}' /proc/meminfo")));
  add(fmt::format("- GL renderer of the workers: {}\n", device));
  add(fmt::format("- commit: {}\n", run_text(fmt::format(
                                        "git -C {} rev-parse --short HEAD 2>/dev/null || echo unknown",
                                        SHARDCAST_SOURCE_DIR))));
  add(fmt::format("- date: {}\n", run_text("date -u '+%Y-%m-%d %H:%M UTC'")));
  add(fmt::format("- each view's time: the best of {} frames; {} orbit views; errors over views "
                  "{} against the float64 reference (scene/reference_caster.h)\n",
                  p.repeats, p.views.size(), fmt::join(p.error_views, ", ")));
  add(fmt::format("- all ranks share this machine's cores: with {} workers and the master on "
                  "{} cores the ranks take turns, so per-rank busy times matter more than "
                  "wall time\n\n",
                  most, std::thread::hardware_concurrency()));

  add("## Scenes and memory per worker\n\n");
  add("GPU memory of the largest worker's cell as measured after upload, and the fewest workers "
      "the planner allows under a 256 MiB budget per worker with a 1024² frame's targets.\n\n");
  add("| scene | stands for | triangles |");
  for (std::uint32_t n : p.workers) add(fmt::format(" {} worker{} MiB |", n, n > 1 ? "s" : ""));
  add(" fewest workers (256 MiB) | thesis |\n|---|---|---|");
  for (std::size_t i = 0; i < p.workers.size(); ++i) add("---|");
  add("---|---|\n");
  for (const SceneFit& f : fits_) {
    const SceneSpec& spec = spec_of(f.scene);
    add(fmt::format("| {} | {} | {} |", f.scene, spec.stands_for, f.triangles));
    for (std::uint32_t n : p.workers) {
      const auto it = f.max_gpu_bytes.find(n);
      add(it == f.max_gpu_bytes.end()
              ? std::string(" does not fit |")
              : fmt::format(" {:.1f} |", static_cast<double>(it->second) / (1 << 20)));
    }
    add(fmt::format(" {} | {} |\n", f.fewest_workers,
                    spec.thesis_workers > 0 ? std::to_string(spec.thesis_workers) : "—"));
  }

  add("\n## Frame time against angle (the thesis's Figures 4.2–4.7)\n\n");
  add(fmt::format("Cluster frame time (camera broadcast to composited frame) over the orbit, "
                  "{} workers, {}.\n\n",
                  most, base.label));
  add("| scene | size | median ms | min ms | max ms | client round trip ms (median) |\n"
      "|---|---|---|---|---|---|\n");
  for (const SceneSpec& spec : p.scenes) {
    for (std::uint32_t size : p.sizes) {
      std::vector<double> ms, trip;
      for (const ViewTiming* t : timings_of(spec.name, most, size, base.label)) {
        ms.push_back(t->stats.cluster_ms());
        trip.push_back(t->roundtrip_ms);
      }
      if (ms.empty()) continue;
      add(fmt::format("| {} | {}² | {:.1f} | {:.1f} | {:.1f} | {:.1f} |\n", spec.name, size,
                      percentile(ms, 0.5), *std::min_element(ms.begin(), ms.end()),
                      *std::max_element(ms.begin(), ms.end()), percentile(trip, 0.5)));
    }
  }
  add("\n");
  for (const SceneSpec& spec : p.scenes) {
    add(fmt::format("![{0}: frame time against angle](angle_{0}.png)\n", spec.name));
  }

  add(fmt::format("\n## Speedup (the thesis's Figures 4.8–4.11)\n\nMedian cluster frame time "
                  "over the orbit at {}², {}, against the fewest workers that fit each scene "
                  "(the thesis's baseline). Per-rank busy time is the work each rank did; on "
                  "{} cores, wall time cannot fall below the busy time of all ranks divided by "
                  "the cores.\n\n",
                  p.sweep_size, base.label, std::thread::hardware_concurrency()));
  add("| scene | workers | median ms | speedup | mean busy ms per worker | max/mean busy |\n"
      "|---|---|---|---|---|---|\n");
  for (const SceneSpec& spec : p.scenes) {
    double baseline = 0.0;
    std::uint32_t baseline_n = 0;
    for (std::uint32_t n : p.workers) {
      std::vector<double> busy, imbalance;
      for (const ViewTiming* t : timings_of(spec.name, n, p.sweep_size, base.label)) {
        busy.push_back(t->stats.mean_busy_ms());
        imbalance.push_back(t->stats.imbalance());
      }
      if (busy.empty()) continue;
      const double ms = median_cluster_ms(spec.name, n, p.sweep_size, base.label);
      if (baseline_n == 0) {
        baseline = ms;
        baseline_n = n;
      }
      add(fmt::format("| {} | {} | {:.1f} | {:.2f} (vs {}) | {:.1f} | {:.2f} |\n", spec.name, n, ms,
                      baseline / ms, baseline_n, percentile(busy, 0.5),
                      percentile(imbalance, 0.5)));
    }
  }
  add("\n![speedup](speedup.png)\n");

  add(fmt::format("\n## Overhead per rank (the thesis's Figure 4.12)\n\nMeans over the orbit, "
                  "{} at {}², {} workers, {}. Rank 0 is the master: its row is the frame's "
                  "composite, encode and transport (client round trip less the server's "
                  "time).\n\n",
                  p.primary, p.sweep_size, most, base.label));
  // cast_ms includes the upload; busy_ms is all but idle, so what is left of it after the cast
  // and the routing is the ray transfer (and bookkeeping).
  add("| rank | cast ms (of it upload) | CPU routing ms | ray transfer ms | idle ms | busy ms | "
      "rays in | rays passed |\n|---|---|---|---|---|---|---|---|\n");
  {
    std::map<std::uint32_t, std::array<double, 8>> sums;
    double composite = 0.0, encode = 0.0, transport = 0.0;
    int frames = 0;
    for (const ViewTiming* t : timings_of(p.primary, most, p.sweep_size, base.label)) {
      ++frames;
      composite += t->stats.composite_ms();
      encode += t->stats.encode_ms();
      transport += t->roundtrip_ms - t->stats.server_ms();
      for (const v1::RankStats& r : t->stats.ranks()) {
        auto& s = sums[r.rank()];
        s[0] += r.cast_ms();
        s[1] += r.routing_ms();
        s[2] += std::max(0.0, r.busy_ms() - r.cast_ms() - r.routing_ms());
        s[3] += r.idle_ms();
        s[4] += r.busy_ms();
        s[5] += static_cast<double>(r.rays_in());
        s[6] += static_cast<double>(r.rays_passed());
        s[7] += r.upload_ms();
      }
    }
    const double f = std::max(frames, 1);
    for (const auto& [rank, s] : sums) {
      add(fmt::format("| {} | {:.1f} ({:.2f}) | {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.0f} | {:.0f} |\n",
                      rank, s[0] / f, s[7] / f, s[1] / f, s[2] / f, s[3] / f, s[4] / f, s[5] / f,
                      s[6] / f));
    }
    add(fmt::format("| 0 (master) | composite {:.2f} ms | encode {:.2f} ms | transport {:.2f} ms "
                    "| | | | |\n",
                    composite / f, encode / f, transport / f));
  }
  add("\n![overhead per rank](overhead.png)\n");

  add(fmt::format("\n## Strategies, overlap, traversals and schedules (Figures 4.13–4.14)\n\n"
                  "{} at {}², median cluster frame time over the orbit.\n\n",
                  p.primary, p.sweep_size));
  add("| settings |");
  for (std::uint32_t n : p.workers) add(fmt::format(" {} worker{} ms |", n, n > 1 ? "s" : ""));
  add("\n|---|");
  for (std::size_t i = 0; i < p.workers.size(); ++i) add("---|");
  add("\n");
  std::vector<std::string> labels;
  for (const ViewTiming& t : timings_) {
    if (t.scene == p.primary && t.size == p.sweep_size &&
        std::find(labels.begin(), labels.end(), t.variant) == labels.end()) {
      labels.push_back(t.variant);
    }
  }
  for (const std::string& label : labels) {
    add(fmt::format("| {} |", label));
    for (std::uint32_t n : p.workers) {
      const double ms = median_cluster_ms(p.primary, n, p.sweep_size, label);
      add(ms > 0.0 ? fmt::format(" {:.1f} |", ms) : std::string(" — |"));
    }
    add("\n");
  }
  add("\n![strategies and overlap](strategies.png)\n");

  add(fmt::format("\n## Load imbalance across the orbit\n\nmax / mean worker busy time per view, "
                  "{} workers, {}² ({}): 1 is perfect balance.\n\n",
                  most, p.sweep_size, base.label));
  add("| scene | median | worst view | its max/mean |\n|---|---|---|---|\n");
  for (const SceneSpec& spec : p.scenes) {
    std::vector<double> values;
    std::uint32_t worst_view = 0;
    double worst = 0.0;
    for (const ViewTiming* t : timings_of(spec.name, most, p.sweep_size, base.label)) {
      values.push_back(t->stats.imbalance());
      if (t->stats.imbalance() > worst) {
        worst = t->stats.imbalance();
        worst_view = t->view;
      }
    }
    if (values.empty()) continue;
    add(fmt::format("| {} | {:.2f} | {} | {:.2f} |\n", spec.name, percentile(values, 0.5),
                    worst_view, worst));
  }
  add("\n![load imbalance](imbalance.png)\n");

  add(fmt::format("\n## Speed against error\n\nEach knob that trades one for the other, on {} "
                  "({} workers, {}² unless said), against the float64 reference over views {}: "
                  "primid mismatch (fraction of pixels), holes (pixels the reference hits and "
                  "the frame misses, per frame), Z relative error (p99, worst view), PSNR of "
                  "the sRGB image (worst view; 99 dB: identical). Frame time is the median "
                  "best cluster time, or the client round trip for JPEG.\n\n",
                  p.primary, most, p.sweep_size, fmt::join(p.error_views, ", ")));
  add("| knob | value | frame ms | primid mismatch | holes | Z p99 | PSNR dB | note |\n"
      "|---|---|---|---|---|---|---|---|\n");
  for (const ErrorRow& r : error_rows_) {
    const auto opt = [](double v, const char* format) {
      return v < 0.0 ? std::string("—") : fmt::format(fmt::runtime(format), v);
    };
    add(fmt::format("| {} | {} | {:.1f} | {} | {} | {} | {:.1f} | {} |\n", r.knob, r.value,
                    r.frame_ms, opt(r.primid_mismatch, "{:.2e}"), opt(r.holes, "{:.1f}"),
                    opt(r.z_p99, "{:.2e}"), r.psnr_db, r.note));
  }
  add("\n![speed against error](speed_vs_error.png)\n");
  add("\nThe tables behind every plot: `scenes.csv`, `frames.csv` (one row per view and "
      "setting), `ranks.csv` (per rank), `speed_vs_error.csv`.\n");

  std::ofstream out(o_.out / "report.md");
  out << md;
  if (!out) return absl::InternalError(fmt::format("cannot write {}", (o_.out / "report.md").string()));
  return absl::OkStatus();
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
