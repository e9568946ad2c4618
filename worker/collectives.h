#pragma once
// The MPI side of the protocol of worker/messages.h: the byte strings its messages encode to,
// moved between ranks over MPI_COMM_WORLD (or the workers' own communicator), each exchange a
// collective every rank enters in the same order.
//
// A rank that dies takes the job with it (MPI's default error handler; mpiexec then ends every
// rank with a non-zero code), which is what a batch job and its scheduler should see.

#include <mpi.h>

#include <cstddef>
#include <span>
#include <vector>

#include "absl/status/status.h"

namespace shardcast::worker {

inline constexpr int kMasterRank = 0;

// The thread support every shardcast rank asks MPI_Init_thread for: MPI is called from one
// thread only (the master's cluster thread, a worker's main thread), beside threads of its own
// (gRPC's, the routing thread, the GL driver's) that never call it.
inline constexpr int kThreadSupport = MPI_THREAD_FUNNELED;

// MPI_Init_thread asking for kThreadSupport. FAILED_PRECONDITION naming both levels where the
// MPI library provides less; MPI is initialised either way, and must be finalised.
absl::Status init_mpi(int& argc, char**& argv);

// Waits for a nonblocking MPI operation without spinning. MPICH's blocking calls busy-poll, and
// with more ranks than cores (or a server waiting between frames) a waiting rank's polling takes
// the core a casting rank needs; polling with sleeps of 10 to 200 us gives it back, for at most
// ~0.2 ms of added latency per wait. Every collective below waits this way.
void wait_yielding(MPI_Request& request);

// Collectives on byte strings. Broadcast: the root's bytes to every rank. Gather: every rank's
// bytes to the root, in rank order (empty elsewhere).
std::vector<std::byte> broadcast_bytes(MPI_Comm comm, int root, std::vector<std::byte> bytes);
std::vector<std::vector<std::byte>> gather_bytes(MPI_Comm comm, int root,
                                                 std::span<const std::byte> bytes);
// Every rank sends outgoing[r] to rank r and gets incoming[r] from it.
std::vector<std::vector<std::byte>> all_to_all_bytes(
    MPI_Comm comm, const std::vector<std::vector<std::byte>>& outgoing);

}  // namespace shardcast::worker
