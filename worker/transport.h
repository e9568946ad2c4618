#pragma once
// How the ranks talk: point-to-point messages on MPI_COMM_WORLD, every wait bounded. There are
// no collectives: a collective waits for every rank, so one stalled rank would hang the others
// and no rank could say which one it waits for. The master's waits end at a deadline and name
// the ranks that missed it (server/master.h drops them and re-plans on the rest); a worker's
// waits end when the master has sent it a command meanwhile (the frame it waits in was given
// up) or has been silent for too long (the master is gone).
//
// What survives a lost rank is MPICH's: with `mpiexec -disable-auto-cleanup` and each rank
// under its own hydra proxy, the others go on and point-to-point between them keeps working
// (README, "What survives failures"). Errors are returned, not fatal (init_mpi sets
// MPI_ERRORS_RETURN).

#include <mpi.h>

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace shardcast::worker {

class LivenessMonitor;

inline constexpr int kMasterRank = 0;

// The thread support every shardcast rank asks MPI_Init_thread for: a worker's liveness thread
// answers the master's pings while its main thread is busy in MPI or elsewhere
// (worker/liveness.h). Other threads (gRPC's, the routing thread, the GL driver's) never call
// MPI, and on the master only the cluster thread does.
inline constexpr int kThreadSupport = MPI_THREAD_MULTIPLE;

// MPI_Init_thread asking for kThreadSupport, and errors returned on MPI_COMM_WORLD.
// FAILED_PRECONDITION naming both levels where the MPI library provides less; MPI is
// initialised either way, and must be finalised.
absl::Status init_mpi(int& argc, char**& argv);

// Ends the process with `code`, and with it this rank's part in the job. With `world_intact`
// (every rank of the job is still in it and ends so too) the ranks end together, as
// MPI_Finalize would end them; without, the process ends at once, as MPI_Finalize would wait
// forever for the rank that was lost.
//
// MPICH before 4.2 with UCX (Debian 12 has 4.0.2) can hang in MPI_Finalize on any transport
// that needs the peer to close an endpoint, TCP among them: each rank closes its endpoints,
// then waits in the PMI barrier, where it no longer answers the closes of ranks still closing
// theirs (openucx/ucx#8738; MPICH removed that barrier in pmodels/mpich#6596). A hello world
// over TCP hung in 4 to 7 runs of 10. With that library and PMI-1 on PMI_FD (hydra's), the
// ranks end through the process manager instead: a PMI barrier, where every rank has stopped
// sending, then PMI's finalize, so that hydra counts this rank's end as a clean one (a rank
// gone without it is an abort, and hydra kills the job's others), and no endpoint is closed:
// the kernel closes the sockets. Elsewhere MPI_Finalize.
[[noreturn]] void end_process(int code, bool world_intact);

// Ends every rank of the job, this one with `code`: MPI_Abort on MPI_COMM_WORLD, which hydra
// answers by SIGKILLing every rank's process group, a stopped or hung one included, and
// mpiexec exits with `code` (measured here within 10 ms, on one host and over TCP, under
// -disable-auto-cleanup, where a rank's plain exit leaves mpiexec waiting for a stopped rank
// forever). For the master of a job that lost ranks, once its results are written.
[[noreturn]] void abort_job(int code);

// The kinds of message, as MPI tags. Between a pair of ranks, messages of one tag arrive in the
// order they were sent (MPI's non-overtaking rule), which the protocol relies on.
enum class Tag : int {
  kCommand = 1,    // master -> worker: a command, or the setup that follows kOpen
  kReply = 2,      // worker -> master: what a command asked for, after the command's sequence
  kPart = 3,       // master -> worker: a mesh part, for a worker that cannot read the file
  kExchange = 4,   // worker -> worker: a round's passed rays
  kHeartbeat = 5,  // master -> worker: the master is alive, though it has nothing to send
  kPing = 6,       // master -> a worker's liveness thread: are you there?
  kPong = 7,       // a worker's liveness thread -> master: yes, and what my main thread does
};

using Deadline = std::chrono::steady_clock::time_point;

// Sends in flight, each buffer kept until its send completes. A send given up on (its receiver
// stopped) stays pending here rather than leave MPI a freed buffer.
class Outbox {
 public:
  Outbox() = default;
  Outbox(const Outbox&) = delete;
  Outbox& operator=(const Outbox&) = delete;
  ~Outbox();  // what is still pending is handed to the process's abandoned requests

  void send(int rank, Tag tag, std::vector<std::byte> bytes);
  // Waits until every send has completed or `deadline` passed, calling `while_waiting` about
  // once a second; the ranks of the sends still pending (each once), or whose send failed.
  // With `liveness`, a receiver that is alive is waited for past the deadline, and only those
  // it takes for lost (or whose send failed) are returned.
  std::vector<int> wait(Deadline deadline, const std::function<void()>& while_waiting = {},
                        LivenessMonitor* liveness = nullptr);

 private:
  struct Pending {
    int rank = 0;
    MPI_Request request = MPI_REQUEST_NULL;
    std::vector<std::byte> bytes;
    bool failed = false;
  };
  std::vector<Pending> pending_;
};

// The replies of the master's `ranks` to command `sequence`: `per_rank` messages each
// (Tag::kReply, each starting with the sequence; older ones are dropped). The wait goes on
// until every rank has replied in full or is `lost`: silent, hung (`liveness`, with a hang
// limit of at least 4 deadlines), or its receive failed. A rank alive past `deadline_s` is
// waited for (and logged once as overdue, with what its main thread does). Where every rank
// still owed a reply is alive but waiting on a message past the hang limit (none of them is
// working: a protocol fault, not a loss), they are `stuck` and the wait ends.
struct Replies {
  std::vector<std::vector<std::vector<std::byte>>> payloads;  // by position in `ranks`
  std::vector<double> reply_s;  // by position: seconds from the start to its last reply
  std::vector<int> lost;
  std::vector<std::string> lost_why;  // by position in `lost`
  std::vector<int> stuck;
  bool complete() const { return lost.empty() && stuck.empty(); }
};
// Which ranks a wait watches for silence: every rank of the step (the others may wait on the
// messages of those that have replied), or only those still owing a reply (a reply is their
// last word: they are leaving).
enum class Watch { kEveryRank, kOwedOnly };
Replies collect_replies(std::span<const int> ranks, std::uint64_t sequence, int per_rank,
                        double deadline_s, LivenessMonitor& liveness,
                        const std::function<void()>& while_waiting = {},
                        Watch watch = Watch::kEveryRank);

// A heartbeat to each of `ranks`: small, never waited for.
void send_heartbeats(std::span<const int> ranks);

// The message a command reply carries: the command's sequence, then `payload`.
std::vector<std::byte> with_sequence(std::uint64_t sequence, std::span<const std::byte> payload);

// --- The worker's side. ---

// How a worker's wait ended: done, or given up because the master has a command waiting for
// this worker (or has been silent longer than the limit set by set_master_silence_limit).
enum class WaitEnd { kDone, kGivenUp };

// How long a worker waits without a word from the master (a command or a heartbeat) before it
// takes the master for gone.
void set_master_silence_limit(std::chrono::duration<double> limit);
bool master_silent_too_long();

// Waits for a worker's request without spinning: MPICH's blocking calls busy-poll, and with more
// ranks than cores a waiting rank's polling takes the core a casting rank needs; polling with
// sleeps of 10 to 200 us gives it back, for at most ~0.2 ms of added latency per wait.
WaitEnd wait_for_request(MPI_Request& request, std::vector<std::byte> buffer = {});

// The master's next Tag::kCommand message for this worker; nullopt when the master has been
// silent too long.
std::optional<std::vector<std::byte>> receive_command();
// A Tag::kPart message from the master; nullopt where the wait was given up.
std::optional<std::vector<std::byte>> receive_part();
// Sends a reply to the master; kGivenUp where the master moved on first.
WaitEnd send_reply(std::uint64_t sequence, std::span<const std::byte> payload);

// One round of frame `frame` between the workers `ranks` (this one is ranks[self]): outgoing[w]
// to worker w, and what each sent this one (outgoing[self] as it is). Messages of earlier rounds
// and frames, left over from a frame given up, are dropped. nullopt where the wait was given up.
std::optional<std::vector<std::vector<std::byte>>> exchange_round(
    std::span<const int> ranks, std::size_t self, std::uint64_t frame, std::uint32_t round,
    std::vector<std::vector<std::byte>> outgoing);

}  // namespace shardcast::worker
