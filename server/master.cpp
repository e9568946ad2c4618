#include "server/master.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>
#include <numeric>

#include "gpu/upload_plan.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "scene/timing.h"
#include "worker/collectives.h"
#include "worker/composite.h"

namespace shardcast::server {
namespace {

using worker::kMasterRank;

int world_size() {
  int size = 0;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  return size;
}

// The master takes no part in the workers' communicator, but the split is collective.
void leave_worker_split() {
  MPI_Comm none = MPI_COMM_NULL;
  MPI_Comm_split(MPI_COMM_WORLD, MPI_UNDEFINED, kMasterRank, &none);
}

gpu::WorkerMemory worker_memory(const ClusterOptions& options) {
  gpu::WorkerMemory memory;
  memory.budget = options.worker_memory;
  memory.frame_width = options.frame_width;
  memory.frame_height = options.frame_height;
  memory.multi_pass = std::any_of(options.warm.begin(), options.warm.end(),
                                  [](const gpu::FrameSettings& s) {
                                    return s.schedule == gpu::Schedule::kMultiPass;
                                  });
  memory.traversals = options.traversals;
  memory.grid.density = options.grid_density;
  return memory;
}

// Max / mean of per-worker (or per-cell) costs; 1 where they sum to nothing.
double max_over_mean(std::span<const double> values) {
  const double total = std::accumulate(values.begin(), values.end(), 0.0);
  if (values.empty() || !(total > 0.0)) return 1.0;
  return *std::max_element(values.begin(), values.end()) * static_cast<double>(values.size()) /
         total;
}

std::uint64_t planned_frame_bytes(const ClusterOptions& options) {
  const gpu::WorkerMemory memory = worker_memory(options);
  return gpu::frame_bytes(memory.frame_width, memory.frame_height,
                          memory.multi_pass ? gpu::Schedule::kMultiPass
                                            : gpu::Schedule::kSinglePass);
}

}  // namespace

void Master::dismiss_workers() {
  leave_worker_split();
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(worker::Setup{}));
}

absl::StatusOr<worker::Setup> Master::plan(const ClusterOptions& options, std::uint32_t workers,
                                           std::uint64_t& triangle_count) {
  absl::StatusOr<scene::PlyHeaderInfo> header = scene::read_ply_header(options.scene);
  if (!header.ok()) return header.status();
  const absl::StatusOr<std::uint32_t> needed =
      gpu::workers_needed(header->face_count, header->vertex_count, worker_memory(options));
  if (!needed.ok()) return needed.status();
  if (*needed > workers) {
    return absl::ResourceExhaustedError(fmt::format(
        "{} ({} triangles) needs at least {} workers under a budget of {} per worker; {} were "
        "started",
        options.scene.string(), header->face_count, *needed,
        gpu::format_bytes(options.worker_memory), workers));
  }
  const Clock::time_point bsp_start = Clock::now();
  absl::StatusOr<scene::StreamedBsp> bsp =
      scene::build_bsp_from_ply(options.scene, workers, options.max_bsp_points);
  if (!bsp.ok()) return bsp.status();
  spdlog::info("BSP of {} cells over {} triangles ({} points) in {:.1f} ms", workers,
               bsp->triangle_count, bsp->points_used, milliseconds_since(bsp_start));
  triangle_count = bsp->triangle_count;
  worker::Setup setup;
  setup.cells = workers;
  setup.scene_path = std::filesystem::absolute(options.scene).string();
  setup.tree = std::move(bsp->tree);
  setup.origin = options.rebase ? gpu::rebasing_origin(setup.tree.root_box) : glm::dvec3(0.0);
  setup.grid_density = options.grid_density;
  setup.memory_budget = options.worker_memory;
  setup.traversals = options.traversals;
  setup.warm = options.warm;
  setup.send_parts = options.send_parts;
  return setup;
}

