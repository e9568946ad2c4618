#include "server/master.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>

#include "scene/ply.h"
#include "server/master_detail.h"
#include "worker/transport.h"

namespace shardcast::server {

using namespace master_detail;

namespace {

int world_size() {
  int size = 0;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  return size;
}

// Every worker rank of the job: 1..N.
std::vector<int> all_worker_ranks() {
  std::vector<int> ranks;
  for (int r = 1; r < world_size(); ++r) ranks.push_back(r);
  return ranks;
}

// A load may take this many times the cost fitted to the last one (a node's load, the page
// cache, a shared file system vary between loads).
constexpr double kLoadSlack = 3.0;

worker::LivenessMonitor::Limits liveness_limits(const ClusterOptions& options) {
  worker::LivenessMonitor::Limits limits;
  limits.silence = std::chrono::duration<double>(options.worker_timeout_s);
  limits.hang = std::chrono::duration<double>(options.worker_hang_s);
  // Several pings within the silence limit, so that one late wake-up of a thread is not a loss.
  limits.ping_every = std::chrono::duration<double>(std::min(0.25, options.worker_timeout_s / 8));
  return limits;
}

}  // namespace

void Master::dismiss_workers() {
  const std::vector<int> ranks = all_worker_ranks();
  worker::Outbox outbox;
  const std::vector<std::byte> bytes = worker::encode(worker::Command{});
  for (int rank : ranks) outbox.send(rank, worker::Tag::kCommand, bytes);
  outbox.wait(Clock::now() + std::chrono::seconds(2));
}

absl::StatusOr<worker::Setup> Master::plan(const ClusterOptions& options, std::uint32_t workers,
                                           std::uint64_t& triangle_count, double& bsp_ms) {
  absl::StatusOr<scene::PlyHeaderInfo> header = scene::read_ply_header(options.scene);
  if (!header.ok()) return header.status();
  const absl::StatusOr<std::uint32_t> needed =
      gpu::workers_needed(header->face_count, header->vertex_count, worker_memory(options));
  if (!needed.ok()) return needed.status();
  if (*needed > workers) {
    return absl::ResourceExhaustedError(fmt::format(
        "{} ({} triangles) needs at least {} workers under a budget of {} per worker; the "
        "cluster has {}",
        options.scene.string(), header->face_count, *needed,
        gpu::format_bytes(options.worker_memory), workers));
  }
  const std::uint32_t leaves = options.leaves != 0
                                   ? options.leaves
                                   : gpu::leaves_per_cell(header->face_count, header->vertex_count,
                                                          workers, worker_memory(options));
  const Clock::time_point bsp_start = Clock::now();
  absl::StatusOr<scene::StreamedBsp> bsp =
      scene::build_bsp_from_ply(options.scene, workers, options.max_bsp_points, leaves);
  if (!bsp.ok()) return bsp.status();
  bsp_ms = milliseconds_since(bsp_start);
  spdlog::info("BSP of {} cells, {} leaves a cell, over {} triangles ({} points) in {:.1f} ms",
               workers, leaves, bsp->triangle_count, bsp->points_used, bsp_ms);
  triangle_count = bsp->triangle_count;
  worker::Setup setup;
  setup.workers = workers;
  setup.owners = worker::Placement::primaries(workers * leaves, leaves).owners();
  setup.scene_path = std::filesystem::absolute(options.scene).string();
  setup.face_index = std::move(bsp->face_index);
  setup.tree = std::move(bsp->tree);
  setup.origin = options.rebase ? gpu::rebasing_origin(setup.tree.root_box) : glm::dvec3(0.0);
  setup.grid_density = options.grid_density;
  setup.memory_budget = options.worker_memory;
  setup.traversals = options.traversals;
  setup.warm = options.warm;
  setup.send_parts = options.send_parts;
  return setup;
}

Master::StepDeadline Master::load_deadline() const {
  // Cells are cut by triangle count, so a worker's part is about the mean.
  const double triangles = static_cast<double>(triangle_count_) /
                           static_cast<double>(std::max<std::size_t>(workers_.size(), 1));
  const LoadCost& c = load_cost_;
  const double read_s = triangles * c.read_ms_per_triangle / 1000.0;
  const double build_s = triangles * c.build_ms_per_triangle / 1000.0;
  StepDeadline d;
  if (c.measured) {
    const double fixed_s = c.fixed_ms / 1000.0;
    d.seconds = options_.worker_timeout_s + kLoadSlack * (read_s + build_s + fixed_s);
    d.basis = fmt::format(
        "{:.1f} s floor + {} x the last load's cost for {:.0f} triangles: read {:.2f} s "
        "({:.2g} ms a triangle), build and upload {:.2f} s ({:.2g} ms a triangle), context and "
        "kernels {:.2f} s",
        options_.worker_timeout_s, kLoadSlack, triangles, read_s, c.read_ms_per_triangle, build_s,
        c.build_ms_per_triangle, fixed_s);
  } else {
    // Before any load: three floors for the context and the kernels' compile.
    const double fixed_s = 3.0 * options_.worker_timeout_s;
    d.seconds = options_.worker_timeout_s + read_s + build_s + fixed_s;
    d.basis = fmt::format(
        "{:.1f} s floor + priors for {:.0f} triangles before any load: read {:.2f} s, build and "
        "upload {:.2f} s, context and kernels {:.1f} s",
        options_.worker_timeout_s, triangles, read_s, build_s, fixed_s);
  }
  return d;
}

void Master::fit_load_cost(std::span<const worker::WorkerReport> reports) {
  LoadCost cost;
  cost.read_ms_per_triangle = 0.0;
  cost.build_ms_per_triangle = 0.0;
  for (const worker::WorkerReport& r : reports) {
    if (r.triangles == 0 || r.load_ms <= 0.0) continue;
    const double triangles = static_cast<double>(r.triangles);
    const double build_ms = r.build_ms + r.upload_ms;
    cost.read_ms_per_triangle = std::max(cost.read_ms_per_triangle, r.read_ms / triangles);
    cost.build_ms_per_triangle = std::max(cost.build_ms_per_triangle, build_ms / triangles);
    cost.fixed_ms = std::max(cost.fixed_ms, r.load_ms - r.read_ms - build_ms);
    cost.measured = true;
  }
  if (!cost.measured) return;
  load_cost_ = cost;
  spdlog::info(
      "load cost (the slowest worker's): read {:.2g} ms a triangle, build and upload "
      "{:.2g} ms a triangle, context and kernels {:.0f} ms",
      cost.read_ms_per_triangle, cost.build_ms_per_triangle, cost.fixed_ms);
}

absl::StatusOr<std::vector<worker::WorkerReport>> Master::load_parts(
    const std::vector<std::vector<std::uint32_t>>& cells) {
  const StepDeadline deadline = load_deadline();
  absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> can_read =
      collect(1, deadline, "saying whether it reads the file");
  if (!can_read.ok()) return can_read.status();
  const glm::dvec3 margin(gpu::cell_margin(setup_.tree.root_box));
  worker::Outbox parts;
  for (std::uint32_t w = 0; w < cells.size(); ++w) {
    const std::vector<std::byte>& flag = (*can_read)[w][0];
    if (flag.size() == 1 && flag[0] == std::byte{1}) continue;
    for (std::uint32_t cell : cells[w]) {
      const scene::Bounds3d& box = setup_.tree.cells[cell];
      absl::StatusOr<scene::Mesh> part = beating([&] {
        return scene::read_ply_in_box(setup_.scene_path,
                                      scene::Bounds3d(box.lo - margin, box.hi + margin),
                                      &setup_.face_index);
      });
      // A part that cannot be read here either still goes, empty: the worker then reports.
      spdlog::info("rank {}: sending cell {}'s {} triangles", workers_[w], cell,
                   part.ok() ? part->triangle_count() : 0);
      parts.send(workers_[w], worker::Tag::kPart,
                 worker::encode(part.ok() ? *part : scene::Mesh{}));
    }
  }
  const std::vector<int> unsent = parts.wait(
      after(Clock::now(), deadline.seconds), [this] { heartbeat(); }, &liveness_);
  if (!unsent.empty()) return drop_unsent(unsent, "receiving its parts");
  absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> replies =
      collect(1, deadline, "loading its cells");
  if (!replies.ok()) return replies.status();
  std::vector<worker::WorkerReport> reports;
  for (std::uint32_t w = 0; w < cells.size(); ++w) {
    absl::StatusOr<worker::WorkerReport> report = worker::decode_worker_report((*replies)[w][0]);
    if (!report.ok()) return report.status();
    reports.push_back(*std::move(report));
  }
  return reports;
}

absl::Status Master::load() {
  const std::uint32_t workers = static_cast<std::uint32_t>(workers_.size());
  setup_.ranks.assign(workers_.begin(), workers_.end());
  setup_.master_silence_s = std::max(10.0, 5.0 * options_.worker_timeout_s);
  reports_.clear();
  scene_open_ = false;
  placement_ = worker::Placement::owned(setup_.owners);
  migration_target_.reset();
  planner_ = worker::BalancePlanner(placement_.cell_count(), workers);
  last_depth_.clear();
  reset_plane_move_window();
  move_window_.move_due = false;
  // The replica moves' window is of these leaves' costs (a recovery cuts others).
  replica_window_.clear();
  worker::Command open;
  open.kind = worker::CommandKind::kOpen;
  if (absl::Status sent = send_command(open, worker::encode(setup_)); !sent.ok()) return sent;
  std::vector<std::vector<std::uint32_t>> own(workers);
  for (std::uint32_t w = 0; w < workers; ++w) own[w] = placement_.own_cells(w);
  absl::StatusOr<std::vector<worker::WorkerReport>> reports = load_parts(own);
  if (!reports.ok()) return reports.status();
  fit_load_cost(*reports);
  std::string failures;
  for (std::uint32_t w = 0; w < workers; ++w) {
    worker::WorkerReport& report = (*reports)[w];
    const absl::Status status = report.status.status();
    if (!status.ok()) {
      failures += fmt::format("{}rank {} (cell {}): {}", failures.empty() ? "" : "; ", workers_[w],
                              w, std::string(status.message()));
    }
    spdlog::info("rank {}: cell {} ({} leaves) with {} triangles, {} on {} (loaded in {:.0f} ms)",
                 workers_[w], w, own[w].size(), report.triangles,
                 gpu::format_bytes(report.gpu_bytes), report.device, report.load_ms);
    reports_.push_back(std::move(report));
  }
  if (!failures.empty()) {
    return absl::FailedPreconditionError(failures);
  }
  scene_open_ = true;
  return hold_replicas();
}

absl::StatusOr<std::unique_ptr<Master>> Master::start(const ClusterOptions& options) {
  const auto workers = static_cast<std::uint32_t>(world_size() - 1);
  if (workers == 0) return absl::FailedPreconditionError("the MPI job has no worker ranks");
  std::unique_ptr<Master> master(new Master());
  master->options_ = options;
  master->liveness_.set_limits(liveness_limits(options));
  master->workers_ = all_worker_ranks();
  for (int rank : master->workers_) {
    master->health_.push_back({static_cast<std::uint32_t>(rank), RankState::kOk, -1, {}});
  }
  absl::StatusOr<worker::Setup> setup = master->beating(
      [&] { return plan(options, workers, master->triangle_count_, master->bsp_ms_); });
  if (!setup.ok()) {
    dismiss_workers();
    return setup.status();
  }
  master->setup_ = *std::move(setup);
  master->triangle_cut_ = master->setup_.tree;
  master->start_plane_moves();
  master->running_ = true;
  absl::Status loaded = master->load();
  if (loaded.code() == absl::StatusCode::kUnavailable) loaded = master->recover();
  if (!loaded.ok()) {
    return absl::FailedPreconditionError(
        fmt::format("the cluster did not start: {}", std::string(loaded.message())));
  }
  return master;
}

absl::Status Master::open(const ClusterOptions& options) {
  if (!running_) return absl::FailedPreconditionError("the cluster is shut down");
  std::uint64_t triangles = 0;
  absl::StatusOr<worker::Setup> setup = beating([&] {
    return plan(options, static_cast<std::uint32_t>(workers_.size()), triangles, bsp_ms_);
  });
  if (!setup.ok() && lost_ > 0 && setup.status().code() == absl::StatusCode::kResourceExhausted) {
    // Not the request's fault: the cluster has lost the workers it would need.
    return absl::FailedPreconditionError(fmt::format("after losing {} worker rank(s): {}", lost_,
                                                     std::string(setup.status().message())));
  }
  if (!setup.ok()) return setup.status();
  scene_open_ = false;
  problem_.clear();
  options_ = options;
  liveness_.set_limits(liveness_limits(options));
  triangle_count_ = triangles;
  setup_ = *std::move(setup);
  triangle_cut_ = setup_.tree;
  start_plane_moves();
  absl::Status loaded = load();
  if (loaded.code() == absl::StatusCode::kUnavailable) loaded = recover();
  if (!loaded.ok()) {
    return absl::FailedPreconditionError(
        fmt::format("{} did not load: {}", options.scene.string(), std::string(loaded.message())));
  }
  publish_health();
  return absl::OkStatus();
}

Master::~Master() { shutdown(); }

void Master::shutdown() {
  if (!running_) return;
  running_ = false;
  worker::Command shutdown;
  shutdown.sequence = ++sequence_;
  shutdown.world_intact = world_intact();
  worker::Outbox outbox;
  for (int rank : workers_) outbox.send(rank, worker::Tag::kCommand, worker::encode(shutdown));
  // Each worker answers before it leaves. One that stops answering pings instead (stopped, or
  // its host gone) is lost here as during any step: the job then ends through MPI_Abort
  // (server/main.cpp), where MPI_Finalize would wait for it forever. Those that answered are
  // leaving, so their silence is not watched.
  const worker::Replies replies =
      worker::collect_replies(workers_, shutdown.sequence, 1, options_.worker_timeout_s, liveness_,
                              {}, worker::Watch::kOwedOnly);
  std::vector<int> lost = replies.lost;
  std::vector<std::string> why = replies.lost_why;
  for (int rank : replies.stuck) {
    lost.push_back(rank);
    why.push_back("never took the shutdown in");
  }
  if (!lost.empty()) (void)drop(lost, why, "the shutdown");
  outbox.wait(after(Clock::now(), options_.worker_timeout_s));
  publish_health();
}

}  // namespace shardcast::server
