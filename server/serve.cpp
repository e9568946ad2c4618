#include "server/serve.h"

#include <pthread.h>
#include <signal.h>

#include <fmt/format.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>

#include <fstream>
#include <thread>

#include "absl/strings/ascii.h"
#include "proto/address.h"
#include "proto/convert.h"
#include "scene/text_file.h"
#include "server/render_queue.h"
#include "server/service.h"

namespace shardcast::server {
namespace {

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;
constexpr int kMaxRequestBytes = 4 << 20;  // a path of ~50k cameras
constexpr auto kShutdownGrace = std::chrono::seconds(2);

}  // namespace

int serve(const ServeOptions& options, Cluster& cluster) {
  // Signals are taken by one thread (sigwait). They must be blocked in every thread, MPI's
  // included: main() blocks them before MPI starts, and threads started from here inherit that.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  const auto refuse = [](std::string_view why) {
    spdlog::error("{}", why);
    return kExitUsage;
  };

  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (options.tls_cert.empty() != options.tls_key.empty()) {
    return refuse("--tls-cert and --tls-key go together");
  }
  if (!options.tls_cert.empty()) {
    absl::StatusOr<std::string> cert = read_text_file(options.tls_cert, "TLS certificate");
    absl::StatusOr<std::string> key = read_text_file(options.tls_key, "TLS key");
    if (!cert.ok()) return refuse(std::string(cert.status().message()));
    if (!key.ok()) return refuse(std::string(key.status().message()));
    grpc::SslServerCredentialsOptions ssl;
    ssl.pem_key_cert_pairs.push_back({*key, *cert});
    credentials = grpc::SslServerCredentials(ssl);
  } else if (!wire::is_loopback(options.listen)) {
    return refuse(fmt::format(
        "--listen {}: without --tls-cert/--tls-key the server listens on localhost only",
        options.listen));
  }
  ServiceOptions service_options;
  service_options.scene_root = options.scene_root;
  service_options.max_side = options.max_side;
  service_options.traversals = options.traversals;
  service_options.defaults = options.defaults;
  if (!options.token_file.empty()) {
    absl::StatusOr<std::string> token = read_text_file(options.token_file, "token file");
    if (!token.ok()) return refuse(std::string(token.status().message()));
    service_options.token = std::string(absl::StripAsciiWhitespace(*token));
    if (service_options.token.empty()) {
      return refuse(fmt::format("token file {} is empty", options.token_file.string()));
    }
  }

  RenderQueue queue;
  RenderService service(queue, service_options);
  service.set_world_size(cluster.world_size());
  service.set_health_source([&cluster] { return cluster.health(); });
  absl::StatusOr<std::filesystem::path> first_scene = service.resolve_scene(options.scene);
  if (!first_scene.ok()) return refuse(std::string(first_scene.status().message()));

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(options.listen, credentials, &port);
  builder.RegisterService(&service);
  builder.SetMaxSendMessageSize(wire::frame_message_bytes(options.max_side));
  builder.SetMaxReceiveMessageSize(kMaxRequestBytes);
  // Clients ping every 20 s (client/connection.cpp); the server pings too, so a client that
  // vanishes without closing its connection has its calls cancelled and its work dropped.
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 10'000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS, 20'000);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 10'000);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (!server || port == 0) {
    spdlog::error("cannot listen on {}", options.listen);
    return kExitFailure;
  }
  grpc::HealthCheckServiceInterface* health = server->GetHealthCheckService();
  health->SetServingStatus(false);
  spdlog::info("listening on {} (port {}){}", options.listen, port,
               options.tls_cert.empty() ? ": plaintext, localhost only (no --tls-cert)" : ", TLS");
  if (!options.port_file.empty()) {
    std::ofstream(options.port_file) << port << "\n";
  }

  std::thread signals([&] {
    int signal = 0;
    sigwait(&stop_signals, &signal);
    spdlog::info("{}: stopping", signal == SIGINT ? "SIGINT" : "SIGTERM");
    health->SetServingStatus(false);
    queue.stop();
    server->Shutdown(std::chrono::system_clock::now() + kShutdownGrace);
  });
  const auto stop = [&] {
    pthread_kill(signals.native_handle(), SIGTERM);
    signals.join();
    server->Wait();
  };

  absl::StatusOr<SceneSummary> opened = cluster.open(*first_scene);
  if (!opened.ok()) {
    spdlog::error("{}: {}", options.scene, std::string(opened.status().message()));
    stop();
    return kExitFailure;
  }
  service.set_scene(*opened);
  health->SetServingStatus(true);
  // NOT_SERVING while the cluster recovers from a lost worker, or where it cannot.
  cluster.on_health_change(
      [health](const ClusterHealth& h) { health->SetServingStatus(h.serving); });
  spdlog::info("serving {} ({} triangles) on {} workers", options.scene, opened->triangles,
               opened->cells.size());
  queue.run(cluster);
  cluster.on_health_change({});  // the health service goes with the server
  signals.join();
  server->Wait();
  spdlog::info("stopped");
  return 0;
}

}  // namespace shardcast::server