void Master::send_parts(const std::vector<std::vector<std::uint32_t>>& cells) {
  const worker::Setup& setup = setup_;
  // Workers that cannot read the file get their parts from here.
  std::vector<int> can_read(world_size(), 1);
  int own = 1;
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Igather(&own, 1, MPI_INT, can_read.data(), 1, MPI_INT, kMasterRank, MPI_COMM_WORLD,
              &request);
  worker::wait_yielding(request);
  const glm::dvec3 margin(gpu::cell_margin(setup.tree.root_box));
  for (std::uint32_t w = 0; w < cells.size(); ++w) {
    if (can_read[w + 1]) continue;
    for (std::uint32_t cell : cells[w]) {
      const scene::Bounds3d& box = setup.tree.cells[cell];
      absl::StatusOr<scene::Mesh> part = scene::read_ply_in_box(
          setup.scene_path, scene::Bounds3d(box.lo - margin, box.hi + margin));
      // A part that cannot be read here either still goes, empty: the worker then reports.
      const std::vector<std::byte> bytes = worker::encode(part.ok() ? *part : scene::Mesh{});
      spdlog::info("worker {}: sending cell {}'s {} triangles", w + 1, cell,
                   part.ok() ? part->triangle_count() : 0);
      MPI_Isend(bytes.data(), static_cast<int>(bytes.size()), MPI_BYTE,
                static_cast<int>(w + 1), 0, MPI_COMM_WORLD, &request);
      worker::wait_yielding(request);
    }
  }
}

absl::Status Master::load() {
  const worker::Setup& setup = setup_;
  const std::uint32_t workers = setup.cells;
  reports_.clear();
  placement_ = worker::Placement::primaries(workers);
  planner_ = worker::BalancePlanner(workers);
  last_depth_.clear();
  reset_plane_move_window();
  move_due_ = false;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(setup));
  std::vector<std::vector<std::uint32_t>> own(workers);
  for (std::uint32_t w = 0; w < workers; ++w) own[w] = {w};
  send_parts(own);
  const std::vector<std::vector<std::byte>> reports =
      worker::gather_bytes(MPI_COMM_WORLD, kMasterRank, {});
  std::string failures;
  for (std::uint32_t cell = 0; cell < workers; ++cell) {
    absl::StatusOr<worker::WorkerReport> report =
        worker::decode_worker_report(reports[cell + 1]);
    if (!report.ok()) return report.status();
    const absl::Status status = report->status.status();
    if (!status.ok()) {
      failures += fmt::format("{}worker {} (cell {}): {}", failures.empty() ? "" : "; ",
                              cell + 1, cell, std::string(status.message()));
    }
    spdlog::info("worker {}: cell {} with {} triangles, {} on {} (loaded in {:.0f} ms)",
                 cell + 1, cell, report->triangles, gpu::format_bytes(report->gpu_bytes),
                 report->device, report->load_ms);
    reports_.push_back(*std::move(report));
  }
  if (!failures.empty()) {
    return absl::FailedPreconditionError(failures);
  }
  scene_open_ = true;
  return hold_replicas();
}

std::uint64_t Master::replica_room(std::uint32_t worker) const {
  if (setup_.memory_budget == 0) return std::numeric_limits<std::uint64_t>::max();
  const std::uint64_t used = reports_[worker].gpu_bytes + frame_bytes_;
  return setup_.memory_budget > used ? setup_.memory_budget - used : 0;
}

