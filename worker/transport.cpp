#include "worker/transport.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <stdlib.h>
#include <sys/ioctl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <optional>
#include <string>
#include <string_view>
#include <thread>

#include "absl/status/statusor.h"
#include "worker/liveness.h"

#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#define SHARDCAST_LEAK_CHECK 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__)
#define SHARDCAST_LEAK_CHECK 1
#endif
#ifdef SHARDCAST_LEAK_CHECK
#include <sanitizer/lsan_interface.h>

// end_process ends a rank without MPI_Finalize where MPI_Finalize would hang (transport.h):
// UCX's own allocations (its endpoints, memory pools, async handlers) are then still held, by
// state LeakSanitizer cannot see, and are the library's, not ours. Only allocations made inside
// UCX's libraries are suppressed; none of ours is made there.
extern "C" const char* __lsan_default_suppressions() {
  return "leak:libucs.so\nleak:libuct.so\nleak:libucp.so\nleak:libucm.so\n";
}
#endif

namespace shardcast::worker {
namespace {

using SteadyClock = std::chrono::steady_clock;

int as_count(std::size_t size) {
  if (size > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    // MPI counts are ints; no message of this protocol comes near 2 GiB (a frame's pixels
    // are 28 bytes each, a 16384^2 frame 7.5 GiB: such frames are refused by the camera cap).
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  return static_cast<int>(size);
}

std::string_view thread_level_name(int level) {
  switch (level) {
    case MPI_THREAD_SINGLE:
      return "MPI_THREAD_SINGLE";
    case MPI_THREAD_FUNNELED:
      return "MPI_THREAD_FUNNELED";
    case MPI_THREAD_SERIALIZED:
      return "MPI_THREAD_SERIALIZED";
    case MPI_THREAD_MULTIPLE:
      return "MPI_THREAD_MULTIPLE";
    default:
      return "an unknown level";
  }
}

// Requests given up on with their buffers: MPI may still write or read the buffer (a stalled
// rank that comes back), so it lives until the request completes. Bounded by the failures seen.
struct Abandoned {
  MPI_Request request = MPI_REQUEST_NULL;
  std::vector<std::byte> bytes;
};
std::vector<Abandoned>& abandoned() {
  static std::vector<Abandoned> requests;
  return requests;
}

void abandon(MPI_Request request, std::vector<std::byte> bytes) {
  if (request != MPI_REQUEST_NULL) abandoned().push_back({request, std::move(bytes)});
}

void reap_abandoned() {
  std::erase_if(abandoned(), [](Abandoned& a) {
    int done = 0;
    return MPI_Test(&a.request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS || done != 0;
  });
}

// Sleeps between polls: 10 us doubling to 200 us.
class Backoff {
 public:
  void sleep() {
    std::this_thread::sleep_for(sleep_);
    sleep_ = std::min(2 * sleep_, std::chrono::microseconds(200));
  }

 private:
  std::chrono::microseconds sleep_{10};
};

// Calls `f` about once a second.
class EverySecond {
 public:
  explicit EverySecond(const std::function<void()>& f) : f_(f) {}
  void tick() {
    if (!f_) return;
    const SteadyClock::time_point now = SteadyClock::now();
    if (now - last_ >= std::chrono::seconds(1)) {
      last_ = now;
      f_();
    }
  }

 private:
  const std::function<void()>& f_;
  SteadyClock::time_point last_ = SteadyClock::now();
};

constexpr std::size_t kSequenceBytes = sizeof(std::uint64_t);

std::uint64_t sequence_of(std::span<const std::byte> bytes) {
  std::uint64_t sequence = 0;
  if (bytes.size() >= kSequenceBytes) std::memcpy(&sequence, bytes.data(), kSequenceBytes);
  return sequence;
}

// A message being received from one rank: probed, then received without blocking.
class Receiver {
 public:
  Receiver(int rank, Tag tag) : rank_(rank), tag_(tag) {}
  ~Receiver() { abandon(request_, std::move(bytes_)); }
  Receiver(const Receiver&) = delete;
  Receiver& operator=(const Receiver&) = delete;
  Receiver(Receiver&& other) noexcept
      : rank_(other.rank_),
        tag_(other.tag_),
        request_(other.request_),
        bytes_(std::move(other.bytes_)) {
    other.request_ = MPI_REQUEST_NULL;
  }

  // A whole message once it has arrived; an error where MPI reports one for the rank.
  absl::StatusOr<std::optional<std::vector<std::byte>>> poll() {
    if (request_ == MPI_REQUEST_NULL) {
      int found = 0;
      MPI_Message message = MPI_MESSAGE_NULL;
      MPI_Status status;
      if (MPI_Improbe(rank_, static_cast<int>(tag_), MPI_COMM_WORLD, &found, &message, &status) !=
          MPI_SUCCESS) {
        return absl::UnavailableError(fmt::format("rank {} cannot be reached", rank_));
      }
      if (!found) return std::nullopt;
      int count = 0;
      MPI_Get_count(&status, MPI_BYTE, &count);
      bytes_.resize(static_cast<std::size_t>(count));
      if (MPI_Imrecv(bytes_.data(), count, MPI_BYTE, &message, &request_) != MPI_SUCCESS) {
        return absl::UnavailableError(fmt::format("rank {} cannot be reached", rank_));
      }
    }
    int done = 0;
    if (MPI_Test(&request_, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS) {
      request_ = MPI_REQUEST_NULL;
      return absl::UnavailableError(fmt::format("the message from rank {} failed", rank_));
    }
    if (!done) return std::nullopt;
    request_ = MPI_REQUEST_NULL;
    return std::move(bytes_);
  }

 private:
  int rank_;
  Tag tag_;
  MPI_Request request_ = MPI_REQUEST_NULL;
  std::vector<std::byte> bytes_;
};

// The worker's view of the master.
struct MasterContact {
  std::chrono::duration<double> silence_limit{300.0};  // until a setup sets the job's
  SteadyClock::time_point last_heard = SteadyClock::now();
};
MasterContact& master_contact() {
  static MasterContact contact;
  return contact;
}

// Drops the heartbeats that arrived, and notes the master was heard; true where a command is
// waiting.
bool command_waiting() {
  MasterContact& contact = master_contact();
  for (;;) {
    int found = 0;
    MPI_Status status;
    MPI_Iprobe(kMasterRank, static_cast<int>(Tag::kHeartbeat), MPI_COMM_WORLD, &found, &status);
    if (!found) break;
    std::byte beat[8];
    MPI_Recv(beat, sizeof beat, MPI_BYTE, kMasterRank, static_cast<int>(Tag::kHeartbeat),
             MPI_COMM_WORLD, MPI_STATUS_IGNORE);
    contact.last_heard = SteadyClock::now();
  }
  int found = 0;
  MPI_Iprobe(kMasterRank, static_cast<int>(Tag::kCommand), MPI_COMM_WORLD, &found,
             MPI_STATUS_IGNORE);
  if (found) contact.last_heard = SteadyClock::now();
  return found != 0;
}

bool given_up() { return command_waiting() || master_silent_too_long(); }

// Whether a worker's wait, at its `polls`-th poll, ends: probing the master costs more than a
// test, so every 16th poll (a few ms apart at most).
bool give_up_at(int polls) { return polls % 16 == 15 && given_up(); }

// Whether this MPI library's MPI_Finalize waits in a PMI barrier after closing its UCX
// endpoints (transport.h, end_process): MPICH's ch4:ucx device before 4.2.
bool finalize_waits_after_closing() {
  char version[MPI_MAX_LIBRARY_VERSION_STRING] = {};
  int length = 0;
  if (MPI_Get_library_version(version, &length) != MPI_SUCCESS) return false;
  const std::string_view text(version, static_cast<std::size_t>(std::max(length, 0)));
  if (text.find("ch4:ucx") == std::string_view::npos) return false;
  constexpr std::string_view kVersionField = "MPICH Version:";
  const std::size_t field = text.find(kVersionField);
  if (field == std::string_view::npos) return false;
  int major = 0;
  int minor = 0;
  if (std::sscanf(version + field + kVersionField.size(), " %d.%d", &major, &minor) != 2) {
    return false;
  }
  return major < 4 || (major == 4 && minor < 2);
}

// One request of PMI-1's wire protocol on hydra's PMI_FD ("cmd=NAME\n") and its answer, a line
// that must begin with `answer`.
bool pmi_request(int fd, std::string_view request, std::string_view answer) {
  for (std::size_t sent = 0; sent < request.size();) {
    const ssize_t n = ::write(fd, request.data() + sent, request.size() - sent);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    sent += static_cast<std::size_t>(n);
  }
  std::string line;
  for (;;) {
    char c = 0;
    const ssize_t n = ::read(fd, &c, 1);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0 || line.size() > 1024) return false;
    if (c == '\n') break;
    line.push_back(c);
  }
  return line.starts_with(answer);
}

// The process manager's PMI socket, which MPICH's PMI-1 client was given (hydra; Slurm's pmi2
// plugin serves PMI-1 requests on it too); nullopt where it reached it otherwise (PMI_PORT).
std::optional<int> simple_pmi_fd() {
  const char* fd = std::getenv("PMI_FD");
  if (fd == nullptr) return std::nullopt;
  char* end = nullptr;
  const long value = std::strtol(fd, &end, 10);
  if (end == fd || *end != '\0' || value < 0 || value > std::numeric_limits<int>::max()) {
    return std::nullopt;
  }
  return static_cast<int>(value);
}

}  // namespace

void end_process(int code, bool world_intact) {
  if (world_intact) {
    const std::optional<int> pmi = simple_pmi_fd();
    if (pmi && finalize_waits_after_closing()) {
      if (!pmi_request(*pmi, "cmd=barrier_in\n", "cmd=barrier_out") ||
          !pmi_request(*pmi, "cmd=finalize\n", "cmd=finalize_ack")) {
        spdlog::warn("the process manager did not answer PMI's barrier and finalize on fd {}",
                     *pmi);
      }
    } else {
      MPI_Finalize();
    }
  }
  spdlog::shutdown();
  std::fflush(nullptr);
#ifdef SHARDCAST_LEAK_CHECK
  // _Exit skips the sanitizer's own check at exit.
  if (world_intact) __lsan_do_leak_check();
#endif
  std::_Exit(code);
}

void abort_job(int code) {
  spdlog::shutdown();
  std::fflush(nullptr);
  // This rank's output reaches mpiexec through its hydra proxy, which reads our pipes; on
  // MPI_Abort the proxies kill the ranks and mpiexec exits at once, and what is still in a pipe
  // is lost (a batch's last --json line and log lines were, in one run of the test suite).
  // Once the proxy has read them, it has passed them on, ahead of the abort.
  const SteadyClock::time_point give_up = SteadyClock::now() + std::chrono::seconds(5);
  for (const int fd : {STDOUT_FILENO, STDERR_FILENO}) {
    struct stat st {};
    if (fstat(fd, &st) != 0 || !S_ISFIFO(st.st_mode)) continue;
    int unread = 0;
    while (ioctl(fd, FIONREAD, &unread) == 0 && unread > 0 && SteadyClock::now() < give_up) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
  MPI_Abort(MPI_COMM_WORLD, code);
  std::_Exit(code);  // MPI_Abort does not return
}

absl::Status init_mpi(int& argc, char**& argv) {
  // What a rank that dies takes with it must be its own messages only. The user's own settings
  // win over these two.
  //
  // MPICH 4.0.2's UCX endpoints have no peer error handling: a zero-copy transfer (UCX's
  // rendezvous, by CMA between processes of one host) with a rank that has died is a fatal
  // error in the survivor (the master died so in a soak, reading a dropped worker's reply once
  // that worker had exited). So every message is sent eager.
  setenv("UCX_RNDV_THRESH", "inf", /*overwrite=*/0);
  // UCX's shared-memory transports (posix, sysv) give each receiver one ring of slots that all
  // its senders share: a sender claims a slot, copies its fragment in, then marks the slot
  // full, and the receiver takes the slots in order. A sender SIGKILLed between the claim and
  // the mark leaves a slot that is never marked, and the receiver hears no one after it again:
  // a worker killed while it sent to the master left the master deaf to every worker, and it
  // dropped them all as silent (2 failover tests of 123 in about 1 run of the suite in 8; a
  // sender streaming 256 KiB messages, killed at a random moment, did it in 1 kill of 16).
  // Over TCP each pair of ranks has streams of its own. So shared memory is left out, and
  // ranks of one host talk over the loopback (about 8 % on a 4-worker frame at 256^2 here,
  // nothing measurable at 512^2: docs/design.md, "What a killed rank takes with it").
  setenv("UCX_TLS", "^sm", /*overwrite=*/0);
  int provided = MPI_THREAD_SINGLE;
  MPI_Init_thread(&argc, &argv, kThreadSupport, &provided);
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  if (provided < kThreadSupport) {
    return absl::FailedPreconditionError(
        fmt::format("the MPI library provides {} where shardcast needs {}: a worker's liveness "
                    "thread answers the master while its main thread is busy",
                    thread_level_name(provided), thread_level_name(kThreadSupport)));
  }
  return absl::OkStatus();
}

Outbox::~Outbox() {
  for (Pending& p : pending_) abandon(p.request, std::move(p.bytes));
}

void Outbox::send(int rank, Tag tag, std::vector<std::byte> bytes) {
  Pending p{rank, MPI_REQUEST_NULL, std::move(bytes), false};
  p.failed = MPI_Isend(p.bytes.data(), as_count(p.bytes.size()), MPI_BYTE, rank,
                       static_cast<int>(tag), MPI_COMM_WORLD, &p.request) != MPI_SUCCESS;
  pending_.push_back(std::move(p));
}

std::vector<int> Outbox::wait(Deadline deadline, const std::function<void()>& while_waiting,
                              LivenessMonitor* liveness) {
  EverySecond beat(while_waiting);
  Backoff backoff;
  for (;;) {
    std::vector<int> receivers;
    for (const Pending& p : pending_) receivers.push_back(p.rank);
    if (liveness) liveness->poll(receivers);
    std::erase_if(pending_, [](Pending& p) {
      if (p.failed) return false;  // reported below
      if (p.request == MPI_REQUEST_NULL) return true;
      int done = 0;
      if (MPI_Test(&p.request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS) {
        p.failed = true;
        return false;
      }
      return done != 0;
    });
    const bool all_failed =
        std::all_of(pending_.begin(), pending_.end(), [](const Pending& p) { return p.failed; });
    if (all_failed) break;
    if (SteadyClock::now() >= deadline) {
      // Past the deadline, only the receivers taken for lost are given up on.
      if (!liveness) break;
      const bool all_lost = std::all_of(pending_.begin(), pending_.end(), [&](const Pending& p) {
        return p.failed || liveness->silent(p.rank).has_value();
      });
      if (all_lost) break;
    }
    beat.tick();
    backoff.sleep();
  }
  std::vector<int> ranks;
  for (const Pending& p : pending_) ranks.push_back(p.rank);
  std::sort(ranks.begin(), ranks.end());
  ranks.erase(std::unique(ranks.begin(), ranks.end()), ranks.end());
  return ranks;
}

Replies collect_replies(std::span<const int> ranks, std::uint64_t sequence, int per_rank,
                        double deadline_s, LivenessMonitor& liveness,
                        const std::function<void()>& while_waiting, Watch watch) {
  const SteadyClock::time_point start = SteadyClock::now();
  const auto seconds_since_start = [&] {
    return std::chrono::duration<double>(SteadyClock::now() - start).count();
  };
  // One step may take several deadlines before it is taken for hung.
  const double hang_s = std::max(liveness.limits().hang.count(), 4.0 * deadline_s);
  Replies out;
  out.payloads.resize(ranks.size());
  out.reply_s.assign(ranks.size(), -1.0);
  std::vector<Receiver> receivers;
  std::vector<bool> gone(ranks.size(), false);  // lost: no longer waited for
  std::vector<bool> overdue_logged(ranks.size(), false);
  for (int rank : ranks) receivers.emplace_back(rank, Tag::kReply);
  const auto owed = [&](std::size_t i) {
    return !gone[i] && out.payloads[i].size() < static_cast<std::size_t>(per_rank);
  };
  const auto lose = [&](std::size_t i, std::string why) {
    gone[i] = true;
    out.lost.push_back(ranks[i]);
    out.lost_why.push_back(std::move(why));
  };
  const auto watched = [&](std::size_t i) {
    return !gone[i] && (watch == Watch::kEveryRank || owed(i));
  };
  EverySecond beat(while_waiting);
  Backoff backoff;
  std::vector<int> watched_ranks;
  for (;;) {
    watched_ranks.clear();
    for (std::size_t i = 0; i < ranks.size(); ++i) {
      if (watched(i)) watched_ranks.push_back(ranks[i]);
    }
    liveness.poll(watched_ranks);
    bool all_done = true;
    for (std::size_t i = 0; i < ranks.size(); ++i) {
      while (owed(i)) {
        absl::StatusOr<std::optional<std::vector<std::byte>>> got = receivers[i].poll();
        if (!got.ok()) {
          lose(i, fmt::format("could not be reached ({})", std::string(got.status().message())));
          break;
        }
        if (!got->has_value()) break;
        std::vector<std::byte>& bytes = **got;
        if (bytes.size() < kSequenceBytes || sequence_of(bytes) != sequence) continue;  // stale
        out.payloads[i].emplace_back(bytes.begin() + kSequenceBytes, bytes.end());
        out.reply_s[i] = seconds_since_start();
      }
      all_done = all_done && !owed(i);
    }
    if (all_done) break;
    for (std::size_t i = 0; i < ranks.size(); ++i) {
      if (!watched(i)) continue;
      if (std::optional<std::string> why = liveness.silent(ranks[i])) lose(i, *std::move(why));
    }
    // The others may wait on a lost rank's messages: the step is given up at once.
    if (!out.lost.empty()) break;
    const double now_s = seconds_since_start();
    bool any_working = false;
    bool all_waiting_past_hang = true;
    for (std::size_t i = 0; i < ranks.size(); ++i) {
      if (!owed(i)) continue;
      const std::optional<Pong> pong = liveness.last_pong(ranks[i]);
      // How long its main thread has been stuck in one step: working, or waiting (idle or on
      // a message) since before this wait began, when the master's command went: it never
      // took the command in, so its main thread is not running. An answer from before this
      // wait tells of the step before it: a long load's last answer ("working for 65 s", the
      // 100M-triangle page's parts on 8 workers) held against the first frame's hang limit
      // dropped live workers a few ms after they had replied.
      const double pong_age_s = liveness.seconds_since_pong(ranks[i]);
      double stuck_s = 0.0;
      if (pong && pong->activity == Activity::kWorking) {
        stuck_s = pong_age_s <= now_s ? pong->in_activity_s : 0.0;
      } else if (pong && pong->in_activity_s > now_s - pong_age_s + 1.0) {
        stuck_s = now_s;
      }
      if (stuck_s > hang_s) {
        lose(i, fmt::format("answers pings, but its main thread has been in one step for "
                            "{:.0f} s ({}; the hang limit: {:.0f} s): hung",
                            stuck_s, activity_name(pong->activity), hang_s));
        continue;
      }
      const bool waiting = pong && pong->activity != Activity::kWorking;
      any_working = any_working || !waiting;
      all_waiting_past_hang = all_waiting_past_hang && waiting && now_s > hang_s;
      if (now_s > deadline_s && !overdue_logged[i]) {
        overdue_logged[i] = true;
        if (pong) {
          spdlog::warn(
              "rank {} is past its deadline of {:.1f} s: waited for while it answers "
              "pings (its last answer {:.2f} s ago: its main thread {} for {:.1f} s)",
              ranks[i], deadline_s, liveness.seconds_since_pong(ranks[i]),
              activity_name(pong->activity), pong->in_activity_s);
        } else {
          spdlog::warn("rank {} is past its deadline of {:.1f} s and has answered no ping yet",
                       ranks[i], deadline_s);
        }
      }
    }
    if (!out.lost.empty()) break;
    if (!any_working && all_waiting_past_hang) {
      for (std::size_t i = 0; i < ranks.size(); ++i) {
        if (owed(i)) out.stuck.push_back(ranks[i]);
      }
      break;
    }
    beat.tick();
    backoff.sleep();
  }
  reap_abandoned();
  return out;
}

void send_heartbeats(std::span<const int> ranks) {
  static const std::byte beat[8] = {};
  for (int rank : ranks) {
    MPI_Request request = MPI_REQUEST_NULL;
    if (MPI_Isend(beat, sizeof beat, MPI_BYTE, rank, static_cast<int>(Tag::kHeartbeat),
                  MPI_COMM_WORLD, &request) == MPI_SUCCESS) {
      MPI_Request_free(&request);  // the buffer is static: nothing to keep
    }
  }
}

std::vector<std::byte> with_sequence(std::uint64_t sequence, std::span<const std::byte> payload) {
  std::vector<std::byte> bytes(kSequenceBytes + payload.size());
  std::memcpy(bytes.data(), &sequence, kSequenceBytes);
  if (!payload.empty()) std::memcpy(bytes.data() + kSequenceBytes, payload.data(), payload.size());
  return bytes;
}

void set_master_silence_limit(std::chrono::duration<double> limit) {
  master_contact().silence_limit = limit;
  master_contact().last_heard = SteadyClock::now();
}

bool master_silent_too_long() {
  const MasterContact& contact = master_contact();
  // The master's pings to this rank's liveness thread are a word from it too.
  const SteadyClock::time_point heard =
      std::max(contact.last_heard, LivenessResponder::last_ping());
  return SteadyClock::now() - heard > contact.silence_limit;
}

WaitEnd wait_for_request(MPI_Request& request, std::vector<std::byte> buffer) {
  const ActivityScope waiting(Activity::kWaiting);
  Backoff backoff;
  for (int polls = 0;; ++polls) {
    int done = 0;
    if (MPI_Test(&request, &done, MPI_STATUS_IGNORE) != MPI_SUCCESS) done = 0;
    if (done) return WaitEnd::kDone;
    if (give_up_at(polls)) {
      abandon(request, std::move(buffer));
      request = MPI_REQUEST_NULL;
      return WaitEnd::kGivenUp;
    }
    backoff.sleep();
  }
}

std::optional<std::vector<std::byte>> receive_command() {
  const ActivityScope idle(Activity::kIdle);
  reap_abandoned();
  Receiver receiver(kMasterRank, Tag::kCommand);
  Backoff backoff;
  for (;;) {
    absl::StatusOr<std::optional<std::vector<std::byte>>> got = receiver.poll();
    if (got.ok() && got->has_value()) {
      master_contact().last_heard = SteadyClock::now();
      return std::move(**got);
    }
    command_waiting();  // the heartbeats
    if (!got.ok() || master_silent_too_long()) return std::nullopt;
    backoff.sleep();
  }
}

std::optional<std::vector<std::byte>> receive_part() {
  const ActivityScope waiting(Activity::kWaiting);
  Receiver receiver(kMasterRank, Tag::kPart);
  Backoff backoff;
  for (int polls = 0;; ++polls) {
    absl::StatusOr<std::optional<std::vector<std::byte>>> got = receiver.poll();
    if (got.ok() && got->has_value()) return std::move(**got);
    if (!got.ok() || give_up_at(polls)) return std::nullopt;
    backoff.sleep();
  }
}

WaitEnd send_reply(std::uint64_t sequence, std::span<const std::byte> payload) {
  std::vector<std::byte> bytes = with_sequence(sequence, payload);
  MPI_Request request = MPI_REQUEST_NULL;
  if (MPI_Isend(bytes.data(), as_count(bytes.size()), MPI_BYTE, kMasterRank,
                static_cast<int>(Tag::kReply), MPI_COMM_WORLD, &request) != MPI_SUCCESS) {
    return WaitEnd::kGivenUp;
  }
  return wait_for_request(request, std::move(bytes));
}

std::optional<std::vector<std::vector<std::byte>>> exchange_round(
    std::span<const int> ranks, std::size_t self, std::uint64_t frame, std::uint32_t round,
    std::vector<std::vector<std::byte>> outgoing) {
  constexpr std::size_t kHeader = sizeof(std::uint64_t) + sizeof(std::uint32_t);
  const ActivityScope waiting(Activity::kWaiting);
  reap_abandoned();
  Outbox sends;
  for (std::size_t w = 0; w < ranks.size(); ++w) {
    if (w == self) continue;
    std::vector<std::byte> bytes(kHeader + outgoing[w].size());
    std::memcpy(bytes.data(), &frame, sizeof frame);
    std::memcpy(bytes.data() + sizeof frame, &round, sizeof round);
    if (!outgoing[w].empty()) {
      std::memcpy(bytes.data() + kHeader, outgoing[w].data(), outgoing[w].size());
    }
    sends.send(ranks[w], Tag::kExchange, std::move(bytes));
  }
  std::vector<std::vector<std::byte>> incoming(ranks.size());
  incoming[self] = std::move(outgoing[self]);  // rays between cells this worker both holds
  std::vector<bool> received(ranks.size(), false);
  received[self] = true;
  std::vector<Receiver> receivers;
  for (int rank : ranks) receivers.emplace_back(rank, Tag::kExchange);
  Backoff backoff;
  for (int polls = 0;; ++polls) {
    bool all = true;
    for (std::size_t w = 0; w < ranks.size(); ++w) {
      while (!received[w]) {
        absl::StatusOr<std::optional<std::vector<std::byte>>> got = receivers[w].poll();
        // A peer that cannot be reached is the master's to find; this worker waits to be told.
        if (!got.ok() || !got->has_value()) break;
        std::vector<std::byte>& bytes = **got;
        std::uint64_t their_frame = 0;
        std::uint32_t their_round = 0;
        if (bytes.size() < kHeader) continue;
        std::memcpy(&their_frame, bytes.data(), sizeof their_frame);
        std::memcpy(&their_round, bytes.data() + sizeof their_frame, sizeof their_round);
        if (their_frame < frame || (their_frame == frame && their_round < round)) continue;
        if (their_frame != frame || their_round != round) {
          // Messages between a pair arrive in order, so a later round cannot come first.
          spdlog::error("rank {} sent round {} of frame {} during round {} of frame {}", ranks[w],
                        their_round, their_frame, round, frame);
          return std::nullopt;
        }
        incoming[w].assign(bytes.begin() + kHeader, bytes.end());
        received[w] = true;
      }
      all = all && received[w];
    }
    if (all) break;
    if (give_up_at(polls)) return std::nullopt;
    backoff.sleep();
  }
  // Sends a peer has not matched yet go on in the background: the Outbox hands them, with their
  // buffers, to the abandoned requests, reaped as they complete.
  return incoming;
}

}  // namespace shardcast::worker
