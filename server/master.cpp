#include "server/master.h"

#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <limits>
#include <numeric>

#include "gpu/upload_plan.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "scene/timing.h"
#include "worker/composite.h"
#include "worker/transport.h"

namespace shardcast::server {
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

// `seconds` after `from`.
Clock::time_point after(Clock::time_point from, double seconds) {
  return from + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

// A reply after this share of its deadline marks the rank late.
constexpr double kLateShare = 0.5;
// A frame's allowance per ray before frames of its kernels were measured: the first frame
// builds and JITs them (seconds on llvmpipe, more under ASan).
constexpr double kFirstFrameMsPerPixel = 0.02;
// Past that, a frame may take this many times the slowest measured per ray.
constexpr double kFrameSlack = 4.0;
// A load may take this many times the cost fitted to the last one (a node's load, the page
// cache, a shared file system vary between loads).
constexpr double kLoadSlack = 3.0;

std::uint32_t kernel_key(const gpu::FrameSettings& settings) {
  return static_cast<std::uint32_t>(settings.traversal) << 8 |
         static_cast<std::uint32_t>(settings.schedule);
}

gpu::WorkerMemory worker_memory(const ClusterOptions& options) {
  gpu::WorkerMemory memory;
  memory.budget = options.worker_memory;
  memory.frame_width = options.frame_width;
  memory.frame_height = options.frame_height;
  memory.multi_pass = std::any_of(
      options.warm.begin(), options.warm.end(),
      [](const gpu::FrameSettings& s) { return s.schedule == gpu::Schedule::kMultiPass; });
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

worker::LivenessMonitor::Limits liveness_limits(const ClusterOptions& options) {
  worker::LivenessMonitor::Limits limits;
  limits.silence = std::chrono::duration<double>(options.worker_timeout_s);
  limits.hang = std::chrono::duration<double>(options.worker_hang_s);
  // Several pings within the silence limit, so that one late wake-up of a thread is not a loss.
  limits.ping_every = std::chrono::duration<double>(std::min(0.25, options.worker_timeout_s / 8));
  return limits;
}

std::uint64_t planned_frame_bytes(const ClusterOptions& options) {
  const gpu::WorkerMemory memory = worker_memory(options);
  return gpu::frame_bytes(
      memory.frame_width, memory.frame_height,
      memory.multi_pass ? gpu::Schedule::kMultiPass : gpu::Schedule::kSinglePass);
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
  const Clock::time_point bsp_start = Clock::now();
  absl::StatusOr<scene::StreamedBsp> bsp =
      scene::build_bsp_from_ply(options.scene, workers, options.max_bsp_points);
  if (!bsp.ok()) return bsp.status();
  bsp_ms = milliseconds_since(bsp_start);
  spdlog::info("BSP of {} cells over {} triangles ({} points) in {:.1f} ms", workers,
               bsp->triangle_count, bsp->points_used, bsp_ms);
  triangle_count = bsp->triangle_count;
  worker::Setup setup;
  setup.cells = workers;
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

ClusterHealth Master::health() const {
  ClusterHealth out;
  out.ranks = health_;
  out.serving = running_ && !recovering_ && problem_.empty() && scene_open_;
  out.problem = problem_;
  return out;
}

void Master::on_health_change(std::function<void(const ClusterHealth&)> listener) {
  on_health_ = std::move(listener);
  publish_health();
}

void Master::publish_health() {
  for (RankHealth& h : health_) {
    if (h.state == RankState::kLost) continue;
    const auto w = std::find(workers_.begin(), workers_.end(), static_cast<int>(h.rank));
    h.cell = w == workers_.end() ? -1 : static_cast<std::int32_t>(w - workers_.begin());
  }
  if (on_health_) on_health_(health());
}

void Master::heartbeat() { worker::send_heartbeats(workers_); }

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

absl::Status Master::send_command(worker::Command command, std::vector<std::byte> then) {
  command.sequence = ++sequence_;
  const std::vector<std::byte> bytes = worker::encode(command);
  worker::Outbox outbox;
  for (int rank : workers_) {
    outbox.send(rank, worker::Tag::kCommand, bytes);
    if (!then.empty()) outbox.send(rank, worker::Tag::kCommand, then);
  }
  const std::vector<int> unsent = outbox.wait(
      after(Clock::now(), options_.worker_timeout_s), [this] { heartbeat(); }, &liveness_);
  if (!unsent.empty()) return drop_unsent(unsent, "taking a command");
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> Master::collect(
    int per_rank, const StepDeadline& deadline, std::string_view what) {
  worker::Replies replies = worker::collect_replies(workers_, sequence_, per_rank, deadline.seconds,
                                                    liveness_, [this] { heartbeat(); });
  bool changed = false;
  for (std::size_t i = 0; i < workers_.size(); ++i) {
    RankHealth& h = health_[static_cast<std::size_t>(workers_[i] - 1)];
    const double reply_s = replies.reply_s[i];
    const bool late = reply_s > kLateShare * deadline.seconds;
    const RankState state = late ? RankState::kLate : RankState::kOk;
    if (late) {
      h.detail =
          reply_s > deadline.seconds
              ? fmt::format(
                    "answered {} in {:.1f} s, {:.1f} s past its deadline of "
                    "{:.1f} s ({})",
                    what, reply_s, reply_s - deadline.seconds, deadline.seconds, deadline.basis)
              : fmt::format(
                    "answered {} in {:.1f} s, after more than {:.1f} s (its "
                    "deadline: {:.1f} s, {})",
                    what, reply_s, kLateShare * deadline.seconds, deadline.seconds, deadline.basis);
      spdlog::info("rank {}: {}", h.rank, h.detail);
    }
    changed = changed || state != h.state;
    h.state = state;
    if (!late) h.detail.clear();
  }
  if (changed) publish_health();
  if (!replies.lost.empty()) return drop(replies.lost, replies.lost_why, what);
  if (replies.complete()) return std::move(replies.payloads);
  std::string named;
  for (int rank : replies.stuck) named += fmt::format("{}rank {}", named.empty() ? "" : ", ", rank);
  return absl::DeadlineExceededError(fmt::format(
      "{} answer pings but waited on each other through {} for more than the hang limit: the "
      "work was given up",
      named, what));
}

absl::Status Master::drop_unsent(std::span<const int> ranks, std::string_view what) {
  const std::vector<std::string> why(ranks.size(), "could not be sent its messages");
  return drop(ranks, why, what);
}

absl::Status Master::drop(std::span<const int> ranks, std::span<const std::string> why,
                          std::string_view what) {
  std::string named;
  worker::Command drop_command;
  drop_command.kind = worker::CommandKind::kDrop;
  worker::Outbox outbox;
  const std::vector<int> before = workers_;
  for (std::size_t k = 0; k < ranks.size(); ++k) {
    const int rank = ranks[k];
    const auto w = std::find(before.begin(), before.end(), rank);
    const std::string cell =
        w == before.end() ? std::string() : fmt::format(" (cell {})", w - before.begin());
    named += fmt::format("{}rank {}{}", named.empty() ? "" : ", ", rank, cell);
    RankHealth& h = health_[static_cast<std::size_t>(rank - 1)];
    h.state = RankState::kLost;
    h.cell = -1;
    h.detail = fmt::format("{}, during {}", why[k], what);
    spdlog::error("rank {}{} is lost: it {}", rank, cell, h.detail);
    ++lost_;
    // Never waited for: a stalled rank reads it when it comes back, and exits.
    outbox.send(rank, worker::Tag::kCommand, worker::encode(drop_command));
    std::erase(workers_, rank);
  }
  scene_open_ = false;
  recovering_ = true;
  publish_health();
  return absl::UnavailableError(
      fmt::format("{} lost during {}; the cells are re-planned over "
                  "the {} workers left",
                  named, what, workers_.size()));
}

absl::Status Master::recover() {
  int late_loads = 0;
  for (;;) {
    if (workers_.empty()) {
      problem_ = "every worker rank was lost: no frame can be cast";
      recovering_ = false;
      publish_health();
      return absl::FailedPreconditionError(problem_);
    }
    const Clock::time_point start = Clock::now();
    std::uint64_t triangles = 0;
    absl::StatusOr<worker::Setup> setup = beating([&] {
      return plan(options_, static_cast<std::uint32_t>(workers_.size()), triangles, bsp_ms_);
    });
    if (!setup.ok()) {
      problem_ = fmt::format("after losing {} worker rank(s): {}", lost_,
                             std::string(setup.status().message()));
      recovering_ = false;
      publish_health();
      spdlog::error("{}", problem_);
      return absl::FailedPreconditionError(problem_);
    }
    setup_ = *std::move(setup);
    triangle_cut_ = setup_.tree;
    absl::Status loaded = load();
    // The re-plan's buffers (the BSP's sample of the file, tens of MiB for millions of
    // triangles) were freed; glibc keeps such memory unless asked: a soak grew the master by
    // 32 MiB a recovery without this.
    malloc_trim(0);
    if (loaded.ok()) {
      recovering_ = false;
      publish_health();
      spdlog::info("recovered on {} workers in {:.0f} ms", workers_.size(),
                   milliseconds_since(start));
      return absl::OkStatus();
    }
    // A load given up on a late worker is tried again, a few times.
    if (loaded.code() == absl::StatusCode::kDeadlineExceeded && ++late_loads < 3) continue;
    if (loaded.code() != absl::StatusCode::kUnavailable) return loaded;  // not a loss
  }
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
  placement_ = worker::Placement::primaries(workers);
  planner_ = worker::BalancePlanner(workers);
  last_depth_.clear();
  reset_plane_move_window();
  move_due_ = false;
  worker::Command open;
  open.kind = worker::CommandKind::kOpen;
  if (absl::Status sent = send_command(open, worker::encode(setup_)); !sent.ok()) return sent;
  std::vector<std::vector<std::uint32_t>> own(workers);
  for (std::uint32_t w = 0; w < workers; ++w) own[w] = {w};
  absl::StatusOr<std::vector<worker::WorkerReport>> reports = load_parts(own);
  if (!reports.ok()) return reports.status();
  fit_load_cost(*reports);
  std::string failures;
  for (std::uint32_t cell = 0; cell < workers; ++cell) {
    worker::WorkerReport& report = (*reports)[cell];
    const absl::Status status = report.status.status();
    if (!status.ok()) {
      failures += fmt::format("{}rank {} (cell {}): {}", failures.empty() ? "" : "; ",
                              workers_[cell], cell, std::string(status.message()));
    }
    spdlog::info("rank {}: cell {} with {} triangles, {} on {} (loaded in {:.0f} ms)",
                 workers_[cell], cell, report.triangles, gpu::format_bytes(report.gpu_bytes),
                 report.device, report.load_ms);
    reports_.push_back(std::move(report));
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
  if (absl::Status sent = send_command(command); !sent.ok()) return sent;
  std::vector<std::vector<std::uint32_t>> replicas(workers);
  for (std::uint32_t w = 0; w < workers; ++w) replicas[w] = planned.replicas_of(w);
  absl::StatusOr<std::vector<worker::WorkerReport>> reports = load_parts(replicas);
  if (!reports.ok()) return reports.status();
  // What the workers hold, whatever was planned: a replica that did not load is left out.
  worker::Placement held = worker::Placement::primaries(workers);
  for (std::uint32_t w = 0; w < workers; ++w) {
    worker::WorkerReport& report = (*reports)[w];
    for (const worker::ReplicaReport& r : report.replicas) {
      if (r.cell < workers && r.cell != w) held.holders[r.cell].push_back(w);
    }
    spdlog::info("rank {}: holds {} replicas, {} in all", workers_[w], report.replicas.size(),
                 gpu::format_bytes(report.held_bytes()));
    reports_[w] = std::move(report);
  }
  for (auto& h : held.holders) std::sort(h.begin() + 1, h.end());
  placement_ = std::move(held);
  spdlog::info("{} replicas over {} workers", placement_.replica_count(), workers);
  return absl::OkStatus();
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
  master->frame_bytes_ = planned_frame_bytes(options);
  master->replicas_ = options.replicas;
  master->keep_plane_move_options(options);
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
  frame_bytes_ = planned_frame_bytes(options);
  replicas_ = options.replicas;
  keep_plane_move_options(options);
  absl::Status loaded = load();
  if (loaded.code() == absl::StatusCode::kUnavailable) loaded = recover();
  if (!loaded.ok()) {
    return absl::FailedPreconditionError(
        fmt::format("{} did not load: {}", options.scene.string(), std::string(loaded.message())));
  }
  publish_health();
  return absl::OkStatus();
}

void Master::keep_plane_move_options(const ClusterOptions& options) {
  memory_ = worker_memory(options);
  max_bsp_points_ = options.max_bsp_points;
  plane_move_window_ = options.plane_move_window;
  excess_before_move_ = 0.0;
  plane_move_above_ = options.plane_move_above;
  plane_move_payback_ = options.plane_move_payback;
  plane_moves_.clear();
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

absl::StatusOr<ClusterFrameStats> Master::render(const scene::Camera& camera,
                                                 const gpu::FrameSettings& settings,
                                                 worker::Strategy strategy, scene::Frame& frame,
                                                 bool overlap, bool balance) {
  if (absl::Status valid = scene::validate(camera); !valid.ok()) return valid;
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
  absl::StatusOr<ClusterFrameStats> stats =
      render_once(camera, settings, strategy, frame, overlap, balance);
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
    stats = render_once(camera, settings, strategy, frame, overlap, balance);
  }
  if (!stats.ok() || !recast) return stats;
  stats->recovered = true;
  stats->recovery_ms = recovery_ms;
  stats->frame_ms = milliseconds_since(start);
  return stats;
}

absl::StatusOr<ClusterFrameStats> Master::render_once(const scene::Camera& camera,
                                                      const gpu::FrameSettings& settings,
                                                      worker::Strategy strategy,
                                                      scene::Frame& frame, bool overlap,
                                                      bool balance) {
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
  if (absl::Status sent = send_command(command); !sent.ok()) return sent;

  // While the workers cast: how many rays enter the scene, for the count check.
  for (std::uint16_t c : router->first_cells()) stats.rays_started += c != scene::kNoCell;
  const std::uint64_t pixel_count = std::uint64_t{camera.width} * camera.height;
  absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> replies =
      collect(2, frame_deadline(settings, pixel_count), fmt::format("frame {}", frames_));
  if (!replies.ok()) return replies.status();

  std::string failures;
  std::vector<worker::FinishedPixels> finished;
  std::vector<worker::CellWork> work;
  for (std::uint32_t w = 0; w < worker_count(); ++w) {
    absl::StatusOr<worker::CellReport> report = worker::decode_cell_report((*replies)[w][0]);
    if (!report.ok()) return report.status();
    if (const absl::Status status = report->status.status(); !status.ok()) {
      failures += fmt::format("{}rank {} (cell {}): {}", failures.empty() ? "" : "; ", workers_[w],
                              w, std::string(status.message()));
    }
    absl::StatusOr<worker::FinishedPixels> part = worker::decode_finished((*replies)[w][1]);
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
    return absl::InternalError(fmt::format("frame {}: {} rays entered the scene but {} ended",
                                           frames_, stats.rays_started, stats.rays_ended));
  }
  stats.frame_ms = milliseconds_since(start);
  // The next frame's deadline follows the recent frames of these kernels: a slower frame
  // raises it at once, a faster one lowers it by half the difference.
  double& recent = ms_per_pixel_[kernel_key(settings)];
  const double ms_per_pixel = stats.frame_ms / static_cast<double>(pixel_count);
  recent = std::max(ms_per_pixel, 0.5 * (recent + ms_per_pixel));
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

bool Master::move_pays(std::span<const double> window_cpu_ms, std::uint32_t frames,
                       double predicted) const {
  if (plane_move_payback_ == 0 || frames == 0 || window_cpu_ms.empty()) return true;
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
  if (saving_ms * plane_move_payback_ >= pause_ms) return true;
  spdlog::info(
      "no plane move before frame {}: it would save {:.2f} ms a frame (the window's {:.2f} to "
      "{:.2f}) against a pause of about {:.0f} ms, not repaid within {} frames",
      frames_ + 1, saving_ms, imbalance, predicted, pause_ms, plane_move_payback_);
  return false;
}

absl::StatusOr<bool> Master::move_planes() {
  const Clock::time_point start = Clock::now();
  const std::uint32_t workers = worker_count();
  PlaneMove move;
  move.before_frame = frames_ + 1;
  move.window_imbalance = window_imbalance_ / std::max<std::uint32_t>(window_frames_, 1);
  // Even a perfect cut would not repay the pause: no need to sample the file for one (a pass
  // over the whole file, 7 s at 100M triangles).
  if (!move_pays(window_cpu_ms_, window_frames_, 1.0)) {
    reset_plane_move_window();
    return false;
  }
  absl::StatusOr<scene::PlySample> sample =
      beating([&] { return scene::sample_ply_points(setup_.scene_path, max_bsp_points_); });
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
  const std::vector<double> window_cpu_ms = window_cpu_ms_;
  const std::uint32_t window_frames = window_frames_;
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
