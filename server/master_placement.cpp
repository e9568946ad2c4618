#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>
#include <numeric>

#include "scene/ply.h"
#include "server/master.h"
#include "server/master_detail.h"

namespace shardcast::server {

using namespace master_detail;

namespace {

// Max / mean of per-worker (or per-cell) costs; 1 where they sum to nothing.
double max_over_mean(std::span<const double> values) {
  const double total = std::accumulate(values.begin(), values.end(), 0.0);
  if (values.empty() || !(total > 0.0)) return 1.0;
  return *std::max_element(values.begin(), values.end()) * static_cast<double>(values.size()) /
         total;
}

// The largest cell's weight over the mean, cutting `points` (weighing `weights`) by `tree`.
double predicted_imbalance(const scene::BspTree& tree, std::span<const glm::dvec3> points,
                           std::span<const double> weights) {
  std::vector<double> cost(tree.cell_count(), 0.0);
  for (std::size_t i = 0; i < points.size(); ++i) cost[tree.locate(points[i])] += weights[i];
  return max_over_mean(cost);
}

}  // namespace

std::uint64_t Master::replica_room(std::uint32_t worker) const {
  if (setup_.memory_budget == 0) return std::numeric_limits<std::uint64_t>::max();
  const std::uint64_t used = reports_[worker].gpu_bytes + planned_frame_bytes(options_);
  return setup_.memory_budget > used ? setup_.memory_budget - used : 0;
}

Master::ReplicaBudget Master::replica_budget() const {
  ReplicaBudget budget;
  budget.cell_bytes.assign(setup_.tree.cell_count(), 0);
  const std::uint64_t frame_bytes = planned_frame_bytes(options_);
  for (std::uint32_t w = 0; w < worker_count(); ++w) {
    const worker::WorkerReport& report = reports_[w];
    for (const auto* uploads : {&report.own, &report.replicas}) {
      for (const worker::CellUpload& u : *uploads) {
        if (u.cell < budget.cell_bytes.size()) budget.cell_bytes[u.cell] = u.gpu_bytes;
      }
    }
    budget.room.push_back(replica_room(w));
    budget.capacity.push_back(
        setup_.memory_budget == 0 ? std::numeric_limits<std::uint64_t>::max()
                                  : (setup_.memory_budget > frame_bytes
                                         ? setup_.memory_budget - frame_bytes
                                         : 0));
  }
  return budget;
}

absl::Status Master::hold_replicas() {
  if (worker_count() < 2 || !options_.replicas) return absl::OkStatus();
  const ReplicaBudget budget = replica_budget();
  const worker::Placement planned = worker::plan_replicas(
      worker::Placement::owned(placement_.owners()), budget.cell_bytes, budget.room);
  if (planned.replica_count() == 0) {
    spdlog::info("no replicas: the budget leaves no worker room for another cell");
    return absl::OkStatus();
  }
  return hold(planned);
}

absl::Status Master::hold(const worker::Placement& planned) {
  const std::uint32_t workers = setup_.workers;
  const std::uint32_t cells = planned.cell_count();
  worker::Command command;
  command.kind = worker::CommandKind::kHold;
  command.placement = planned;
  if (absl::Status sent = send_command(command); !sent.ok()) return sent;
  // What each worker lacks of its leaves, in the order it reads them (worker_rank.cpp's hold):
  // the leaves it holds stay loaded.
  std::vector<std::vector<std::uint32_t>> missing(workers);
  for (std::uint32_t w = 0; w < workers; ++w) {
    const worker::WorkerReport& before = reports_[w];
    const auto held_before = [&](std::uint32_t cell) {
      const auto is = [&](const worker::CellUpload& u) { return u.cell == cell; };
      return std::any_of(before.own.begin(), before.own.end(), is) ||
             std::any_of(before.replicas.begin(), before.replicas.end(), is);
    };
    for (std::uint32_t cell : planned.cells_of(w)) {
      if (!held_before(cell)) missing[w].push_back(cell);
    }
  }
  absl::StatusOr<std::vector<worker::WorkerReport>> reports = load_parts(missing);
  if (!reports.ok()) return reports.status();
  // What the workers hold, whatever was planned: a leaf that did not load is left out. Each
  // leaf's primary is the worker that reports it as its own (the planned one, which held it
  // before the move or kept it), else any that holds it.
  worker::Placement held;
  held.holders.assign(cells, {});
  for (std::uint32_t w = 0; w < workers; ++w) {
    worker::WorkerReport& report = (*reports)[w];
    for (const worker::CellUpload& u : report.own) {
      if (u.cell < cells) held.holders[u.cell].insert(held.holders[u.cell].begin(), w);
    }
    for (const worker::CellUpload& u : report.replicas) {
      if (u.cell < cells) held.holders[u.cell].push_back(w);
    }
    spdlog::info("rank {}: holds {} leaves of its own and {} replicas, {} in all", workers_[w],
                 report.own.size(), report.replicas.size(),
                 gpu::format_bytes(report.held_bytes()));
    reports_[w] = std::move(report);
  }
  for (std::uint32_t c = 0; c < cells; ++c) {
    std::vector<std::uint32_t>& h = held.holders[c];
    if (h.empty()) {
      placement_ = std::move(held);
      return absl::FailedPreconditionError(
          fmt::format("leaf {} is held by no worker after the move", c));
    }
    std::sort(h.begin() + 1, h.end());
  }
  placement_ = std::move(held);
  spdlog::info("{} replicas over {} workers", placement_.replica_count(), workers);
  return absl::OkStatus();
}

void Master::start_plane_moves() {
  move_window_ = MoveWindow{};
  // A cut into leaves balances by replicas of single leaves, which follow the cost instead of
  // the planes.
  move_window_.length = leaves_per_cell() == 1 ? options_.plane_move_window : 0;
  plane_moves_.clear();
  start_replica_window();
  replica_moves_.clear();
}

void Master::start_replica_window() {
  replica_window_ = ReplicaWindow{};
  replica_window_.length =
      leaves_per_cell() > 1 && options_.replicas ? options_.plane_move_window : 0;
}

bool Master::count_for_replica_move(std::span<const worker::CellWork> work) {
  if (replica_window_.length == 0 || worker_count() < 2) return false;
  replica_window_.cell_cpu_ms.resize(setup_.tree.cell_count(), 0.0);
  for (const worker::CellWork& w : work) {
    if (w.cell < replica_window_.cell_cpu_ms.size())
      replica_window_.cell_cpu_ms[w.cell] += w.cpu_ms;
  }
  return ++replica_window_.frames >= replica_window_.length;
}

worker::Placement Master::plan_leaf_moves(std::span<const double> loads,
                                          std::size_t& leaves_migrated) const {
  const ReplicaBudget budget = replica_budget();
  const std::uint32_t workers = worker_count();
  const std::vector<std::uint32_t> owners_now = placement_.owners();
  worker::Placement planned = worker::plan_replicas_by_load(
      worker::Placement::owned(owners_now), budget.cell_bytes, budget.room, loads);
  leaves_migrated = 0;
  using LeafMigration = ClusterOptions::LeafMigration;
  if (options_.leaf_migration == LeafMigration::kOff) return planned;
  const std::vector<std::uint32_t> owners =
      worker::plan_owners_by_load(placement_, budget.cell_bytes, budget.capacity, loads);
  if (owners == owners_now) return planned;
  std::vector<std::uint64_t> room = budget.capacity;
  for (std::uint32_t c = 0; c < owners.size(); ++c) {
    room[owners[c]] -= std::min(room[owners[c]], budget.cell_bytes[c]);
  }
  worker::Placement migrated = worker::plan_replicas_by_load(
      worker::Placement::owned(owners), budget.cell_bytes, room, loads);
  // Migration pays a second load (the new primaries' copies first, then the replicas): it is
  // taken where it evens the loads out better than the replicas alone can.
  const double mean = std::accumulate(loads.begin(), loads.end(), 0.0) / workers;
  if (options_.leaf_migration != LeafMigration::kAlways &&
      worker::balanced_max_load(migrated, loads, workers) >
          worker::balanced_max_load(planned, loads, workers) - worker::kLeastReplicaGain * mean) {
    return planned;
  }
  if (worker::migration_steps(placement_, migrated, budget.cell_bytes, budget.capacity).empty()) {
    spdlog::info("no migration before frame {}: the budget leaves no way to the placement it "
                 "plans in {} steps",
                 frames_ + 1, worker::kMostMigrationSteps);
    return planned;
  }
  for (std::uint32_t c = 0; c < owners.size(); ++c) leaves_migrated += owners[c] != owners_now[c];
  return migrated;
}

absl::Status Master::step_migration() {
  if (!migration_target_) return absl::OkStatus();
  const ReplicaBudget budget = replica_budget();
  const worker::Placement next = worker::next_migration_step(placement_, *migration_target_,
                                                             budget.cell_bytes, budget.capacity);
  if (next.holders == placement_.holders) {
    spdlog::warn("the leaves' migration is stuck before frame {}: it ends where it is",
                 frames_ + 1);
    migration_target_.reset();
    return absl::OkStatus();
  }
  absl::Status held = hold(next);
  ++migration_steps_;
  // A step whose loads failed is taken again from where the workers are, a few times.
  if (!held.ok() || placement_.holders == migration_target_->holders ||
      migration_steps_ >= 2 * worker::kMostMigrationSteps) {
    if (held.ok() && placement_.holders != migration_target_->holders) {
      spdlog::warn("the leaves' migration ends after {} steps short of its plan", migration_steps_);
    }
    migration_target_.reset();
  }
  if (held.code() == absl::StatusCode::kFailedPrecondition) {
    // A leaf left without a holder (a load that failed where it should not): every worker
    // loads its cell of the plan again.
    spdlog::warn("the migration's step before frame {} did not hold: {}; the plan's cells again",
                 frames_ + 1, std::string(held.message()));
    return load();
  }
  return held;
}

absl::StatusOr<bool> Master::move_replicas() {
  const std::vector<double> loads = replica_window_.cell_cpu_ms;
  const std::uint32_t frames = replica_window_.frames;
  // The windows keep their length: at a leaf's grain a move pauses the frames for a few
  // replicas' reads, and the camera that made one due goes on moving. (Doubling them after
  // each move, as the plane moves do, measured 1.18-1.32 median counted work on the 0.94M
  // bunny's three paths at 17 MiB a worker, against 1.16-1.31 for windows of 6 throughout.)
  replica_window_.clear();
  return move_leaves(loads, frames, true);
}

absl::StatusOr<bool> Master::place_for_view(const scene::RayRouter& router,
                                            const worker::FrameRequest& request) {
  if (replica_window_.length == 0 || worker_count() < 2) return false;
  return move_leaves(planner_.predicted_loads(router, placement_, request.strategy, last_depth_),
                     1, false);
}

absl::StatusOr<bool> Master::move_leaves(std::span<const double> loads, std::uint32_t frames,
                                         bool measured) {
  const Clock::time_point start = Clock::now();
  const std::uint32_t workers = worker_count();
  const double mean = std::accumulate(loads.begin(), loads.end(), 0.0) / workers;
  if (mean <= 0.0 || frames == 0 || loads.size() != placement_.cell_count()) return false;
  const std::string_view basis = measured ? "the window's loads" : "the view's rays";
  ReplicaMove move;
  move.for_view = !measured;
  const worker::Placement planned = plan_leaf_moves(loads, move.leaves_migrated);
  move.before_frame = frames_ + 1;
  move.predicted_before = worker::balanced_max_load(placement_, loads, workers) / mean;
  move.predicted_after = worker::balanced_max_load(planned, loads, workers) / mean;
  move.replicas = planned.replica_count();
  // The pause: the last move's, or before any, the workers' slowest load.
  double pause_ms = 0.0;
  if (!replica_moves_.empty()) {
    pause_ms = replica_moves_.back().pause_ms;
  } else {
    for (const worker::WorkerReport& r : reports_) pause_ms = std::max(pause_ms, r.load_ms);
  }
  // What it saves a frame, where the loads are in CPU ms (a view's rays are not).
  const double saving_ms = (move.predicted_before - move.predicted_after) * mean / frames;
  const bool forced = move.leaves_migrated > 0 &&
                      options_.leaf_migration == ClusterOptions::LeafMigration::kAlways;
  if (!forced && (move.predicted_after > 0.95 * move.predicted_before ||
                  (measured && options_.plane_move_payback != 0 &&
                   saving_ms * options_.plane_move_payback < pause_ms))) {
    spdlog::info(
        "no replica move before frame {}: {} would go from {:.2f} to {:.2f} (saving {:.2f} ms "
        "a frame against a pause of {:.0f} ms)",
        move.before_frame, basis, move.predicted_before, move.predicted_after, saving_ms,
        pause_ms);
    return false;
  }
  if (move.leaves_migrated > 0) {
    // A step now, the others before the next frames: the leaves' old primaries cast them until
    // the new ones have them.
    migration_target_ = planned;
    migration_steps_ = 0;
    if (absl::Status stepped = step_migration(); !stepped.ok()) return stepped;
  } else if (absl::Status held = hold(planned); !held.ok()) {
    return held;
  }
  move.pause_ms = milliseconds_since(start);
  spdlog::info(
      "replicas moved before frame {} in {:.0f} ms: {} of them, {} leaves migrated, {} "
      "{:.2f} over them against {:.2f} before",
      move.before_frame, move.pause_ms, placement_.replica_count(), move.leaves_migrated, basis,
      worker::balanced_max_load(placement_, loads, workers) / mean, move.predicted_before);
  replica_moves_.push_back(move);
  return true;
}

absl::Status Master::load_cut(scene::BspTree tree) {
  setup_.tree = std::move(tree);
  return load();
}

bool Master::count_for_plane_move(const ClusterFrameStats& stats) {
  const std::uint32_t workers = worker_count();
  // Replicas balance each frame; a move is for where none fits.
  if (move_window_.length == 0 || workers < 2 || placement_.replica_count() != 0) return false;
  for (std::uint32_t w = 0; w < workers; ++w) move_window_.cpu_ms[w] += stats.cells[w].cpu_ms;
  move_window_.imbalance_sum += stats.imbalance_cpu();
  if (++move_window_.frames < move_window_.length) return false;
  // The trigger is the imbalance of the window's sums, not of its frames: a cut can only take
  // what persists over the window; a camera that turns moves the busiest rank from frame to
  // frame, and no cut follows that.
  const double imbalance = max_over_mean(move_window_.cpu_ms);
  // A move that did not take a quarter of the excess off the window after it did not pay for
  // its pause (a camera that turns faster than the windows): the windows double, so such a
  // path pays a few pauses, not one a window.
  if (move_window_.excess_before_move > 0.0) {
    if (imbalance - 1.0 > 0.75 * move_window_.excess_before_move) {
      move_window_.length = std::min(2 * move_window_.length, kLongestPlaneMoveWindow);
      spdlog::info("the last plane move did not pay ({:.2f} after it): windows of {} frames now",
                   imbalance, move_window_.length);
    }
    move_window_.excess_before_move = 0.0;
  }
  const bool due = imbalance > options_.plane_move_above;
  if (!due) reset_plane_move_window();
  return due;
}

void Master::reset_plane_move_window() {
  move_window_.cpu_ms.assign(worker_count(), 0.0);
  move_window_.imbalance_sum = 0.0;
  move_window_.frames = 0;
}

bool Master::move_pays(std::span<const double> window_cpu_ms, std::uint32_t frames,
                       double predicted) const {
  if (options_.plane_move_payback == 0 || frames == 0 || window_cpu_ms.empty()) return true;
  double pause_ms = 0.0;
  if (!plane_moves_.empty()) {
    pause_ms = plane_moves_.back().pause_ms;
  } else {
    for (const worker::WorkerReport& r : reports_) pause_ms = std::max(pause_ms, r.load_ms);
  }
  double total_ms = 0.0;
  for (double ms : window_cpu_ms) total_ms += ms;
  const double mean_ms = total_ms / static_cast<double>(window_cpu_ms.size() * frames);
  // The hottest rank's CPU ms a frame goes from the window's max / mean to the cut's.
  const double imbalance = max_over_mean(window_cpu_ms);
  const double saving_ms = mean_ms * (imbalance - predicted);
  if (saving_ms * options_.plane_move_payback >= pause_ms) return true;
  spdlog::info(
      "no plane move before frame {}: it would save {:.2f} ms a frame (the window's {:.2f} to "
      "{:.2f}) against a pause of about {:.0f} ms, not repaid within {} frames",
      frames_ + 1, saving_ms, imbalance, predicted, pause_ms, options_.plane_move_payback);
  return false;
}

absl::StatusOr<bool> Master::move_planes() {
  const Clock::time_point start = Clock::now();
  const std::uint32_t workers = worker_count();
  PlaneMove move;
  move.before_frame = frames_ + 1;
  move.window_imbalance =
      move_window_.imbalance_sum / std::max<std::uint32_t>(move_window_.frames, 1);
  // Even a perfect cut would not repay the pause: no need to sample the file for one (a pass
  // over the whole file, 7 s at 100M triangles).
  if (!move_pays(move_window_.cpu_ms, move_window_.frames, 1.0)) {
    reset_plane_move_window();
    return false;
  }
  absl::StatusOr<scene::PlySample> sample =
      beating([&] { return scene::sample_ply_points(setup_.scene_path, options_.max_bsp_points); });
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
    weights[i] = move_window_.cpu_ms[cell_of[i]] / static_cast<double>(points_in[cell_of[i]]);
  }
  move.window_sum_imbalance = max_over_mean(move_window_.cpu_ms);
  const std::vector<double> window_cpu_ms = move_window_.cpu_ms;
  const std::uint32_t window_frames = move_window_.frames;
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
  const std::uint64_t fit = gpu::triangles_that_fit(vertices_per_triangle, worker_memory(options_));
  const std::uint64_t cap = fit == std::numeric_limits<std::uint64_t>::max()
                                ? fit
                                : static_cast<std::uint64_t>(0.97 * static_cast<double>(fit) /
                                                             static_cast<double>(sample->stride));
  absl::StatusOr<scene::BspTree> tree = beating([&] {
    return scene::build_weighted_bsp(sample->points, weights, sample->root_box, workers, cap);
  });
  if (!tree.ok()) return tree.status();
  move.predicted = predicted_imbalance(*tree, sample->points, weights);
  move.predicted_unbounded = move.predicted;
  if (cap != std::numeric_limits<std::uint64_t>::max()) {
    absl::StatusOr<scene::BspTree> unbounded = beating([&] {
      return scene::build_weighted_bsp(sample->points, weights, sample->root_box, workers);
    });
    if (unbounded.ok()) {
      move.predicted_unbounded = predicted_imbalance(*unbounded, sample->points, weights);
    }
  }
  // The pause (every worker re-reads its part) is paid only for a cut that halves the excess,
  // and whose saving repays it.
  if (move.predicted - 1.0 > 0.5 * (move.window_sum_imbalance - 1.0)) {
    spdlog::info("no plane move before frame {}: the new cut would reach {:.2f} against {:.2f}",
                 move.before_frame, move.predicted, move.window_sum_imbalance);
    return false;
  }
  if (!move_pays(window_cpu_ms, window_frames, move.predicted)) return false;
  // Every frame is the same for any cut (the re-basing origin is the whole scene's), so the
  // cut changes only who casts what.
  scene::BspTree previous = setup_.tree;
  if (absl::Status loaded = load_cut(*std::move(tree)); !loaded.ok()) {
    // A worker lost during the move leaves the cut before it unloadable too (it has a cell for
    // a worker that is gone): the frame's recovery re-plans over the workers left instead (and
    // its load() starts the move window again for them).
    if (loaded.code() == absl::StatusCode::kUnavailable) {
      spdlog::warn("the plane move before frame {} lost a worker: {}", move.before_frame,
                   std::string(loaded.message()));
      return loaded;
    }
    spdlog::warn("the plane move before frame {} did not load ({}); the cut before it again",
                 move.before_frame, std::string(loaded.message()));
    move_window_.length = 0;
    if (absl::Status again = load_cut(std::move(previous)); !again.ok()) return again;
    return false;
  }
  move.pause_ms = milliseconds_since(start);
  move_window_.excess_before_move = move.window_sum_imbalance - 1.0;
  spdlog::info(
      "planes moved before frame {} in {:.0f} ms: the window's CPU imbalance {:.2f} (its frames' "
      "{:.2f}), the new cut {:.2f} predicted ({:.2f} with no cap on a cell's triangles)",
      move.before_frame, move.pause_ms, move.window_sum_imbalance, move.window_imbalance,
      move.predicted, move.predicted_unbounded);
  plane_moves_.push_back(move);
  return true;
}

}  // namespace shardcast::server
