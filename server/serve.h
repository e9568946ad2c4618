#pragma once
// shardcast-server's service mode: the gRPC front end on rank 0. It listens (NOT_SERVING on
// grpc.health.v1 until the workers have loaded the first scene), then drives the cluster from
// this thread until SIGINT or SIGTERM, when it stops taking calls and returns, for its caller to
// shut the cluster down. It knows the cluster only by its interface (server/cluster.h): no MPI
// here.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "server/cluster.h"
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
  std::vector<scene::Traversal> traversals = scene::kGridTraversals;  // those served
  shardcast::v1::RenderSettings defaults;
};

// Serves `cluster` until a signal, on this thread: it must be the thread that may drive the
// cluster. The exit code: 0 after a signal, 1 when the server or the first scene fails, 2 for
// options it refuses (a non-local address without TLS, unreadable TLS or token files). Every
// return leaves `cluster` to its owner, who shuts it down.
int serve(const ServeOptions& options, Cluster& cluster);

}  // namespace shardcast::server
