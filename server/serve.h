#pragma once
// shardcast-server's service mode: the gRPC front end on rank 0. It listens (NOT_SERVING on
// grpc.health.v1 until the workers have loaded the first scene), then drives the cluster from
// this thread until SIGINT or SIGTERM, when it stops taking calls, tells the workers to exit and
// returns.

#include <cstdint>
#include <filesystem>
#include <string>

#include "server/master.h"
#include "shardcast/v1/shardcast.pb.h"

namespace shardcast::server {

struct ServeOptions {
  std::string listen = "localhost:50051";  // HOST:PORT; port 0 picks a free one
  std::filesystem::path port_file;         // gets the bound port once listening
  std::filesystem::path scene_root;
  std::string scene;  // the scene opened at start, relative to the root
  std::filesystem::path tls_cert, tls_key;  // both or neither
  std::filesystem::path token_file;
  std::uint32_t max_side = 2048;
  ClusterOptions cluster;  // the budget, traversals and warmed kernels of every scene
  shardcast::v1::RenderSettings defaults;
};

// The exit code: 0 after a signal, 1 when the server or the first scene fails, 2 for options
// it refuses (a non-local address without TLS, unreadable TLS or token files).
int serve(const ServeOptions& options);

}  // namespace shardcast::server
