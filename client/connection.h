#pragma once
// A client's connection to a shardcast server: the channel (plaintext on localhost, or TLS), the
// bearer token every call carries, gRPC statuses as absl::Status values, and the readiness wait
// (grpc.health.v1). Every client program (shardcast, shardcast-view) connects through this.
//
//   auto connection = client::Connection::open(options);  // ConnectOptions
//   auto context = connection->context(std::chrono::seconds(10));
//   grpc::Status s = connection->stub().GetStatus(context.get(), request, &reply);

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <grpcpp/grpcpp.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "shardcast/v1/shardcast.grpc.pb.h"

namespace shardcast::client {

struct ConnectOptions {
  std::string server = "localhost:50051";  // HOST:PORT
  std::filesystem::path tls_ca;      // PEM of the CA that signed the server's certificate: TLS
  std::filesystem::path token_file;  // the bearer token, sent with every call
};
// --server, --tls-ca, --token-file.
void add_connect_flags(CLI::App& app, ConnectOptions& options);

// A gRPC status as an absl::Status with the same code and message.
absl::Status to_status(const grpc::Status& status);
// "NOT_FOUND: no scene 'x' under /scenes": how programs print a server's error.
std::string describe(const absl::Status& status);

class Connection {
 public:
  // NOT_FOUND / INVALID_ARGUMENT for an unreadable CA or token file; connecting is lazy, so an
  // absent server shows on the first call (UNAVAILABLE).
  static absl::StatusOr<Connection> open(const ConnectOptions& options);

  shardcast::v1::Render::Stub& stub() const { return *stub_; }
  // A fresh context for one call: the token, and a deadline when given.
  std::unique_ptr<grpc::ClientContext> context(
      std::optional<std::chrono::milliseconds> deadline = std::nullopt) const;

  // Polls grpc.health.v1 until the server says SERVING (its workers have loaded their cells),
  // up to `timeout`. DEADLINE_EXCEEDED with the last status seen otherwise.
  absl::Status wait_until_serving(std::chrono::milliseconds timeout) const;

 private:
  std::shared_ptr<grpc::Channel> channel_;
  std::shared_ptr<shardcast::v1::Render::Stub> stub_;
  std::string token_;
};

// A frame's 8-bit picture (PNG, JPEG or raw RGBA8) as RGBA8, row 0 at the top, for display.
// INVALID_ARGUMENT for EXR frames or bytes that do not decode to width x height.
absl::StatusOr<std::vector<std::uint8_t>> decode_rgba8(const shardcast::v1::Frame& frame);

}  // namespace shardcast::client
