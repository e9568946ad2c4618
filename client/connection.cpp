#include "client/connection.h"

#include <fmt/format.h>

#include <fstream>
#include <thread>

#include "absl/strings/ascii.h"
#include "scene/text_file.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "proto/convert.h"
#include "scene/camera.h"
#include "scene/image/image_io.h"

namespace shardcast::client {
namespace {

constexpr int kKeepaliveMs = 20'000;
constexpr int kKeepaliveTimeoutMs = 10'000;


}  // namespace

void add_connect_flags(CLI::App& app, ConnectOptions& options) {
  app.add_option("--server", options.server, "the server, HOST:PORT")->capture_default_str();
  app.add_option("--tls-ca", options.tls_ca,
                 "PEM file of the CA that signed the server's certificate (TLS)");
  app.add_option("--token-file", options.token_file, "file holding the bearer token");
}

absl::Status to_status(const grpc::Status& status) {
  return {static_cast<absl::StatusCode>(status.error_code()), status.error_message()};
}

std::string describe(const absl::Status& status) {
  return fmt::format("{}: {}", absl::StatusCodeToString(status.code()), std::string(status.message()));
}

absl::StatusOr<Connection> Connection::open(const ConnectOptions& options) {
  Connection connection;
  std::shared_ptr<grpc::ChannelCredentials> credentials = grpc::InsecureChannelCredentials();
  if (!options.tls_ca.empty()) {
    absl::StatusOr<std::string> ca = read_text_file(options.tls_ca, "TLS CA");
    if (!ca.ok()) return ca.status();
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = *ca;
    credentials = grpc::SslCredentials(ssl);
  }
  if (!options.token_file.empty()) {
    absl::StatusOr<std::string> token = read_text_file(options.token_file, "token file");
    if (!token.ok()) return token.status();
    connection.token_ = std::string(absl::StripAsciiWhitespace(*token));
    if (connection.token_.empty()) {
      return absl::InvalidArgumentError(
          fmt::format("token file {} is empty", options.token_file.string()));
    }
  }
  grpc::ChannelArguments arguments;
  arguments.SetMaxReceiveMessageSize(wire::frame_message_bytes(scene::kMaxImageSide));
  // Pings on an idle connection, so a server that vanishes without closing it (a dropped
  // network) ends a waiting stream with UNAVAILABLE instead of leaving it open forever.
  arguments.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, kKeepaliveMs);
  arguments.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, kKeepaliveTimeoutMs);
  arguments.SetInt(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  connection.channel_ = grpc::CreateCustomChannel(options.server, credentials, arguments);
  connection.stub_ = shardcast::v1::Render::NewStub(connection.channel_);
  return connection;
}

std::unique_ptr<grpc::ClientContext> Connection::context(
    std::optional<std::chrono::milliseconds> deadline) const {
  auto context = std::make_unique<grpc::ClientContext>();
  if (!token_.empty()) context->AddMetadata("authorization", "Bearer " + token_);
  if (deadline) context->set_deadline(std::chrono::system_clock::now() + *deadline);
  return context;
}

absl::Status Connection::wait_until_serving(std::chrono::milliseconds timeout) const {
  auto health = grpc::health::v1::Health::NewStub(channel_);
  const auto give_up = std::chrono::steady_clock::now() + timeout;
  absl::Status last = absl::UnavailableError("no answer yet");
  while (std::chrono::steady_clock::now() < give_up) {
    std::unique_ptr<grpc::ClientContext> call = context(std::chrono::milliseconds(1000));
    grpc::health::v1::HealthCheckRequest request;
    grpc::health::v1::HealthCheckResponse response;
    const grpc::Status status = health->Check(call.get(), request, &response);
    if (status.ok() && response.status() == grpc::health::v1::HealthCheckResponse::SERVING) {
      return absl::OkStatus();
    }
    last = status.ok() ? absl::UnavailableError(fmt::format(
                             "health: {}", grpc::health::v1::HealthCheckResponse::ServingStatus_Name(
                                               response.status())))
                       : to_status(status);
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
  return absl::DeadlineExceededError(
      fmt::format("the server is not serving after {} ms ({})", timeout.count(), describe(last)));
}

absl::StatusOr<std::vector<std::uint8_t>> decode_rgba8(const shardcast::v1::Frame& frame) {
  const std::size_t pixels = std::size_t{frame.width()} * frame.height();
  const auto& data = frame.data();
  const std::span<const std::uint8_t> bytes(reinterpret_cast<const std::uint8_t*>(data.data()),
                                            data.size());
  switch (frame.format().encoding()) {
    case shardcast::v1::ENCODING_RAW_RGBA8:
      if (bytes.size() != 4 * pixels) {
        return absl::InvalidArgumentError(fmt::format(
            "a raw {}x{} frame has {} bytes, not {}", frame.width(), frame.height(), bytes.size(),
            4 * pixels));
      }
      return std::vector<std::uint8_t>(bytes.begin(), bytes.end());
    case shardcast::v1::ENCODING_PNG:
    case shardcast::v1::ENCODING_JPEG: {
      absl::StatusOr<scene::Rgb8Image> image = scene::decode_rgb8(
          bytes, frame.format().encoding() == shardcast::v1::ENCODING_PNG ? "png" : "jpg");
      if (!image.ok()) return image.status();
      if (image->width != frame.width() || image->height != frame.height()) {
        return absl::InvalidArgumentError(fmt::format("the image is {}x{}, the frame {}x{}",
                                                      image->width, image->height, frame.width(),
                                                      frame.height()));
      }
      return scene::to_rgba8(*image);
    }
    default:
      return absl::InvalidArgumentError(
          fmt::format("a {} frame has no 8-bit picture",
                      shardcast::v1::Encoding_Name(frame.format().encoding())));
  }
}

}  // namespace shardcast::client
