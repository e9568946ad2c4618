#include <fmt/format.h>
#include <malloc.h>
#include <spdlog/spdlog.h>

#include <algorithm>

#include "server/master.h"
#include "server/master_detail.h"
#include "worker/transport.h"

namespace shardcast::server {

using namespace master_detail;

namespace {

// A reply after this share of its deadline marks the rank late.
constexpr double kLateShare = 0.5;

}  // namespace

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

}  // namespace shardcast::server
