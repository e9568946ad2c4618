#include "client/bench/scale_command.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <memory>
#include <numeric>
#include <optional>
#include <sstream>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "client/bench/scale_model.h"
#include "gpu/frame_settings.h"
#include "gpu/upload_plan.h"
#include "scene/bsp.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/image/image_io.h"
#include "scene/ply.h"
#include "scene/reference_caster.h"
#include "scene/timing.h"
#include "worker/balance.h"
#include "worker/composite.h"
#include "worker/messages.h"

namespace shardcast::bench {
namespace {

namespace fs = std::filesystem;

constexpr auto kOrbitViews = static_cast<std::uint32_t>(scene::kOrbitViews);
constexpr std::uint64_t kMaxBspPoints = std::uint64_t{1} << 24;  // server/cluster.h's default

// ---- Measured runs: the server's --json lines --------------------------------------------

struct MeasuredPiece {
  std::uint32_t cell = 0;
  double cpu_ms = 0.0;
  std::uint64_t rays_in = 0;
};
struct MeasuredRank {
  double cpu_ms = 0.0;
  double busy_ms = 0.0;
  std::uint64_t rays_in = 0, rays_hit = 0, rays_passed = 0, bytes_sent = 0;
  std::uint32_t rounds = 0;
  std::vector<MeasuredPiece> cells;
};
struct MeasuredFrame {
  std::uint32_t view = 0;
  std::uint32_t rounds = 0;
  double composite_ms = 0.0;
  std::vector<MeasuredRank> ranks;  // worker w = ranks[w]
  double max_cpu_ms() const {
    double m = 0.0;
    for (const MeasuredRank& r : ranks) m = std::max(m, r.cpu_ms);
    return m;
  }
  std::uint64_t bytes_sent() const {
    std::uint64_t b = 0;
    for (const MeasuredRank& r : ranks) b += r.bytes_sent;
    return b;
  }
};

// A frame's view: the orbit's number ("view_03"), or, for a cameras file (`by_order`), its place
// in the file.
absl::StatusOr<std::vector<MeasuredFrame>> parse_frames(const fs::path& file, bool by_order) {
  std::ifstream in(file);
  if (!in) return absl::NotFoundError(fmt::format("cannot read {}", file.string()));
  std::vector<MeasuredFrame> frames;
  std::string line;
  while (std::getline(in, line)) {
    const nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded() || !j.contains("view") || !j.contains("ranks")) continue;
    MeasuredFrame f;
    if (by_order) {
      f.view = static_cast<std::uint32_t>(frames.size());
    } else {
      const std::string view = j["view"].get<std::string>();  // "view_03"
      f.view = static_cast<std::uint32_t>(std::stoul(view.substr(view.find('_') + 1)));
    }
    f.rounds = j["rounds"].get<std::uint32_t>();
    f.composite_ms = j["composite_ms"].get<double>();
    for (const nlohmann::json& r : j["ranks"]) {
      MeasuredRank rank;
      rank.cpu_ms = r["cpu_ms"].get<double>();
      rank.busy_ms = r["busy_ms"].get<double>();
      rank.rays_in = r["rays_in"].get<std::uint64_t>();
      rank.rays_hit = r["rays_hit"].get<std::uint64_t>();
      rank.rays_passed = r["rays_passed"].get<std::uint64_t>();
      rank.bytes_sent = r["bytes_sent"].get<std::uint64_t>();
      rank.rounds = r["rounds"].get<std::uint32_t>();
      for (const nlohmann::json& c : r["cells"]) {
        rank.cells.push_back({c["cell"].get<std::uint32_t>(), c["cpu_ms"].get<double>(),
                              c["rays_in"].get<std::uint64_t>()});
      }
      f.ranks.push_back(std::move(rank));
    }
    frames.push_back(std::move(f));
  }
  if (frames.empty()) return absl::DataLossError(fmt::format("no frames in {}", file.string()));
  return frames;
}

// The orbit of `scene` at `size`² (or the views of `cameras`, where named) on a localhost
// cluster of `workers`, every cell on its own worker (--balance off: the thesis's cluster,
// which the model's pieces describe one to one), without a memory budget (the planner would
// refuse one worker the 4.3M manuscript).
absl::StatusOr<std::vector<MeasuredFrame>> measure(const fs::path& scene, std::uint32_t workers,
                                                   std::uint32_t size, const ScaleOptions& o,
                                                   const fs::path& cameras = {}) {
  const fs::path dir = o.work / "measured";
  fs::create_directories(dir);
  const std::string stem =
      cameras.empty()
          ? fmt::format("{}_{}_w{}", scene.stem().string(), size, workers)
          : fmt::format("{}_{}_w{}", scene.stem().string(), cameras.stem().string(), workers);
  const fs::path file = dir / (stem + ".jsonl");
  const bool by_order = !cameras.empty();
  if (!o.remeasure && fs::exists(file)) return parse_frames(file, by_order);
  const fs::path partial = dir / (stem + ".partial");
  const fs::path log = dir / (stem + ".log");
  const std::string views =
      cameras.empty() ? fmt::format("--orbit --width {} --height {}", size, size)
                      : fmt::format("--cameras '{}'", cameras.string());
  const std::string command = fmt::format(
      "mpiexec -n 1 '{}' --batch '{}' {} --json --balance off --worker-memory 0 "
      ": -n {} '{}' > '{}' 2> '{}'",
      o.server.empty() ? fs::path(SHARDCAST_SERVER_PATH).string() : o.server.string(),
      scene.string(), views, workers,
      o.worker.empty() ? fs::path(SHARDCAST_WORKER_PATH).string() : o.worker.string(),
      partial.string(), log.string());
  spdlog::info("measuring: {}", command);
  if (std::system(command.c_str()) != 0) {
    return absl::InternalError(
        fmt::format("the measured run failed (see {}): {}", log.string(), command));
  }
  fs::rename(partial, file);
  return parse_frames(file, by_order);
}

// ---- Scenes as the simulator holds them ---------------------------------------------------

struct SimScene {
  std::string name;
  fs::path bsp_file;  // the BSP's and the triangle counts' scene
  fs::path hit_file;  // the surface the hits are found on
  scene::PlySample sample;
  scene::Mesh mesh;
  scene::Bvh bvh;
  double count_scale = 1.0;  // the BSP scene's triangles per hit mesh triangle
  glm::dvec3 origin{0.0};
  std::map<std::uint32_t, scene::BspTree> trees;
  std::map<std::uint32_t, std::vector<CellGrid>> grids;
  std::map<std::uint32_t, std::vector<std::uint64_t>> cell_triangles;
};

absl::StatusOr<std::unique_ptr<SimScene>> load_scene(const std::string& spec) {
  auto s = std::make_unique<SimScene>();
  const std::size_t eq = spec.find('=');
  s->bsp_file = spec.substr(0, eq);
  s->hit_file = eq == std::string::npos ? s->bsp_file : fs::path(spec.substr(eq + 1));
  s->name = s->bsp_file.stem().string();
  const Clock::time_point start = Clock::now();
  absl::StatusOr<scene::PlySample> sample = scene::sample_ply_points(s->bsp_file, kMaxBspPoints);
  if (!sample.ok()) return sample.status();
  s->sample = *std::move(sample);
  absl::StatusOr<scene::Mesh> mesh = scene::read_ply(s->hit_file);
  if (!mesh.ok()) return mesh.status();
  s->mesh = *std::move(mesh);
  s->bvh = scene::Bvh::build(s->mesh);
  s->count_scale = static_cast<double>(s->sample.triangle_count) /
                   static_cast<double>(std::max<std::size_t>(s->mesh.triangle_count(), 1));
  s->origin = gpu::rebasing_origin(s->sample.root_box);
  spdlog::info("{}: {} triangles (hits on {}, {} triangles), loaded in {:.1f} s", s->name,
               s->sample.triangle_count, s->hit_file.filename().string(),
               s->mesh.triangle_count(),
               std::chrono::duration<double>(Clock::now() - start).count());
  return s;
}

absl::Status prepare_cells(SimScene& s, std::uint32_t cells) {
  if (s.trees.contains(cells)) return absl::OkStatus();
  absl::StatusOr<scene::BspTree> tree =
      scene::build_bsp(s.sample.points, s.sample.root_box, cells);
  if (!tree.ok()) return tree.status();
  // Each cell's triangles as the worker reads them (every triangle the cell's box overlaps),
  // counted on the hit mesh and scaled to the BSP scene's triangle count.
  const scene::BspAssignment assignment = scene::assign_triangles(*tree, s.mesh);
  std::vector<std::uint64_t> counts(cells);
  for (std::uint32_t c = 0; c < cells; ++c) {
    counts[c] = static_cast<std::uint64_t>(
        std::llround(static_cast<double>(assignment.cell_triangles[c].size()) * s.count_scale));
  }
  s.grids[cells] = cell_grids(*tree, counts);
  for (std::uint32_t c = 0; c < cells; ++c) {
    mark_occupancy(s.grids[cells][c], s.mesh, assignment.cell_triangles[c]);
  }
  s.cell_triangles[cells] = std::move(counts);
  s.trees[cells] = *std::move(tree);
  return absl::OkStatus();
}

// One view's hits, independent of the cell count.
struct ViewHits {
  scene::Camera camera;
  std::vector<double> z;
  std::vector<std::optional<scene::RayHit>> hits;
};

scene::Camera orbit_view(const SimScene& s, std::uint32_t view, std::uint32_t size) {
  return scene::orbit_camera(s.sample.root_box, static_cast<int>(view), size, size);
}

absl::StatusOr<ViewHits> view_hits(SimScene& s, const scene::Camera& camera) {
  if (absl::Status st = prepare_cells(s, 1); !st.ok()) return st;
  ViewHits v;
  v.camera = camera;
  absl::StatusOr<scene::RayRouter> router = scene::RayRouter::create(s.trees[1], s.origin, v.camera);
  if (!router.ok()) return router.status();
  v.z = hit_distances(s.bvh, *router, &v.hits);
  return v;
}

// A frame simulated at `cells` workers: its flow and one worker's first-cell routing, timed.
struct Simulated {
  FrameFlow flow;
  double routing_ms = 0.0;
};

// The split of every cell's rays among its holders as the master's planner makes it after a
// few frames of this view (its costs learnt from the model's predictions of those frames).
worker::RaySplit planned_split(const scene::RayRouter& router, const worker::Placement& placement,
                               const ViewHits& v, std::span<const CellGrid> grids,
                               const CostModel& model, double routing_ms) {
  const std::uint32_t cells = placement.cell_count();
  worker::BalancePlanner planner(cells, placement.worker_count());
  std::vector<float> last_depth(v.z.begin(), v.z.end());
  worker::RaySplit split;
  const NetworkModel none{"none", 0.0, 0.0, 1.0};
  for (int frame = 0; frame < 4; ++frame) {
    split = planner.plan(router, placement, worker::Strategy::kRayPassing,
                         frame == 0 ? std::span<const float>() : std::span<const float>(last_depth));
    const FrameFlow flow = route_frame(router, v.z, grids, split, cells);
    const FramePrediction p = predict(flow, model, none, routing_ms, {});
    std::vector<worker::CellWork> work;
    for (const PieceFlow& piece : flow.pieces) {
      work.push_back({piece.cell, piece.rays_in, piece.rays_passed, model.piece_ms(piece)});
    }
    planner.record(work, p.rank_cpu_ms);
  }
  return planner.plan(router, placement, worker::Strategy::kRayPassing, last_depth);
}

absl::StatusOr<Simulated> simulate(SimScene& s, std::uint32_t cells, const ViewHits& v,
                                   const worker::Placement* placement = nullptr,
                                   const CostModel* model = nullptr) {
  if (absl::Status st = prepare_cells(s, cells); !st.ok()) return st;
  absl::StatusOr<scene::RayRouter> router =
      scene::RayRouter::create(s.trees[cells], s.origin, v.camera);
  if (!router.ok()) return router.status();
  Simulated out;
  // Every worker routes every pixel's first cell (worker_rank.cpp render_part): the same code,
  // timed here in CPU ms (its two threads).
  double best = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 5; ++k) {
    const double start = process_cpu_ms();
    const std::vector<std::uint16_t> first = router->first_cells(2);
    best = std::min(best, process_cpu_ms() - start);
    if (first.empty()) break;
  }
  out.routing_ms = best;
  worker::RaySplit split;
  if (placement != nullptr && placement->replica_count() > 0 && model != nullptr) {
    split = planned_split(*router, *placement, v, s.grids[cells], *model, out.routing_ms);
  }
  out.flow = route_frame(*router, v.z, s.grids[cells], split, cells);
  return out;
}

