#pragma once
// A worker rank's life (shardcast-worker): take the setup, load its cell (from the file, by
// box, or from the master where it cannot read the file), build its GL context and kernels,
// then render its part of each frame the master asks for until it is told to shut down. Every
// failure becomes a status in the next report, so no rank is left waiting in a collective.

namespace shardcast::worker {

// Runs until the master's shutdown; MPI must be initialised. Returns the process exit code.
int run_worker_rank();

}  // namespace shardcast::worker
