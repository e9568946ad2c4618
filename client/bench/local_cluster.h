#pragma once
// A shardcast cluster on this machine for the benchmarks: mpiexec with the server as rank 0 and
// N workers, serving on 127.0.0.1 (an IP literal: c-ares leaks answering "localhost"), and a
// client connection to it once its workers have loaded. Stopping sends SIGTERM to the server
// rank, which shuts the workers down, and waits for mpiexec to end; a cluster that does not end
// in time is killed, so nothing is left running.

#include <sys/types.h>

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "client/connection.h"

namespace shardcast::bench {

struct ClusterLaunch {
  std::filesystem::path mpiexec = "mpiexec";
  std::filesystem::path server;  // shardcast-server
  std::filesystem::path worker;  // shardcast-worker
  std::filesystem::path scene_root;
  std::string scene;  // opened at start, under the root
  std::uint32_t workers = 1;
  std::vector<std::string> server_flags;  // --grid-density 4, --no-rebase, ...
  std::filesystem::path run_dir;          // the port file and server.log go here
  std::chrono::seconds load_timeout{600};
};

class LocalCluster {
 public:
  // UNAVAILABLE with the end of the server's log when it does not come up in time.
  static absl::StatusOr<std::unique_ptr<LocalCluster>> start(const ClusterLaunch& launch);
  ~LocalCluster();
  LocalCluster(const LocalCluster&) = delete;
  LocalCluster& operator=(const LocalCluster&) = delete;

  const client::Connection& connection() const { return *connection_; }
  // The last lines of server.log, for error messages.
  std::string log_tail() const;

 private:
  LocalCluster(ClusterLaunch launch, pid_t mpiexec);
  void stop();

  ClusterLaunch launch_;
  pid_t mpiexec_ = -1;
  std::optional<client::Connection> connection_;  // set once the server has a port
};

}  // namespace shardcast::bench