// The master's composite and encode of the simulated frame, measured with its own functions
// (worker::composite, the service's PNG encode), best of 3 in CPU ms; the gather's bytes.
MasterCost master_cost(const SimScene& s, const ViewHits& v, const FrameFlow& flow) {
  std::vector<worker::FinishedPixels> parts(flow.workers);
  const std::uint32_t width = v.camera.width;
  const scene::CameraBasis basis = scene::basis(v.camera);
  for (std::uint32_t w = 0; w < flow.workers; ++w) {
    for (std::uint32_t id : flow.finished[w]) {
      const scene::RayHit& hit = *v.hits[id];
      const glm::dvec3 d = scene::ray_direction(basis, v.camera, id % width, id / width);
      parts[w].pixels.push_back(id);
      parts[w].primid.push_back(s.mesh.id_of(hit.triangle));
      parts[w].z.push_back(static_cast<float>(hit.t));
      parts[w].rgb.push_back(glm::vec3(scene::shade(s.mesh, hit, d)));
      parts[w].t.push_back(static_cast<float>(hit.t));
    }
  }
  MasterCost cost;
  for (const worker::FinishedPixels& p : parts) cost.gather_bytes += worker::encode(p).size();
  // CPU ms (both are one thread's work): a busy machine does not inflate them as a clock would.
  cost.composite_ms = cost.encode_ms = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 3; ++k) {
    scene::Frame frame;
    double start = process_cpu_ms();
    const absl::Status st = worker::composite(worker::Strategy::kRayPassing, parts, width,
                                              v.camera.height, frame);
    cost.composite_ms = std::min(cost.composite_ms, process_cpu_ms() - start);
    if (!st.ok()) spdlog::warn("composite: {}", st.ToString());
    start = process_cpu_ms();
    const absl::StatusOr<std::vector<std::uint8_t>> png = scene::encode_png(scene::to_srgb8(frame));
    cost.encode_ms = std::min(cost.encode_ms, process_cpu_ms() - start);
    if (!png.ok()) spdlog::warn("encode: {}", png.status().ToString());
  }
  return cost;
}

