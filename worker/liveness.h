#pragma once
// Whether a rank is there, told apart from whether it is quick. A deadline says when a step
// should have ended; it cannot say why it has not: a worker under load, in a driver's first
// shader compile or a page-cache miss is as late as a dead one. So every worker rank runs a
// thread of its own that does nothing but answer the master's pings (Tag::kPing, Tag::kPong),
// whatever its main thread is in: a load, a kernel compile, a long cast. The master pings
// every rank it waits on, a few times a second, from inside its waits:
//  - a rank that answers is alive, however late its reply: it is reported late, with how late
//    and what its main thread is doing, and waited for;
//  - a rank that has left a ping unanswered for the silence limit is lost: its process is gone
//    (SIGKILL, a crash), frozen (SIGSTOP, a driver that hangs the process) or cut off;
//  - a rank that answers, but whose main thread has been inside one step of work (not a wait)
//    for the hang limit without finishing it, is lost too: a driver that hangs its GL thread
//    alone.
// The pongs carry the main thread's activity, so the master also tells a worker waiting on a
// lost peer (innocent) from one stuck in its own work.
//
// The responder calls MPI beside the main thread: the ranks ask for MPI_THREAD_MULTIPLE
// (transport.h, kThreadSupport).

#include <mpi.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <deque>
#include <list>
#include <map>
#include <optional>
#include <span>
#include <string>
#include <thread>
#include <vector>

namespace shardcast::worker {

// What a worker's main thread is doing.
enum class Activity : std::uint8_t {
  kIdle = 0,     // waiting for the master's next command
  kWorking = 1,  // inside a step: a read, an upload, a compile, a cast
  kWaiting = 2,  // inside a step, waiting on a message (the master's or a peer's)
};
std::string_view activity_name(Activity activity);

// A worker's answer to ping `ping`: its main thread's activity, and for how long it has been in
// it.
struct Pong {
  std::uint64_t ping = 0;
  Activity activity = Activity::kIdle;
  double in_activity_s = 0.0;
};

// --- The worker's side. ---

// The main thread's activity, as the responder reports it (set by transport.cpp's waits).
void set_activity(Activity activity);

// Sets the activity for its lifetime, and back to kWorking after.
class ActivityScope {
 public:
  explicit ActivityScope(Activity activity) { set_activity(activity); }
  ~ActivityScope() { set_activity(Activity::kWorking); }
  ActivityScope(const ActivityScope&) = delete;
  ActivityScope& operator=(const ActivityScope&) = delete;
};

// The thread that answers the master's pings, from construction to destruction (which must come
// before MPI_Finalize). Its polls sleep 2 ms between probes: an answer comes within a few ms,
// for well under 1 % of a core.
class LivenessResponder {
 public:
  LivenessResponder();
  ~LivenessResponder();
  LivenessResponder(const LivenessResponder&) = delete;
  LivenessResponder& operator=(const LivenessResponder&) = delete;

  // When the last ping came, as a steady-clock count (0 before any): the master is alive.
  static std::chrono::steady_clock::time_point last_ping();

 private:
  void run();
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

// --- The master's side. ---

// What the master knows of each rank's liveness. Single-threaded: the master's cluster thread
// polls it from every wait.
struct LivenessLimits {
  std::chrono::duration<double> silence{2.0};  // an unanswered ping this old: lost
  std::chrono::duration<double> hang{60.0};    // one step of work this long: hung
  std::chrono::duration<double> ping_every{0.25};
};

class LivenessMonitor {
 public:
  using Limits = LivenessLimits;
  explicit LivenessMonitor(Limits limits = {});
  ~LivenessMonitor();  // pings still in flight are left to MPI with their buffers
  LivenessMonitor(const LivenessMonitor&) = delete;
  LivenessMonitor& operator=(const LivenessMonitor&) = delete;
  void set_limits(Limits limits) { limits_ = limits; }

  // Pings each of `ranks` not pinged for ping_every, and takes in the pongs that came (from
  // any rank). Cheap: call it from every wait. Silence is counted only while the master
  // listens: a spell between two polls longer than ping_every (the master busy elsewhere, or
  // itself starved of a core) is not held against the ranks.
  void poll(std::span<const int> ranks);
  // Why `rank` is lost, where it has left a ping unanswered past the silence limit (its process
  // gone, stopped or cut off); nullopt while it answers. (Whether one that answers is hung
  // depends on the wait: collect_replies judges it from last_pong.)
  std::optional<std::string> silent(int rank) const;
  // Its last answer, and how many seconds ago it came; nullopt before any.
  std::optional<Pong> last_pong(int rank) const;
  double seconds_since_pong(int rank) const;
  const Limits& limits() const { return limits_; }

 private:
  using Clock = std::chrono::steady_clock;
  struct RankState {
    std::uint64_t last_ping = 0;
    // The pings not answered yet, and when each went, oldest first.
    std::deque<std::pair<std::uint64_t, Clock::time_point>> unanswered;
    Clock::time_point last_sent{};
    std::optional<Pong> pong;
    Clock::time_point pong_at{};
  };
  struct PendingPing {
    MPI_Request request = MPI_REQUEST_NULL;
    std::uint64_t sequence = 0;  // the buffer MPI reads
  };
  void receive_pongs();
  Limits limits_;
  std::map<int, RankState> ranks_;
  Clock::time_point last_poll_{};
  std::list<PendingPing> sends_;  // a list: MPI holds each buffer's address until it completes
};

}  // namespace shardcast::worker