absl::Status Master::hold_replicas() {
  const std::uint32_t workers = setup_.cells;
  if (workers < 2 || !replicas_) return absl::OkStatus();
  std::vector<std::uint64_t> bytes(workers), room(workers);
  for (std::uint32_t w = 0; w < workers; ++w) {
    bytes[w] = reports_[w].gpu_bytes;
    room[w] = replica_room(w);
  }
  const worker::Placement planned = worker::plan_replicas(bytes, room);
  if (planned.replica_count() == 0) {
    spdlog::info("no replicas: the budget leaves no worker room for another cell");
    return absl::OkStatus();
  }
  worker::Command command;
  command.kind = worker::CommandKind::kHold;
  command.placement = planned;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(command));
  std::vector<std::vector<std::uint32_t>> replicas(workers);
  for (std::uint32_t w = 0; w < workers; ++w) replicas[w] = planned.replicas_of(w);
  send_parts(replicas);
  const std::vector<std::vector<std::byte>> reports =
      worker::gather_bytes(MPI_COMM_WORLD, kMasterRank, {});
  // What the workers hold, whatever was planned: a replica that did not load is left out.
  worker::Placement held = worker::Placement::primaries(workers);
  for (std::uint32_t w = 0; w < workers; ++w) {
    absl::StatusOr<worker::WorkerReport> report = worker::decode_worker_report(reports[w + 1]);
    if (!report.ok()) return report.status();
    for (const worker::ReplicaReport& r : report->replicas) {
      if (r.cell < workers && r.cell != w) held.holders[r.cell].push_back(w);
    }
    spdlog::info("worker {}: holds {} replicas, {} in all", w + 1, report->replicas.size(),
                 gpu::format_bytes(report->held_bytes()));
    reports_[w] = *std::move(report);
  }
  for (auto& h : held.holders) std::sort(h.begin() + 1, h.end());
  placement_ = std::move(held);
  spdlog::info("{} replicas over {} workers", placement_.replica_count(), workers);
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<Master>> Master::start(const ClusterOptions& options) {
  const auto workers = static_cast<std::uint32_t>(world_size() - 1);
  if (workers == 0) {
    leave_worker_split();
    return absl::FailedPreconditionError("the MPI job has no worker ranks");
  }
  std::unique_ptr<Master> master(new Master());
  absl::StatusOr<worker::Setup> setup = plan(options, workers, master->triangle_count_);
  if (!setup.ok()) {
    dismiss_workers();
    return setup.status();
  }
  master->setup_ = *std::move(setup);
  master->triangle_cut_ = master->setup_.tree;
  master->frame_bytes_ = planned_frame_bytes(options);
  master->replicas_ = options.replicas;
  master->keep_plane_move_options(options);
  leave_worker_split();
  master->running_ = true;
  if (absl::Status loaded = master->load(); !loaded.ok()) {
    return absl::FailedPreconditionError(
        fmt::format("the cluster did not start: {}", std::string(loaded.message())));
  }
  return master;
}

absl::Status Master::open(const ClusterOptions& options) {
  if (!running_) return absl::FailedPreconditionError("the cluster is shut down");
  std::uint64_t triangles = 0;
  absl::StatusOr<worker::Setup> setup = plan(options, worker_count(), triangles);
  if (!setup.ok()) return setup.status();
  worker::Command command;
  command.kind = worker::CommandKind::kOpen;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(command));
  scene_open_ = false;
  triangle_count_ = triangles;
  setup_ = *std::move(setup);
  triangle_cut_ = setup_.tree;
  frame_bytes_ = planned_frame_bytes(options);
  replicas_ = options.replicas;
  keep_plane_move_options(options);
  if (absl::Status loaded = load(); !loaded.ok()) {
    return absl::FailedPreconditionError(fmt::format("{} did not load: {}", options.scene.string(),
                                                     std::string(loaded.message())));
  }
  return absl::OkStatus();
}

void Master::keep_plane_move_options(const ClusterOptions& options) {
  memory_ = worker_memory(options);
  max_bsp_points_ = options.max_bsp_points;
  plane_move_window_ = options.plane_move_window;
  excess_before_move_ = 0.0;
  plane_move_above_ = options.plane_move_above;
  plane_moves_.clear();
}

Master::~Master() { shutdown(); }

void Master::shutdown() {
  if (!running_) return;
  running_ = false;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(worker::Command{}));
}