// ---- Calibration and validation -----------------------------------------------------------

struct Calibrated {
  CostModel model;
  std::size_t pieces = 0;
  std::size_t frames = 0;
  double piece_rms_pct = 0.0;  // the fit's error on its own pieces
};

// The measured frame's pieces beside the simulated ones; `residuals` gets each rank's CPU ms
// beyond its measured pieces and the simulated routing.
void pair_pieces(const MeasuredFrame& m, const Simulated& sim,
                 std::vector<CalibrationSample>& samples, std::vector<RankSample>& residuals) {
  std::map<std::pair<std::uint32_t, std::uint32_t>, const PieceFlow*> pieces;
  for (const PieceFlow& p : sim.flow.pieces) pieces[{p.worker, p.cell}] = &p;
  for (std::uint32_t w = 0; w < m.ranks.size(); ++w) {
    double cells_ms = 0.0;
    for (const MeasuredPiece& c : m.ranks[w].cells) {
      cells_ms += c.cpu_ms;
      const auto it = pieces.find({w, c.cell});
      if (it != pieces.end()) samples.push_back({*it->second, c.cpu_ms});
    }
    residuals.push_back({m.ranks[w].cpu_ms - cells_ms - sim.routing_ms,
                         m.ranks.size() > 1 ? static_cast<double>(sim.flow.rounds.size()) : 0.0});
  }
}

