#include "worker/liveness.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cstring>

#include "worker/transport.h"

namespace shardcast::worker {
namespace {

using Clock = std::chrono::steady_clock;

constexpr std::size_t kPingBytes = sizeof(std::uint64_t);
// The ping's sequence, the activity, the seconds in it.
constexpr std::size_t kPongBytes = sizeof(std::uint64_t) + 1 + sizeof(double);

std::int64_t ticks(Clock::time_point t) { return t.time_since_epoch().count(); }
Clock::time_point from_ticks(std::int64_t n) { return Clock::time_point(Clock::duration(n)); }

// The main thread's activity, written by it and read by the responder.
std::atomic<std::uint8_t> g_activity{static_cast<std::uint8_t>(Activity::kWorking)};
std::atomic<std::int64_t> g_activity_since{ticks(Clock::now())};
std::atomic<std::int64_t> g_last_ping{0};

std::array<std::byte, kPongBytes> encode_pong(const Pong& pong) {
  std::array<std::byte, kPongBytes> bytes{};
  std::memcpy(bytes.data(), &pong.ping, sizeof pong.ping);
  bytes[sizeof pong.ping] = static_cast<std::byte>(pong.activity);
  std::memcpy(bytes.data() + sizeof pong.ping + 1, &pong.in_activity_s, sizeof(double));
  return bytes;
}

std::optional<Pong> decode_pong(std::span<const std::byte> bytes) {
  if (bytes.size() != kPongBytes) return std::nullopt;
  Pong pong;
  std::memcpy(&pong.ping, bytes.data(), sizeof pong.ping);
  const auto activity = static_cast<std::uint8_t>(bytes[sizeof pong.ping]);
  if (activity > static_cast<std::uint8_t>(Activity::kWaiting)) return std::nullopt;
  pong.activity = static_cast<Activity>(activity);
  std::memcpy(&pong.in_activity_s, bytes.data() + sizeof pong.ping + 1, sizeof(double));
  return pong;
}

// Pongs in flight, each with its buffer, until they complete.
struct PendingPong {
  MPI_Request request = MPI_REQUEST_NULL;
  std::array<std::byte, kPongBytes> bytes{};
};

// A message of `tag` from `source` that has arrived, received without blocking; nullopt where
// none has (or MPI failed to receive it).
struct Received {
  int source = 0;
  std::vector<std::byte> bytes;
};
std::optional<Received> receive(int source, Tag tag) {
  for (;;) {
    int found = 0;
    MPI_Message message = MPI_MESSAGE_NULL;
    MPI_Status status;
    if (MPI_Improbe(source, static_cast<int>(tag), MPI_COMM_WORLD, &found, &message, &status) !=
            MPI_SUCCESS ||
        !found) {
      return std::nullopt;
    }
    int count = 0;
    MPI_Get_count(&status, MPI_BYTE, &count);
    Received r{status.MPI_SOURCE,
               std::vector<std::byte>(static_cast<std::size_t>(std::max(count, 0)))};
    if (MPI_Mrecv(r.bytes.data(), count, MPI_BYTE, &message, MPI_STATUS_IGNORE) == MPI_SUCCESS) {
      return r;
    }
  }
}

void reap(std::list<PendingPong>& sends) {
  std::erase_if(sends, [](PendingPong& p) {
    int done = 0;
    return MPI_Test(&p.request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS || done != 0;
  });
}

}  // namespace

std::string_view activity_name(Activity activity) {
  switch (activity) {
    case Activity::kIdle:
      return "idle, waiting for a command";
    case Activity::kWorking:
      return "working";
    case Activity::kWaiting:
      return "waiting on a message";
  }
  return "unknown";
}

void set_activity(Activity activity) {
  g_activity_since.store(ticks(Clock::now()), std::memory_order_relaxed);
  g_activity.store(static_cast<std::uint8_t>(activity), std::memory_order_release);
}

LivenessResponder::LivenessResponder() : thread_([this] { run(); }) {}

LivenessResponder::~LivenessResponder() {
  stop_.store(true);
  thread_.join();
}

Clock::time_point LivenessResponder::last_ping() {
  return from_ticks(g_last_ping.load(std::memory_order_relaxed));
}

void LivenessResponder::run() {
  std::list<PendingPong> sends;
  while (!stop_.load(std::memory_order_relaxed)) {
    while (std::optional<Received> ping = receive(kMasterRank, Tag::kPing)) {
      if (ping->bytes.size() != kPingBytes) continue;
      const Clock::time_point now = Clock::now();
      g_last_ping.store(ticks(now), std::memory_order_relaxed);
      Pong pong;
      std::memcpy(&pong.ping, ping->bytes.data(), kPingBytes);
      pong.activity = static_cast<Activity>(g_activity.load(std::memory_order_acquire));
      pong.in_activity_s = std::chrono::duration<double>(
                               now - from_ticks(g_activity_since.load(std::memory_order_relaxed)))
                               .count();
      PendingPong& p = sends.emplace_back();
      p.bytes = encode_pong(pong);
      if (MPI_Isend(p.bytes.data(), static_cast<int>(p.bytes.size()), MPI_BYTE, kMasterRank,
                    static_cast<int>(Tag::kPong), MPI_COMM_WORLD, &p.request) != MPI_SUCCESS) {
        sends.pop_back();
      }
    }
    reap(sends);
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  // Pongs to a master that has gone never complete: their buffers are MPI's for good.
  for (int tries = 0; tries < 50 && !sends.empty(); ++tries) {
    reap(sends);
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  static std::list<PendingPong> abandoned;
  abandoned.splice(abandoned.end(), sends);
}

LivenessMonitor::LivenessMonitor(Limits limits) : limits_(limits) {}

LivenessMonitor::~LivenessMonitor() {
  static std::list<PendingPing> abandoned;
  abandoned.splice(abandoned.end(), sends_);
}

void LivenessMonitor::receive_pongs() {
  while (std::optional<Received> received = receive(MPI_ANY_SOURCE, Tag::kPong)) {
    const std::optional<Pong> pong = decode_pong(received->bytes);
    const auto rank = ranks_.find(received->source);
    if (!pong || rank == ranks_.end()) continue;
    RankState& r = rank->second;
    while (!r.unanswered.empty() && r.unanswered.front().first <= pong->ping) {
      r.unanswered.pop_front();
    }
    if (!r.pong || pong->ping > r.pong->ping) {
      r.pong = pong;
      r.pong_at = Clock::now();
    }
  }
}

void LivenessMonitor::poll(std::span<const int> ranks) {
  std::erase_if(sends_, [](PendingPing& p) {
    int done = 0;
    return MPI_Test(&p.request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS || done != 0;
  });
  receive_pongs();
  const Clock::time_point now = Clock::now();
  if (last_poll_ != Clock::time_point{} && now - last_poll_ > limits_.ping_every) {
    const Clock::duration away = now - last_poll_;
    for (auto& [rank, r] : ranks_) {
      for (auto& [sequence, sent] : r.unanswered) sent += away;
    }
  }
  for (int rank : ranks) {
    RankState& r = ranks_[rank];
    if (r.last_sent != Clock::time_point{} && now - r.last_sent < limits_.ping_every) continue;
    PendingPing& p = sends_.emplace_back();
    p.sequence = ++r.last_ping;
    // A ping that cannot be sent (MPI finds the rank's link gone) is one unanswered all the
    // same: the silence limit decides, as for any other.
    if (MPI_Isend(&p.sequence, sizeof p.sequence, MPI_BYTE, rank, static_cast<int>(Tag::kPing),
                  MPI_COMM_WORLD, &p.request) != MPI_SUCCESS) {
      r.unanswered.emplace_back(p.sequence, now);
      r.last_sent = now;
      sends_.pop_back();
      continue;
    }
    r.last_sent = now;
    r.unanswered.emplace_back(p.sequence, now);
  }
  // The end of this poll: the time inside it (MPI's sends to a dead rank may take a while) was
  // spent listening.
  last_poll_ = Clock::now();
}

std::optional<std::string> LivenessMonitor::silent(int rank) const {
  const auto found = ranks_.find(rank);
  if (found == ranks_.end() || found->second.unanswered.empty()) return std::nullopt;
  const double silent_s =
      std::chrono::duration<double>(Clock::now() - found->second.unanswered.front().second).count();
  if (silent_s <= limits_.silence.count()) return std::nullopt;
  return fmt::format(
      "answered no ping for {:.1f} s (the limit: {:.1f} s): its process is gone, "
      "stopped or cut off",
      silent_s, limits_.silence.count());
}

std::optional<Pong> LivenessMonitor::last_pong(int rank) const {
  const auto found = ranks_.find(rank);
  if (found == ranks_.end()) return std::nullopt;
  return found->second.pong;
}

double LivenessMonitor::seconds_since_pong(int rank) const {
  const auto found = ranks_.find(rank);
  if (found == ranks_.end() || !found->second.pong) return -1.0;
  return std::chrono::duration<double>(Clock::now() - found->second.pong_at).count();
}

}  // namespace shardcast::worker