absl::StatusOr<ClusterFrameStats> Master::render(const scene::Camera& camera,
                                                 const gpu::FrameSettings& settings,
                                                 worker::Strategy strategy,
                                                 scene::Frame& frame, bool overlap,
                                                 bool balance) {
  if (absl::Status valid = scene::validate(camera); !valid.ok()) return valid;
  if (!running_) return absl::FailedPreconditionError("the cluster is shut down");
  if (!scene_open_) {
    return absl::FailedPreconditionError("no scene is open: the last one failed to load");
  }
  const Clock::time_point start = Clock::now();
  ClusterFrameStats stats;
  if (move_due_ && balance) {
    absl::StatusOr<bool> moved = move_planes();
    if (!moved.ok()) return moved.status();
    stats.planes_moved = *moved;
    stats.plane_move_ms = milliseconds_since(start);
  } else if (!balance && setup_.tree.cells != triangle_cut_.cells && path_start_) {
    // A path of unbalanced frames is the thesis's: cells balanced by triangle count. Only at a
    // path's start: a service's clients that ask balance on and off in turn must not make every
    // frame pay a reload.
    if (absl::Status cut = load_cut(triangle_cut_); !cut.ok()) return cut;
    stats.planes_moved = true;
    stats.plane_move_ms = milliseconds_since(start);
  }
  move_due_ = false;
  path_start_ = false;
  absl::StatusOr<scene::RayRouter> router =
      scene::RayRouter::create(setup_.tree, setup_.origin, camera);
  if (!router.ok()) return router.status();
  worker::Command command;
  command.kind = worker::CommandKind::kFrame;
  command.frame = ++frames_;
  command.camera = camera;
  command.settings = settings;
  command.strategy = strategy;
  command.overlap = overlap;
  if (balance) command.split = planner_.plan(*router, placement_, strategy, last_depth_);
  stats.balanced = std::any_of(command.split.cells.begin(), command.split.cells.end(),
                               [](const worker::CellSplit& c) { return !c.ends.empty(); });
  stats.plan_ms = milliseconds_since(start) - stats.plane_move_ms;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(command));

  // While the workers cast: how many rays enter the scene, for the count check.
  for (std::uint16_t c : router->first_cells()) stats.rays_started += c != scene::kNoCell;
  const std::vector<std::vector<std::byte>> reports =
      worker::gather_bytes(MPI_COMM_WORLD, kMasterRank, {});
  const std::vector<std::vector<std::byte>> pixels =
      worker::gather_bytes(MPI_COMM_WORLD, kMasterRank, {});

  std::string failures;
  std::vector<worker::FinishedPixels> finished;
  std::vector<worker::CellWork> work;
  for (std::uint32_t w = 0; w < worker_count(); ++w) {
    absl::StatusOr<worker::CellReport> report = worker::decode_cell_report(reports[w + 1]);
    if (!report.ok()) return report.status();
    if (const absl::Status status = report->status.status(); !status.ok()) {
      failures += fmt::format("{}worker {} (cell {}): {}", failures.empty() ? "" : "; ", w + 1,
                              w, std::string(status.message()));
    }
    absl::StatusOr<worker::FinishedPixels> part = worker::decode_finished(pixels[w + 1]);
    if (!part.ok()) return part.status();
    finished.push_back(*std::move(part));
    stats.rays_ended += report->frame.rays_hit + report->frame.rays_left;
    stats.rounds = std::max(stats.rounds, report->frame.rounds);
    stats.max_busy_ms = std::max(stats.max_busy_ms, report->busy_ms);
    stats.mean_busy_ms += report->busy_ms / worker_count();
    stats.max_cpu_ms = std::max(stats.max_cpu_ms, report->cpu_ms);
    stats.mean_cpu_ms += report->cpu_ms / worker_count();
    work.insert(work.end(), report->work.begin(), report->work.end());
    stats.cells.push_back(*std::move(report));
  }
  if (!failures.empty()) {
    return absl::InternalError(fmt::format("frame {} failed: {}", frames_, failures));
  }
  // Every frame teaches the cost model, balanced or not, so that a frame that asks for balance
  // after unbalanced ones has a history.
  std::vector<double> cpu_ms;
  for (const worker::CellReport& r : stats.cells) cpu_ms.push_back(r.cpu_ms);
  planner_.record(work, cpu_ms);
  const Clock::time_point composite_start = Clock::now();
  if (absl::Status composited =
          worker::composite(strategy, finished, camera.width, camera.height, frame);
      !composited.ok()) {
    return composited;
  }
  stats.composite_ms = milliseconds_since(composite_start);
  // How far each ray went, for the next frame's split: only a placement with replicas splits.
  if (placement_.replica_count() > 0) last_depth_ = frame.z;
  if (strategy == worker::Strategy::kRayPassing && stats.rays_ended != stats.rays_started) {
    return absl::InternalError(fmt::format(
        "frame {}: {} rays entered the scene but {} ended", frames_, stats.rays_started,
        stats.rays_ended));
  }
  stats.frame_ms = milliseconds_since(start);
  if (balance) move_due_ = count_for_plane_move(stats);
  return stats;
}