// The fit over every calibration scene's even orbit views at every calibration size and worker
// count; the wall/CPU ratio from the first worker count's runs.
absl::StatusOr<Calibrated> calibrate_on(std::span<const std::unique_ptr<SimScene>> scenes,
                                        const ScaleOptions& o) {
  std::vector<CalibrationSample> samples;
  std::vector<RankSample> residuals;
  std::vector<double> wall_ratio;
  std::size_t frames = 0;
  for (const std::unique_ptr<SimScene>& s : scenes) {
    for (std::uint32_t size : o.calibration_sizes) {
      std::map<std::uint32_t, ViewHits> hits;
      for (std::uint32_t workers : o.calibrate_workers) {
        absl::StatusOr<std::vector<MeasuredFrame>> measured =
            measure(s->bsp_file, workers, size, o);
        if (!measured.ok()) return measured.status();
        for (const MeasuredFrame& m : *measured) {
          if (m.view % 2 != 0) continue;  // the odd views are the validation's
          if (!hits.contains(m.view)) {
            absl::StatusOr<ViewHits> v = view_hits(*s, orbit_view(*s, m.view, size));
            if (!v.ok()) return v.status();
            hits[m.view] = *std::move(v);
          }
          absl::StatusOr<Simulated> sim = simulate(*s, workers, hits[m.view]);
          if (!sim.ok()) return sim.status();
          pair_pieces(m, *sim, samples, residuals);
          for (const MeasuredRank& r : m.ranks) {
            if (workers == o.calibrate_workers.front()) wall_ratio.push_back(r.busy_ms / r.cpu_ms);
          }
          ++frames;
        }
      }
    }
  }
  absl::StatusOr<CostModel> model = calibrate(samples, residuals, median(wall_ratio));
  if (!model.ok()) return model.status();
  Calibrated c{*model, samples.size(), frames, 0.0};
  double sq = 0.0;
  for (const CalibrationSample& smp : samples) {
    const double e = (c.model.piece_ms(smp.simulated) - smp.measured_cpu_ms) / smp.measured_cpu_ms;
    sq += e * e;
  }
  c.piece_rms_pct = 100.0 * std::sqrt(sq / static_cast<double>(samples.size()));
  return c;
}

struct ValidationRow {
  std::uint32_t workers = 0;
  std::string size;  // "256x256"
  std::uint32_t views = 0;
  double measured_ms = 0.0, predicted_ms = 0.0;  // median over views of the max rank CPU ms
  double error_pct = 0.0;                        // of the medians
  double worst_view_pct = 0.0;                   // the largest |error| of one view
  double mean_abs_pct = 0.0;
  double measured_rounds = 0.0, predicted_rounds = 0.0;   // medians, as the master counts
  double exchanges = 0.0;  // median, the frame's rounds: the longest route
  double measured_bytes = 0.0, predicted_bytes = 0.0;     // medians, all workers' ray-id bytes
  double rays_in_diff_pct = 0.0;  // the largest per-rank rays_in difference over the views
};

