// shardcast-worker: a worker rank of the MPI job (ranks 1..N; rank 0 is shardcast-server). It
// takes no arguments: the master sends the scene, the cell and every frame.

#include <mpi.h>

#include <cstdlib>

#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include "worker/liveness.h"
#include "worker/transport.h"
#include "worker/worker_rank.h"

int main(int argc, char** argv) {
  const absl::Status mpi = shardcast::worker::init_mpi(argc, argv);
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  spdlog::set_default_logger(spdlog::stderr_color_mt("worker"));
  spdlog::set_pattern(fmt::format("[%H:%M:%S.%e] [worker {}] %v", rank));
  spdlog::set_level(spdlog::level::warn);
  if (!mpi.ok()) {
    // The master cannot be told in the protocol's terms: the job ends, naming the reason.
    spdlog::error("{}", std::string(mpi.message()));
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  shardcast::worker::WorkerExit exit;
  {
    // Answers the master's pings whatever the main thread is in (worker/liveness.h); it stops
    // before the process ends, as MPI must not be called during or after MPI_Finalize.
    const shardcast::worker::LivenessResponder liveness;
    exit = shardcast::worker::run_worker_rank();
  }
  shardcast::worker::end_process(exit.code, exit.finalize);
}