void Master::forget_balance_history() {
  path_start_ = true;
  planner_.forget();
  last_depth_.clear();
  reset_plane_move_window();
  move_due_ = false;
}

absl::Status Master::load_cut(scene::BspTree tree) {
  setup_.tree = std::move(tree);
  worker::Command command;
  command.kind = worker::CommandKind::kOpen;
  worker::broadcast_bytes(MPI_COMM_WORLD, kMasterRank, worker::encode(command));
  return load();
}

bool Master::count_for_plane_move(const ClusterFrameStats& stats) {
  const std::uint32_t workers = worker_count();
  // Replicas balance each frame; a move is for where none fits.
  if (plane_move_window_ == 0 || workers < 2 || placement_.replica_count() != 0) return false;
  for (std::uint32_t w = 0; w < workers; ++w) window_cpu_ms_[w] += stats.cells[w].cpu_ms;
  window_imbalance_ += stats.imbalance_cpu();
  if (++window_frames_ < plane_move_window_) return false;
  // The trigger is the imbalance of the window's sums, not of its frames: a cut can only take
  // what persists over the window; a camera that turns moves the busiest rank from frame to
  // frame, and no cut follows that.
  const double imbalance = max_over_mean(window_cpu_ms_);
  // A move that did not take a quarter of the excess off the window after it did not pay for
  // its pause (a camera that turns faster than the windows): the windows double, so such a
  // path pays a few pauses, not one a window.
  if (excess_before_move_ > 0.0) {
    if (imbalance - 1.0 > 0.75 * excess_before_move_) {
      plane_move_window_ = std::min(2 * plane_move_window_, kLongestPlaneMoveWindow);
      spdlog::info("the last plane move did not pay ({:.2f} after it): windows of {} frames now",
                   imbalance, plane_move_window_);
    }
    excess_before_move_ = 0.0;
  }
  const bool due = imbalance > plane_move_above_;
  if (!due) reset_plane_move_window();
  return due;
}

void Master::reset_plane_move_window() {
  window_cpu_ms_.assign(worker_count(), 0.0);
  window_imbalance_ = 0.0;
  window_frames_ = 0;
}

namespace {

// The largest cell's weight over the mean, cutting `points` (weighing `weights`) by `tree`.
double predicted_imbalance(const scene::BspTree& tree, std::span<const glm::dvec3> points,
                           std::span<const double> weights) {
  std::vector<double> cost(tree.cell_count(), 0.0);
  for (std::size_t i = 0; i < points.size(); ++i) cost[tree.locate(points[i])] += weights[i];
  return max_over_mean(cost);
}

}  // namespace