absl::StatusOr<std::vector<ValidationRow>> validate(SimScene& s, const ScaleOptions& o,
                                                    const CostModel& model,
                                                    std::ofstream& per_view) {
  const fs::path measured_scene = s.bsp_file;
  // A cameras file's views, every one validated on (the calibration fits orbit views only).
  std::vector<scene::Camera> cameras;
  if (!o.validate_cameras.empty()) {
    absl::StatusOr<std::vector<scene::NamedCamera>> named = scene::read_cameras(o.validate_cameras);
    if (!named.ok()) return named.status();
    for (const scene::NamedCamera& n : *named) cameras.push_back(n.camera);
  }
  std::vector<ValidationRow> rows;
  std::map<std::uint32_t, ViewHits> hits;
  per_view << "workers,view,measured_max_cpu_ms,predicted_max_cpu_ms,error_pct,measured_rounds,"
              "predicted_rounds,measured_bytes,predicted_bytes\n";
  const NetworkModel none{"none", 0.0, 0.0, 1.0};
  // Every piece measured beside its prediction; "rank" rows: the rank's CPU ms beyond its
  // pieces against the model's overhead and routing.
  std::ofstream per_piece(o.out / "validation_pieces.csv");
  per_piece << "workers,view,worker,cell,measured_cpu_ms,predicted_cpu_ms,rays_in,dda_steps,hits,"
               "band_casts,band_pixels\n";
  for (std::uint32_t workers : o.validate_workers) {
    absl::StatusOr<std::vector<MeasuredFrame>> measured =
        measure(measured_scene, workers, o.validation_size, o, o.validate_cameras);
    if (!measured.ok()) return measured.status();
    if (!cameras.empty() && measured->size() != cameras.size()) {
      return absl::DataLossError(fmt::format("{} frames measured of {}'s {} views",
                                             measured->size(), o.validate_cameras.string(),
                                             cameras.size()));
    }
    // A row per frame size (a cameras file may mix them; the orbit has one).
    const auto size_of = [&](const MeasuredFrame& m) {
      const scene::Camera c =
          cameras.empty() ? orbit_view(s, m.view, o.validation_size) : cameras[m.view];
      return fmt::format("{}x{}", c.width, c.height);
    };
    std::vector<std::string> sizes;
    for (const MeasuredFrame& m : *measured) {
      if (std::find(sizes.begin(), sizes.end(), size_of(m)) == sizes.end()) {
        sizes.push_back(size_of(m));
      }
    }
    for (const std::string& size : sizes) {
      ValidationRow row;
      row.workers = workers;
      row.size = size;
      std::vector<double> mm, pm, mr, pr, er, mb, pb;
      double abs_sum = 0.0;
      for (const MeasuredFrame& m : *measured) {
        if (cameras.empty() && m.view % 2 == 0) continue;  // fitted on
        if (size_of(m) != size) continue;
        if (!hits.contains(m.view)) {
          absl::StatusOr<ViewHits> v = view_hits(
              s, cameras.empty() ? orbit_view(s, m.view, o.validation_size) : cameras[m.view]);
          if (!v.ok()) return v.status();
          hits[m.view] = *std::move(v);
        }
        absl::StatusOr<Simulated> sim = simulate(s, workers, hits[m.view]);
        if (!sim.ok()) return sim.status();
        const FramePrediction p = predict(sim->flow, model, none, sim->routing_ms, {});
        {
          std::vector<CalibrationSample> pieces;
          std::vector<RankSample> residuals;
          pair_pieces(m, *sim, pieces, residuals);
          for (const CalibrationSample& c : pieces) {
            per_piece << fmt::format("{},{},{},{},{:.3f},{:.3f},{},{:.0f},{},{},{}\n", workers,
                                     m.view, c.simulated.worker, c.simulated.cell,
                                     c.measured_cpu_ms, model.piece_ms(c.simulated),
                                     c.simulated.rays_in, c.simulated.dda_steps, c.simulated.hits,
                                     c.simulated.band_casts, c.simulated.band_pixels);
          }
          for (std::size_t w = 0; w < residuals.size(); ++w) {
            per_piece << fmt::format("{},{},{},rank,{:.3f},{:.3f},,,,,\n", workers, m.view, w,
                                     residuals[w].residual_ms + sim->routing_ms,
                                     model.overhead_ms(workers, sim->flow.rounds.size(),
                                                       sim->routing_ms));
          }
        }
        const double err = 100.0 * (p.max_rank_cpu_ms - m.max_cpu_ms()) / m.max_cpu_ms();
        row.worst_view_pct = std::max(row.worst_view_pct, std::abs(err));
        abs_sum += std::abs(err);
        mm.push_back(m.max_cpu_ms());
        pm.push_back(p.max_rank_cpu_ms);
        mr.push_back(m.rounds);
        pr.push_back(static_cast<double>(sim->flow.max_worker_rounds()));
        er.push_back(static_cast<double>(sim->flow.rounds.size()));
        mb.push_back(static_cast<double>(m.bytes_sent()));
        pb.push_back(static_cast<double>(sim->flow.bytes_sent()));
        for (std::uint32_t w = 0; w < m.ranks.size() && w < sim->flow.per_worker.size(); ++w) {
          const double a = static_cast<double>(m.ranks[w].rays_in);
          const double b = static_cast<double>(sim->flow.per_worker[w].rays_in);
          if (a > 0) {
            row.rays_in_diff_pct = std::max(row.rays_in_diff_pct, 100.0 * std::abs(a - b) / a);
          }
        }
        per_view << fmt::format("{},{},{:.3f},{:.3f},{:.2f},{},{},{},{}\n", workers, m.view,
                                m.max_cpu_ms(), p.max_rank_cpu_ms, err, m.rounds,
                                sim->flow.max_worker_rounds(), m.bytes_sent(),
                                sim->flow.bytes_sent());
      }
      row.views = static_cast<std::uint32_t>(mm.size());
      row.measured_ms = median(mm);
      row.predicted_ms = median(pm);
      row.error_pct = 100.0 * (row.predicted_ms - row.measured_ms) / row.measured_ms;
      row.mean_abs_pct = row.views ? abs_sum / row.views : 0.0;
      row.measured_rounds = median(mr);
      row.predicted_rounds = median(pr);
      row.exchanges = median(er);
      row.measured_bytes = median(mb);
      row.predicted_bytes = median(pb);
      rows.push_back(row);
      spdlog::info(
          "validation at {} workers, {}: measured {:.1f} ms, predicted {:.1f} ms ({:+.1f} %)",
          workers, size, row.measured_ms, row.predicted_ms, row.error_pct);
    }
  }
  return rows;
}

