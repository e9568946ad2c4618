#pragma once
// A worker rank's life (shardcast-worker): take the setup, load its cell (from the file, by
// box, or from the master where it cannot read the file), build its GL context and kernels,
// then render its part of each frame the master asks for until it is told to shut down. Every
// failure becomes a status in the next reply, so no rank is left waiting; a frame the master
// gives up on (another worker missed its deadline) is dropped at the next wait, and the
// worker goes on with the master's next command.

namespace shardcast::worker {

// Exit codes beside 0 (shut down by the master).
inline constexpr int kExitMasterGone = 4;  // no word from the master for the setup's limit
inline constexpr int kExitDropped = 5;     // the master gave up on this worker

struct WorkerExit {
  int code = 0;
  // Whether MPI_Finalize may be called: not where a rank of the job was lost, as it would wait
  // for that rank forever.
  bool finalize = true;
};

// Runs until the master's shutdown (or drop, or silence); MPI must be initialised.
WorkerExit run_worker_rank();

}  // namespace shardcast::worker