absl::StatusOr<bool> Master::move_planes() {
  const Clock::time_point start = Clock::now();
  const std::uint32_t workers = worker_count();
  PlaneMove move;
  move.before_frame = frames_ + 1;
  move.window_imbalance = window_imbalance_ / std::max<std::uint32_t>(window_frames_, 1);
  absl::StatusOr<scene::PlySample> sample =
      scene::sample_ply_points(setup_.scene_path, max_bsp_points_);
  if (!sample.ok()) return sample.status();
  // Each point weighs its cell's CPU time over the cell's points: the window's cost, spread
  // evenly over the cell's triangles. Spreading three quarters of it by where the rays hit
  // instead (the frames' primids, by sample point) measured no better on the bunny at 1.25
  // cells a worker (median 1.36-1.41 against 1.37-1.40; off 1.35-1.39): on a turning camera
  // the next window's cost is elsewhere whatever the model.
  const scene::BspTree& old_tree = setup_.tree;
  std::vector<std::uint32_t> cell_of(sample->points.size());
  std::vector<std::uint64_t> points_in(workers, 0);
  for (std::size_t i = 0; i < sample->points.size(); ++i) {
    cell_of[i] = old_tree.locate(sample->points[i]);
    ++points_in[cell_of[i]];
  }
  std::vector<double> weights(sample->points.size());
  for (std::size_t i = 0; i < weights.size(); ++i) {
    weights[i] = window_cpu_ms_[cell_of[i]] / static_cast<double>(points_in[cell_of[i]]);
  }
  move.window_sum_imbalance = max_over_mean(window_cpu_ms_);
  reset_plane_move_window();
  // The cap: what the budget holds, in sample points, less 3 % for the triangles that cross a
  // plane (held by both sides) and the sample's error; the estimate itself takes 2 grid
  // references a triangle where 1.8 are measured (gpu/upload_plan.h).
  absl::StatusOr<scene::PlyHeaderInfo> header = scene::read_ply_header(setup_.scene_path);
  if (!header.ok()) return header.status();
  const double vertices_per_triangle =
      header->face_count > 0
          ? static_cast<double>(header->vertex_count) / static_cast<double>(header->face_count)
          : 1.0;
  const std::uint64_t fit = gpu::triangles_that_fit(vertices_per_triangle, memory_);
  const std::uint64_t cap = fit == std::numeric_limits<std::uint64_t>::max()
                                ? fit
                                : static_cast<std::uint64_t>(0.97 * static_cast<double>(fit) /
                                                             static_cast<double>(sample->stride));
  absl::StatusOr<scene::BspTree> tree =
      scene::build_weighted_bsp(sample->points, weights, sample->root_box, workers, cap);
  if (!tree.ok()) return tree.status();
  move.predicted = predicted_imbalance(*tree, sample->points, weights);
  move.predicted_unbounded = move.predicted;
  if (cap != std::numeric_limits<std::uint64_t>::max()) {
    absl::StatusOr<scene::BspTree> unbounded =
        scene::build_weighted_bsp(sample->points, weights, sample->root_box, workers);
    if (unbounded.ok()) {
      move.predicted_unbounded = predicted_imbalance(*unbounded, sample->points, weights);
    }
  }
  // The pause (every worker re-reads its part) is paid only for a cut that halves the excess.
  if (move.predicted - 1.0 > 0.5 * (move.window_sum_imbalance - 1.0)) {
    spdlog::info("no plane move before frame {}: the new cut would reach {:.2f} against {:.2f}",
                 move.before_frame, move.predicted, move.window_sum_imbalance);
    return false;
  }
  // Every frame is the same for any cut (the re-basing origin is the whole scene's), so the
  // cut changes only who casts what.
  scene::BspTree previous = setup_.tree;
  if (absl::Status loaded = load_cut(*std::move(tree)); !loaded.ok()) {
    spdlog::warn("the plane move before frame {} did not load ({}); the cut before it again",
                 move.before_frame, std::string(loaded.message()));
    plane_move_window_ = 0;
    if (absl::Status again = load_cut(std::move(previous)); !again.ok()) return again;
    return false;
  }
  move.pause_ms = milliseconds_since(start);
  excess_before_move_ = move.window_sum_imbalance - 1.0;
  spdlog::info(
      "planes moved before frame {} in {:.0f} ms: the window's CPU imbalance {:.2f} (its frames' "
      "{:.2f}), the new cut {:.2f} predicted ({:.2f} with no cap on a cell's triangles)",
      move.before_frame, move.pause_ms, move.window_sum_imbalance, move.window_imbalance,
      move.predicted, move.predicted_unbounded);
  plane_moves_.push_back(move);
  return true;
}

}  // namespace shardcast::server