// ---- Predictions --------------------------------------------------------------------------

struct PredictionRow {
  std::string scene;
  std::uint64_t triangles = 0;
  std::uint32_t size = 0, workers = 0, views = 0;
  std::string network;
  std::uint32_t replicas = 0;  // copies held over the cluster
  bool replicated = false;     // a row of the replicated placement (--replicas, --worker-memory)
  double max_rank_cpu_ms = 0, mean_rank_cpu_ms = 0, compute_ms = 0, latency_ms = 0, bytes_ms = 0,
         composite_ms = 0, encode_ms = 0, frame_ms = 0, rounds = 0, bytes = 0, routing_ms = 0,
         efficiency = 0;
  std::uint64_t cell_triangles_max = 0;
};

std::vector<NetworkModel> networks(const ScaleOptions& o) {
  std::vector<NetworkModel> out;
  for (const std::string& name : o.networks) {
    if (std::optional<NetworkModel> n = network_preset(name)) out.push_back(*n);
  }
  if (o.latency_us >= 0.0 && o.bandwidth_gbps > 0.0) {
    out.push_back({"custom", o.latency_us, o.message_us, o.bandwidth_gbps});
  }
  return out;
}

worker::Placement placement_for(const SimScene& s, std::uint32_t cells, std::uint32_t size,
                                const ScaleOptions& o) {
  if (o.replicas == 0 && o.worker_memory == 0) return worker::Placement::primaries(cells);
  const std::vector<std::uint64_t>& tris = s.cell_triangles.at(cells);
  std::vector<std::uint64_t> bytes(cells), room(cells);
  const std::vector<scene::Traversal> dda = {scene::Traversal::kDda};
  for (std::uint32_t c = 0; c < cells; ++c) {
    // A closed mesh has about half a vertex a triangle.
    bytes[c] = gpu::estimate_upload_bytes(tris[c], tris[c] / 2 + 3, dda);
  }
  const std::uint64_t largest = *std::max_element(bytes.begin(), bytes.end());
  for (std::uint32_t w = 0; w < cells; ++w) {
    if (o.replicas > 0) {
      room[w] = largest * o.replicas;
    } else {
      const std::uint64_t used = bytes[w] + gpu::frame_bytes(size, size, gpu::Schedule::kSinglePass);
      room[w] = o.worker_memory > used ? o.worker_memory - used : 0;
    }
  }
  return worker::plan_replicas(worker::Placement::primaries(cells), bytes, room);
}

absl::Status predict_scene(SimScene& s, const ScaleOptions& o, const CostModel& model,
                           std::vector<PredictionRow>& rows) {
  const std::vector<NetworkModel> nets = networks(o);
  for (std::uint32_t size : o.sizes) {
    std::vector<ViewHits> views;
    for (std::uint32_t view = 0; view < kOrbitViews; view += std::max(o.view_step, 1u)) {
      absl::StatusOr<ViewHits> v = view_hits(s, orbit_view(s, view, size));
      if (!v.ok()) return v.status();
      views.push_back(*std::move(v));
    }
    std::map<std::pair<std::string, bool>, double> t1;  // per network and placement kind
    for (std::uint32_t workers : o.workers) {
      const Clock::time_point start = Clock::now();
      if (absl::Status st = prepare_cells(s, workers); !st.ok()) return st;
      const worker::Placement primaries = worker::Placement::primaries(workers);
      const worker::Placement replicated = placement_for(s, workers, size, o);
      std::vector<Simulated> plain, balanced;
      for (const ViewHits& v : views) {
        absl::StatusOr<Simulated> sim = simulate(s, workers, v);
        if (!sim.ok()) return sim.status();
        plain.push_back(*std::move(sim));
        if (replicated.replica_count() == 0) continue;
        // The same frame with replicas, its routing the one timed above (the same code): the
        // two rows differ by the placement alone.
        sim = simulate(s, workers, v, &replicated, &model);
        if (!sim.ok()) return sim.status();
        sim->routing_ms = plain.back().routing_ms;
        balanced.push_back(*std::move(sim));
      }
      const MasterCost master = master_cost(s, views.front(), plain.front().flow);
      const auto add_rows = [&](const std::vector<Simulated>& sims,
                                const worker::Placement& placement) {
        for (const NetworkModel& net : nets) {
          PredictionRow row;
          row.scene = s.name;
          row.triangles = s.sample.triangle_count;
          row.size = size;
          row.workers = workers;
          row.views = static_cast<std::uint32_t>(views.size());
          row.network = net.name;
          row.replicas = static_cast<std::uint32_t>(placement.replica_count());
          row.replicated = &placement != &primaries;
          const std::vector<std::uint64_t>& tris = s.cell_triangles[workers];
          row.cell_triangles_max = *std::max_element(tris.begin(), tris.end());
          const double n = static_cast<double>(sims.size());
          for (const Simulated& sim : sims) {
            const FramePrediction p = predict(sim.flow, model, net, sim.routing_ms, master);
            row.max_rank_cpu_ms += p.max_rank_cpu_ms / n;
            row.mean_rank_cpu_ms +=
                std::accumulate(p.rank_cpu_ms.begin(), p.rank_cpu_ms.end(), 0.0) / workers / n;
            row.compute_ms += p.compute_ms / n;
            row.latency_ms += p.latency_ms / n;
            row.bytes_ms += p.bytes_ms / n;
            row.composite_ms += p.composite_ms / n;
            row.encode_ms += p.encode_ms / n;
            row.frame_ms += p.frame_ms / n;
            row.rounds += static_cast<double>(sim.flow.rounds.size()) / n;
            row.bytes += static_cast<double>(sim.flow.bytes_sent()) / n;
            row.routing_ms += sim.routing_ms / n;
          }
          const std::pair<std::string, bool> kind{net.name, &placement != &primaries};
          if (workers == 1) t1[kind] = row.frame_ms;
          row.efficiency = t1.contains(kind) ? t1[kind] / (workers * row.frame_ms) : 0.0;
          rows.push_back(row);
        }
      };
      add_rows(plain, primaries);
      // At one worker the replicated rows are the plain ones (nothing to replicate).
      if (!balanced.empty() || (workers == 1 && (o.replicas > 0 || o.worker_memory > 0))) {
        add_rows(balanced.empty() ? plain : balanced, replicated);
      }
      spdlog::info("{} {}² at {} workers: {:.1f} ms a frame ({}), simulated in {:.1f} s", s.name,
                   size, workers, rows.back().frame_ms, rows.back().network,
                   std::chrono::duration<double>(Clock::now() - start).count());
    }
  }
  return absl::OkStatus();
}

