#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>

#include "scene/ray_routing.h"
#include "server/master.h"
#include "server/master_detail.h"
#include "worker/composite.h"

namespace shardcast::server {

using namespace master_detail;

namespace {

// A frame's allowance per ray before frames of its kernels were measured: the first frame
// builds and JITs them (seconds on llvmpipe, more under ASan).
constexpr double kFirstFrameMsPerPixel = 0.02;
// Past that, a frame may take this many times the slowest measured per ray.
constexpr double kFrameSlack = 4.0;

std::uint32_t kernel_key(const gpu::FrameSettings& settings) {
  return static_cast<std::uint32_t>(settings.traversal) << 8 |
         static_cast<std::uint32_t>(settings.schedule);
}

}  // namespace

absl::StatusOr<ClusterFrameStats> Master::render(const worker::FrameRequest& request,
                                                 scene::Frame& frame) {
  if (!running_) return absl::FailedPreconditionError("the cluster is shut down");
  if (!problem_.empty()) return absl::FailedPreconditionError(problem_);
  const Clock::time_point start = Clock::now();
  if (recovering_) {
    // A loss the last call could not recover from in time (a load that lost another worker).
    if (absl::Status recovered = recover(); !recovered.ok()) return recovered;
  }
  if (!scene_open_) {
    return absl::FailedPreconditionError("no scene is open: the last one failed to load");
  }
  absl::StatusOr<ClusterFrameStats> stats = render_once(request, frame);
  // A worker lost: the frame is cast again on the workers left, after each loss (each takes a
  // worker away, so this ends). The frame given up on workers waiting on each other: cast
  // again, once (the second try may find who hangs: it has not taken the new command in).
  bool recast = false;
  bool given_up_once = false;
  double recovery_ms = 0.0;
  for (;;) {
    const absl::StatusCode code = stats.ok() ? absl::StatusCode::kOk : stats.status().code();
    const bool lost = code == absl::StatusCode::kUnavailable;
    const bool given_up = code == absl::StatusCode::kDeadlineExceeded && !given_up_once;
    if (!lost && !given_up) break;
    spdlog::warn("frame {}: {}", frames_, std::string(stats.status().message()));
    given_up_once = given_up_once || given_up;
    const Clock::time_point recovery_start = Clock::now();
    if (lost) {
      if (absl::Status recovered = recover(); !recovered.ok()) return recovered;
    }
    recovery_ms += milliseconds_since(recovery_start);
    recast = true;
    stats = render_once(request, frame);
  }
  if (!stats.ok() || !recast) return stats;
  stats->recovered = true;
  stats->recovery_ms = recovery_ms;
  stats->frame_ms = milliseconds_since(start);
  return stats;
}

absl::StatusOr<ClusterFrameStats> Master::render_once(const worker::FrameRequest& request,
                                                      scene::Frame& frame) {
  const scene::Camera& camera = request.camera;
  const Clock::time_point start = Clock::now();
  ClusterFrameStats stats;
  const bool path_start = path_start_;
  if (absl::Status cut = prepare_cut(request.balance, stats); !cut.ok()) return cut;
  absl::StatusOr<scene::RayRouter> router =
      scene::RayRouter::create(setup_.tree, setup_.origin, camera);
  if (!router.ok()) return router.status();
  if (path_start && request.balance && !migration_target_) {
    const Clock::time_point view_start = Clock::now();
    absl::StatusOr<bool> placed = place_for_view(*router, request);
    if (!placed.ok()) return placed.status();
    if (*placed) {
      stats.replicas_moved = true;
      stats.replica_move_ms = milliseconds_since(view_start);
      stats.leaves_migrated = replica_moves_.back().leaves_migrated;
    }
  }
  worker::Command command;
  command.kind = worker::CommandKind::kFrame;
  command.frame = ++frames_;
  command.request = request;
  command.split = request.balance
                      ? planner_.plan(*router, placement_, request.strategy, last_depth_)
                      : worker::RaySplit::primaries(placement_);
  stats.balanced = std::any_of(command.split.cells.begin(), command.split.cells.end(),
                               [](const worker::CellSplit& c) { return !c.ends.empty(); });
  stats.plan_ms = milliseconds_since(start) - stats.plane_move_ms - stats.replica_move_ms;
  stats.held_bytes.clear();
  stats.own_leaves.clear();
  for (const worker::WorkerReport& r : reports_) {
    stats.held_bytes.push_back(r.held_bytes());
    std::vector<std::uint32_t>& own = stats.own_leaves.emplace_back();
    for (const worker::CellUpload& u : r.own) own.push_back(u.cell);
  }
  if (absl::Status sent = send_command(command); !sent.ok()) return sent;

  // While the workers cast: how many rays enter the scene, for the count check.
  for (std::uint16_t c : router->first_cells()) stats.rays_started += c != scene::kNoCell;
  const std::uint64_t pixel_count = std::uint64_t{camera.width} * camera.height;
  absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> replies =
      collect(2, frame_deadline(request.settings, pixel_count), fmt::format("frame {}", frames_));
  if (!replies.ok()) return replies.status();
  std::vector<worker::FinishedPixels> finished;
  std::vector<worker::CellWork> work;
  absl::StatusOr<std::string> failures = gather(*replies, stats, finished, work);
  if (!failures.ok()) return failures.status();
  excuse_ranks_that_waited(stats);
  if (!failures->empty()) {
    return absl::InternalError(fmt::format("frame {} failed: {}", frames_, *failures));
  }

  // Every frame teaches the cost model, balanced or not, so that a frame that asks for balance
  // after unbalanced ones has a history.
  std::vector<double> cpu_ms;
  for (const worker::CellReport& r : stats.cells) cpu_ms.push_back(r.cpu_ms);
  planner_.record(work, cpu_ms);
  if (request.balance) replica_window_.move_due = count_for_replica_move(work);
  const Clock::time_point composite_start = Clock::now();
  if (absl::Status composited =
          worker::composite(request.strategy, finished, camera.width, camera.height, frame);
      !composited.ok()) {
    return composited;
  }
  stats.composite_ms = milliseconds_since(composite_start);
  // How far each ray went, for the next frame's split: only a placement with replicas splits.
  if (placement_.replica_count() > 0) last_depth_ = frame.z;
  if (request.strategy == worker::Strategy::kRayPassing && stats.rays_ended != stats.rays_started) {
    return absl::InternalError(fmt::format("frame {}: {} rays entered the scene but {} ended",
                                           frames_, stats.rays_started, stats.rays_ended));
  }
  stats.frame_ms = milliseconds_since(start);
  // The next frame's deadline follows the recent frames of these kernels: a slower frame
  // raises it at once, a faster one lowers it by half the difference.
  double& recent = ms_per_pixel_[kernel_key(request.settings)];
  const double ms_per_pixel = stats.frame_ms / static_cast<double>(pixel_count);
  recent = std::max(ms_per_pixel, 0.5 * (recent + ms_per_pixel));
  if (request.balance) move_window_.move_due = count_for_plane_move(stats);
  return stats;
}

absl::Status Master::prepare_cut(bool balance, ClusterFrameStats& stats) {
  const Clock::time_point start = Clock::now();
  if (move_window_.move_due && balance) {
    absl::StatusOr<bool> moved = move_planes();
    if (!moved.ok()) return moved.status();
    stats.planes_moved = *moved;
    stats.plane_move_ms = milliseconds_since(start);
  } else if (!balance && path_start_ &&
             (setup_.tree.cells != triangle_cut_.cells || placement_.owners() != setup_.owners)) {
    // A path of unbalanced frames is the thesis's: cells balanced by triangle count, each on
    // its worker (no leaf migrated). Only at a path's start: a service's clients that ask
    // balance on and off in turn must not make every frame pay a reload.
    if (absl::Status cut = load_cut(triangle_cut_); !cut.ok()) return cut;
    stats.planes_moved = true;
    stats.plane_move_ms = milliseconds_since(start);
  }
  move_window_.move_due = false;
  if (migration_target_ && balance) {
    const Clock::time_point step_start = Clock::now();
    if (absl::Status stepped = step_migration(); !stepped.ok()) return stepped;
    stats.replicas_moved = true;
    stats.replica_move_ms = milliseconds_since(step_start);
  } else if (replica_window_.move_due && balance) {
    const Clock::time_point replicas_start = Clock::now();
    absl::StatusOr<bool> moved = move_replicas();
    if (!moved.ok()) return moved.status();
    stats.replicas_moved = *moved;
    stats.replica_move_ms = milliseconds_since(replicas_start);
    if (*moved) stats.leaves_migrated = replica_moves_.back().leaves_migrated;
  }
  replica_window_.move_due = false;
  path_start_ = false;
  return absl::OkStatus();
}

absl::StatusOr<std::string> Master::gather(
    const std::vector<std::vector<std::vector<std::byte>>>& replies, ClusterFrameStats& stats,
    std::vector<worker::FinishedPixels>& finished, std::vector<worker::CellWork>& work) const {
  std::string failures;
  for (std::uint32_t w = 0; w < worker_count(); ++w) {
    absl::StatusOr<worker::CellReport> report = worker::decode_cell_report(replies[w][0]);
    if (!report.ok()) return report.status();
    if (const absl::Status status = report->status.status(); !status.ok()) {
      failures += fmt::format("{}rank {} (cell {}): {}", failures.empty() ? "" : "; ", workers_[w],
                              w, std::string(status.message()));
    }
    absl::StatusOr<worker::FinishedPixels> part = worker::decode_finished(replies[w][1]);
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
  return failures;
}

void Master::excuse_ranks_that_waited(const ClusterFrameStats& stats) {
  // A late frame makes every worker late: those that spent most of it waiting for the others'
  // rays were not the cause, and are not reported, unless that leaves none (a rank stopped
  // while it waited itself looks the same as the others).
  std::vector<std::uint32_t> waited;
  bool any_late = false;
  for (std::uint32_t w = 0; w < worker_count(); ++w) {
    const RankHealth& h = health_[static_cast<std::size_t>(workers_[w] - 1)];
    if (h.state != RankState::kLate) continue;
    any_late = true;
    if (stats.cells[w].idle_ms > stats.cells[w].busy_ms) waited.push_back(w);
  }
  if (any_late && waited.size() < static_cast<std::size_t>(std::count_if(
                                      health_.begin(), health_.end(), [](const RankHealth& h) {
                                        return h.state == RankState::kLate;
                                      }))) {
    for (std::uint32_t w : waited) {
      RankHealth& h = health_[static_cast<std::size_t>(workers_[w] - 1)];
      h.state = RankState::kOk;
      h.detail.clear();
    }
    if (!waited.empty()) publish_health();
  }
  for (const RankHealth& h : health_) {
    if (h.state == RankState::kLate) spdlog::warn("rank {} is late: it {}", h.rank, h.detail);
  }
}

Master::StepDeadline Master::frame_deadline(const gpu::FrameSettings& settings,
                                            std::uint64_t pixels) const {
  const auto recent = ms_per_pixel_.find(kernel_key(settings));
  StepDeadline d;
  if (recent != ms_per_pixel_.end()) {
    const double ms_per_pixel = kFrameSlack * recent->second;
    d.seconds = options_.worker_timeout_s + static_cast<double>(pixels) * ms_per_pixel / 1000.0;
    d.basis = fmt::format("{:.1f} s floor + {} rays at {} x the recent {:.2g} ms a ray",
                          options_.worker_timeout_s, pixels, kFrameSlack, recent->second);
  } else {
    d.seconds =
        options_.worker_timeout_s + static_cast<double>(pixels) * kFirstFrameMsPerPixel / 1000.0;
    d.basis = fmt::format(
        "{:.1f} s floor + {} rays at {:.2g} ms a ray, before any frame of "
        "these kernels",
        options_.worker_timeout_s, pixels, kFirstFrameMsPerPixel);
  }
  return d;
}

void Master::forget_balance_history() {
  path_start_ = true;
  planner_.forget();
  last_depth_.clear();
  reset_plane_move_window();
  move_window_.move_due = false;
  start_replica_window();
}

}  // namespace shardcast::server