// ---- Output -------------------------------------------------------------------------------

void write_predictions(const fs::path& out, std::vector<PredictionRow> rows,
                       const ScaleOptions& o, const CostModel& model) {
  // A table per scene, size and network (rows are made network by network at each count).
  std::stable_sort(rows.begin(), rows.end(), [](const PredictionRow& a, const PredictionRow& b) {
    return std::tie(a.scene, a.size, a.network, a.replicated) <
           std::tie(b.scene, b.size, b.network, b.replicated);
  });
  std::ofstream csv(out / "predictions.csv");
  csv << "scene,triangles,size,workers,network,replicated,replicas,views,cell_triangles_max,"
         "max_rank_cpu_ms,mean_rank_cpu_ms,routing_ms,compute_ms,latency_ms,bytes_ms,"
         "composite_ms,encode_ms,frame_ms,efficiency,rounds,ray_id_bytes\n";
  for (const PredictionRow& r : rows) {
    csv << fmt::format(
        "{},{},{},{},{},{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.4f},{:.4f},{:.3f},{:.3f},{:.3f},"
        "{:.4f},{:.2f},{:.0f}\n",
        r.scene, r.triangles, r.size, r.workers, r.network, r.replicated ? 1 : 0, r.replicas,
        r.views,
        r.cell_triangles_max, r.max_rank_cpu_ms, r.mean_rank_cpu_ms, r.routing_ms, r.compute_ms,
        r.latency_ms, r.bytes_ms, r.composite_ms, r.encode_ms, r.frame_ms, r.efficiency,
        r.rounds, r.bytes);
  }
  std::ofstream md(out / "predictions.md");
  md << fmt::format("Predicted by `{}`.\n\nModel: {}.\n\n", o.command, describe(model));
  std::string last;
  for (const PredictionRow& r : rows) {
    const std::string key =
        fmt::format("{} {} {} {}", r.scene, r.size, r.network, r.replicated);
    if (key != last) {
      md << fmt::format(
          "\n### {} ({} triangles), {}², {}{}\n\n"
          "| workers | triangles/cell (max) | hottest rank CPU ms | mean rank CPU ms | "
          "routing ms | compute ms | rounds | latency ms | ray-id KiB | bytes ms | composite ms "
          "| encode ms | frame ms | efficiency |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
          r.scene, r.triangles, r.size, r.network,
          r.replicated ? ", replicas (the rays split by the balance planner)" : "");
      last = key;
    }
    md << fmt::format(
        "| {} | {} | {:.2f} | {:.2f} | {:.2f} | {:.2f} | {:.1f} | {:.3f} | {:.1f} | {:.3f} | "
        "{:.2f} | {:.2f} | {:.2f} | {:.2f} |\n",
        r.workers, r.cell_triangles_max, r.max_rank_cpu_ms, r.mean_rank_cpu_ms, r.routing_ms,
        r.compute_ms, r.rounds, r.latency_ms, r.bytes / 1024.0, r.bytes_ms, r.composite_ms,
        r.encode_ms, r.frame_ms, r.efficiency);
  }
}

std::vector<std::string> calibration_names(const ScaleOptions& o) {
  std::vector<std::string> names;
  for (const fs::path& p : o.calibration_scenes) names.push_back(p.filename().string());
  return names;
}

void write_validation(const fs::path& out, const std::vector<ValidationRow>& rows,
                      const Calibrated& cal, const ScaleOptions& o, const std::string& scene) {
  std::ofstream csv(out / "validation.csv");
  csv << "workers,size,views,measured_max_cpu_ms,predicted_max_cpu_ms,error_pct,worst_view_pct,"
         "mean_abs_pct,measured_rounds,predicted_rounds,predicted_exchanges,measured_bytes,"
         "predicted_bytes,rays_in_diff_pct\n";
  std::ofstream md(out / "validation.md");
  const std::string views =
      o.validate_cameras.empty()
          ? fmt::format("at {}²", o.validation_size)
          : fmt::format("on the views of {}", o.validate_cameras.filename().string());
  const std::string validated_on =
      o.validate_cameras.empty() ? "the odd views" : "every one of those views";
  md << fmt::format(
      "`{}`: {} {}, calibrated on {}'s even orbit views at {} worker(s) and {}² ({} "
      "frames, {} pieces, fit RMS {:.1f} % a piece), validated on {}.\n\n"
      "| workers | size | views | measured max rank CPU ms (median) | predicted | error % | "
      "worst view % | mean abs % | rounds measured / predicted (exchanges) | ray-id bytes "
      "measured / predicted | rays_in, worst rank diff % |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|\n",
      o.command, scene, views, fmt::join(calibration_names(o), ", "),
      fmt::join(o.calibrate_workers, ","), fmt::join(o.calibration_sizes, "², "), cal.frames, cal.pieces,
      cal.piece_rms_pct, validated_on);
  for (const ValidationRow& r : rows) {
    csv << fmt::format("{},{},{},{:.3f},{:.3f},{:.2f},{:.2f},{:.2f},{},{},{},{:.0f},{:.0f},"
                       "{:.3f}\n",
                       r.workers, r.size, r.views, r.measured_ms, r.predicted_ms, r.error_pct,
                       r.worst_view_pct, r.mean_abs_pct, r.measured_rounds, r.predicted_rounds,
                       r.exchanges, r.measured_bytes, r.predicted_bytes, r.rays_in_diff_pct);
    md << fmt::format(
        "| {} | {} | {} | {:.2f} | {:.2f} | {:+.1f} | {:.1f} | {:.1f} | {} / {} ({}) | {:.0f} / "
        "{:.0f} | {:.2f} |\n",
        r.workers, r.size, r.views, r.measured_ms, r.predicted_ms, r.error_pct, r.worst_view_pct,
        r.mean_abs_pct, r.measured_rounds, r.predicted_rounds, r.exchanges, r.measured_bytes,
        r.predicted_bytes, r.rays_in_diff_pct);
  }
  md << fmt::format("\nModel: {}.\n", describe(cal.model));
}

// scale_plot.py over the tables in `folder` (Debian's python3 with matplotlib).
absl::Status plot(const fs::path& folder) {
  const std::string command = fmt::format("'{}' '{}' '{}'", SHARDCAST_PYTHON3,
                                          SHARDCAST_SCALE_PLOT_SCRIPT, folder.string());
  spdlog::info("plotting: {}", command);
  return std::system(command.c_str()) == 0
             ? absl::OkStatus()
             : absl::InternalError(fmt::format("scale_plot.py failed: {}", command));
}

}  // namespace

absl::Status run_scale(const ScaleOptions& o) {
  fs::create_directories(o.out);
  fs::create_directories(o.work);
  // The first calibration scene is also the validation's, unless another is named.
  std::vector<std::unique_ptr<SimScene>> calibration;
  for (const fs::path& path : o.calibration_scenes) {
    absl::StatusOr<std::unique_ptr<SimScene>> loaded = load_scene(path.string());
    if (!loaded.ok()) return loaded.status();
    calibration.push_back(*std::move(loaded));
  }
  if (calibration.empty()) return absl::InvalidArgumentError("no calibration scene");
  absl::StatusOr<Calibrated> cal = calibrate_on(calibration, o);
  if (!cal.ok()) return cal.status();
  fmt::print("model ({} pieces of {} frames, fit RMS {:.1f} % a piece): {}\n", cal->pieces,
             cal->frames, cal->piece_rms_pct, describe(cal->model));
  if (o.validate) {
    std::unique_ptr<SimScene> other;
    if (!o.validate_scene.empty()) {
      absl::StatusOr<std::unique_ptr<SimScene>> loaded = load_scene(o.validate_scene);
      if (!loaded.ok()) return loaded.status();
      other = *std::move(loaded);
    }
    std::ofstream per_view(o.out / "validation_views.csv");
    absl::StatusOr<std::vector<ValidationRow>> rows =
        validate(other ? *other : *calibration.front(), o, cal->model, per_view);
    if (!rows.ok()) return rows.status();
    write_validation(o.out, *rows, *cal, o, (other ? *other : *calibration.front()).name);
    fmt::print("{}", [&] {
      std::ifstream in(o.out / "validation.md");
      std::stringstream ss;
      ss << in.rdbuf();
      return ss.str();
    }());
  }
  if (o.scenes.empty()) return absl::OkStatus();
  calibration.clear();
  std::vector<PredictionRow> rows;
  for (const std::string& spec : o.scenes) {
    absl::StatusOr<std::unique_ptr<SimScene>> s = load_scene(spec);
    if (!s.ok()) return s.status();
    if (absl::Status st = predict_scene(**s, o, cal->model, rows); !st.ok()) return st;
    write_predictions(o.out, rows, o, cal->model);  // after every scene: a long run shows progress
  }
  return o.plots ? plot(o.out) : absl::OkStatus();
}

}  // namespace shardcast::bench
