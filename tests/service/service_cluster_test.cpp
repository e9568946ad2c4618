// The service end to end: a real mpiexec cluster on localhost (a master serving gRPC and its
// workers on llvmpipe), driven through the shardcast client. A frame through the service equals
// shardcast-render's for the same camera (primid, bit for bit), also after OpenScene switches
// scenes; the orbit path writes its frames and timings; health and reflection answer generic
// tools; bad requests get their codes; a client killed mid-stream leaves the server serving; and
// SIGTERM stops every rank.

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <thread>

#include "client/connection.h"
#include "grpc/reflection/v1alpha/reflection_probe.grpc.pb.h"
#include "scene/image/image_io.h"
#include "tests/support/mpiexec.h"
#include "tests/support/process.h"

namespace {

using shardcast::testing::Process;
using shardcast::testing::ProcessRun;
using shardcast::testing::scratch;
using shardcast::testing::words;
using namespace std::chrono_literals;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

// One server under mpiexec for the whole suite (starting a cluster costs seconds): ctest runs
// this binary as one test, so every case meets the same cluster, in the order written.
class ServiceCluster : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = scratch("service_cluster");
    root_ = dir_ / "scenes";
    std::filesystem::create_directories(root_ / "hard");
    std::filesystem::copy_file(kScenesDir / "bunny.ply", root_ / "bunny.ply");
    std::filesystem::copy_file(kScenesDir / "hard" / "stadium.ply", root_ / "hard" / "stadium.ply");
    port_file_ = dir_ / "port";
    cluster_ = new Process(
        {.argv = shardcast::testing::mpiexec_line(
             {"--listen", "localhost:0", "--port-file", port_file_.string(), "--scene-root",
              root_.string(), "--scene", "bunny.ply", "--max-side", "1024"},
             2),
         .stderr_path = dir_ / "server.log"});
    ASSERT_TRUE(cluster_->started());
    const auto give_up = std::chrono::steady_clock::now() + 120s;
    while (port_ == 0) {
      const std::string text = shardcast::testing::read_text(port_file_);
      if (text.find('\n') != std::string::npos) port_ = std::stoi(text);
      ASSERT_TRUE(cluster_->running()) << "the cluster ended before listening: " << log();
      ASSERT_LT(std::chrono::steady_clock::now(), give_up) << "no port file: " << log();
      std::this_thread::sleep_for(20ms);
    }
    const ProcessRun ready = client("status --wait 300");
    ASSERT_EQ(ready.exit_code, 0) << ready.err << log();
  }
  static void TearDownTestSuite() {
    stop_server();
    delete cluster_;  // ends whatever of the job is left
    cluster_ = nullptr;
  }

  // SIGTERM to the server rank: it stops serving, tells the workers to exit, and mpiexec ends
  // with 0 once every rank has.
  static bool stop_server() {
    if (cluster_ == nullptr || !cluster_->running()) return false;
    const std::vector<pid_t> servers =
        shardcast::testing::descendants_running(cluster_->pid(), SHARDCAST_SERVER);
    if (servers.size() != 1 || kill(servers[0], SIGTERM) != 0) return false;
    return cluster_->wait_for(60s) && cluster_->exit_code() == 0 &&
           shardcast::testing::descendants_running(cluster_->pid(), SHARDCAST_WORKER).empty();
  }

  static std::string log() { return shardcast::testing::read_text(dir_ / "server.log"); }
  // An IP literal, not "localhost": Debian's c-ares 1.18 leaks 10 bytes answering "localhost"
  // from /etc/hosts (c-ares issue 439), which fails the sanitizer build's clients at exit.
  static std::string server() { return fmt::format("127.0.0.1:{}", port_); }
  static std::vector<std::string> client_command(const std::string& arguments) {
    return words(fmt::format("{} --server {} {}", SHARDCAST_CLIENT, server(), arguments));
  }
  static ProcessRun client(const std::string& arguments, std::chrono::seconds timeout = 300s) {
    return shardcast::testing::run(client_command(arguments), timeout);
  }

  static inline std::filesystem::path dir_, root_, port_file_;
  static inline int port_ = 0;
  static inline Process* cluster_ = nullptr;
};

std::vector<std::uint32_t> primids(const std::filesystem::path& exr) {
  absl::StatusOr<shardcast::scene::Frame> frame = shardcast::scene::read_exr(exr);
  EXPECT_TRUE(frame.ok()) << frame.status();
  return frame.ok() ? frame->primid : std::vector<std::uint32_t>{};
}

TEST_F(ServiceCluster, ServesWhenTheWorkersHaveLoaded) {
  const ProcessRun status = client("status --wait 120");
  ASSERT_EQ(status.exit_code, 0) << status.err << log();
  EXPECT_NE(status.out.find("ranks          3 (a master and 2 workers)"), std::string::npos)
      << status.out;
  EXPECT_NE(status.out.find("llvmpipe"), std::string::npos) << status.out;
  EXPECT_NE(log().find("plaintext, localhost only"), std::string::npos);
}

TEST_F(ServiceCluster, AFrameEqualsShardcastRendersForTheSameCamera) {
  ASSERT_EQ(client("status --wait 120").exit_code, 0);
  for (const std::string scene : {"bunny.ply", "hard/stadium.ply", "bunny.ply"}) {
    const ProcessRun info = client(fmt::format("info --scene {}", scene));
    ASSERT_EQ(info.exit_code, 0) << info.err;
    EXPECT_NE(info.out.find("| 1 | 2 |"), std::string::npos) << info.out;
    const std::filesystem::path out = scratch("through_service");
    const std::filesystem::path reference = scratch("reference");
    const std::string camera = "--view 7 --width 80 --height 60";
    const ProcessRun through = client(fmt::format("render {} --out {}", camera, out.string()));
    ASSERT_EQ(through.exit_code, 0) << through.err;
    const ProcessRun alone = shardcast::testing::run(
        words(fmt::format("{} {} {} --traversal eacd --out {}", SHARDCAST_RENDER,
                          (root_ / scene).string(), camera, reference.string())),
        300s);
    ASSERT_EQ(alone.exit_code, 0) << alone.err;
    const std::vector<std::uint32_t> served = primids(out / "view_07.exr");
    ASSERT_EQ(served.size(), 80u * 60u);
    EXPECT_EQ(served, primids(reference / "view_07.exr")) << scene;
    EXPECT_TRUE(std::filesystem::exists(out / "view_07.png"));
  }
}

TEST_F(ServiceCluster, TheOrbitPathWritesNumberedFramesAndTimings) {
  const std::filesystem::path out = scratch("orbit");
  const ProcessRun path = client(fmt::format("path --orbit --width 32 --height 32 --out {}", out.string()));
  ASSERT_EQ(path.exit_code, 0) << path.err;
  for (int k = 0; k < 36; ++k) {
    EXPECT_TRUE(std::filesystem::exists(out / fmt::format("view_{:02d}.png", k))) << k;
    EXPECT_TRUE(std::filesystem::exists(out / fmt::format("view_{:02d}.exr", k))) << k;
  }
  std::ifstream timings(out / "timings.csv");
  int lines = 0;
  for (std::string line; std::getline(timings, line);) ++lines;
  EXPECT_EQ(lines, 37);
  EXPECT_NE(path.err.find("36/36"), std::string::npos) << "no progress bar";
}

// `shardcast bench --motion`: with a frame-time target no frame meets, the moving camera's
// frames come reduced, each rest brings the full frame of the last update, and the reduced
// frames, stretched, resemble the full ones without being them.
TEST_F(ServiceCluster, TheMotionBenchSeesReducedFramesWhileMovingAndTheFullOneAtRest) {
  const ProcessRun run = client(
      "bench --motion --width 160 --height 120 --moves 2 --move-s 1 --rate 30 --target-ms 1 "
      "--psnr-samples 3 --json");
  ASSERT_EQ(run.exit_code, 0) << run.err << log();
  const nlohmann::json result = nlohmann::json::parse(run.out, nullptr, false);
  ASSERT_FALSE(result.is_discarded()) << run.out;
  EXPECT_EQ(result["moves"], 2);
  EXPECT_EQ(result["full_frames"], 2) << "a rest without its full frame";
  EXPECT_GT(result["full_after_last_p50_ms"].get<double>(), 0.0);
  EXPECT_GT(result["moving_frames"].get<double>(), 2.0);
  EXPECT_GT(result["reduction_p50"].get<double>(), 1.0) << run.out;
  EXPECT_LE(result["reduction_max"].get<double>(), 8.0) << run.out;
  // A uniform choice of 3 among the reduced frames (fewer only where fewer came: under the
  // sanitizers a second of moving brings a few).
  EXPECT_GE(result["psnr_samples"].get<int>(), 1);
  EXPECT_LE(result["psnr_samples"].get<int>(), 3);
  EXPECT_GT(result["psnr_min_db"].get<double>(), 10.0) << run.out;
  EXPECT_LT(result["psnr_p50_db"].get<double>(), 99.0) << "reduced frames equal to full ones";
}

TEST_F(ServiceCluster, HealthAndReflectionAnswerGenericTools) {
  absl::StatusOr<shardcast::client::Connection> connection =
      shardcast::client::Connection::open({.server = server(), .tls_ca = {}, .token_file = {}});
  ASSERT_TRUE(connection.ok());
  EXPECT_TRUE(connection->wait_until_serving(std::chrono::seconds(120)).ok());

  auto channel = grpc::CreateChannel(server(), grpc::InsecureChannelCredentials());
  auto reflection = grpc::reflection::v1alpha::ServerReflection::NewStub(channel);
  grpc::ClientContext context;
  auto stream = reflection->ServerReflectionInfo(&context);
  grpc::reflection::v1alpha::ServerReflectionRequest request;
  request.set_list_services("");
  ASSERT_TRUE(stream->Write(request));
  stream->WritesDone();
  grpc::reflection::v1alpha::ServerReflectionResponse response;
  ASSERT_TRUE(stream->Read(&response));
  std::vector<std::string> services;
  for (const auto& service : response.list_services_response().service()) {
    services.push_back(service.name());
  }
  EXPECT_NE(std::find(services.begin(), services.end(), "shardcast.v1.Render"), services.end());
  EXPECT_NE(std::find(services.begin(), services.end(), "grpc.health.v1.Health"), services.end());
  while (stream->Read(&response)) {
  }
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(ServiceCluster, BadRequestsGetTheirCodes) {
  const ProcessRun outside = client("info --scene ../../etc/passwd");
  EXPECT_EQ(outside.exit_code, 2);
  EXPECT_NE(outside.err.find("NOT_FOUND"), std::string::npos) << outside.err;
  const ProcessRun huge = client("render --view 0 --width 2000 --height 100");
  EXPECT_EQ(huge.exit_code, 2);
  EXPECT_NE(huge.err.find("INVALID_ARGUMENT"), std::string::npos) << huge.err;
  EXPECT_NE(huge.err.find("cap of 1024"), std::string::npos) << huge.err;
  const ProcessRun bad_traversal = client("render --view 0 --width 8 --height 8 --traversal kdtree");
  EXPECT_EQ(bad_traversal.exit_code, 2);
  EXPECT_NE(bad_traversal.err.find("--traversal kdtree"), std::string::npos) << bad_traversal.err;
  // A file under the root that is not a scene: the open scene stays open.
  std::ofstream(root_ / "broken.ply") << "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n";
  const ProcessRun broken = client("info --scene broken.ply");
  EXPECT_NE(broken.exit_code, 0);
  EXPECT_NE(broken.err.find("broken.ply"), std::string::npos) << broken.err;
  EXPECT_EQ(client("render --view 1 --width 16 --height 16").exit_code, 0);
  const ProcessRun nowhere =
      shardcast::testing::run({SHARDCAST_CLIENT, "--server", "127.0.0.1:1", "status"}, 60s);
  EXPECT_EQ(nowhere.exit_code, 1);
  EXPECT_NE(nowhere.err.find("UNAVAILABLE"), std::string::npos) << nowhere.err;
}

TEST_F(ServiceCluster, AClientKilledMidStreamLeavesTheServerServing) {
  const std::filesystem::path out = scratch("killed");
  // SIGKILL a path client after its first frames, then the server serves the next client.
  Process path({.argv = client_command(
                    fmt::format("path --orbit --width 96 --height 96 --out {}", out.string())),
                .stderr_path = out / "client.log"});
  ASSERT_TRUE(path.started());
  const auto give_up = std::chrono::steady_clock::now() + 120s;
  while (!std::filesystem::exists(out / "view_01.png") && path.running() &&
         std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(20ms);
  }
  ASSERT_TRUE(path.running()) << "the path ended before it was killed: "
                              << shardcast::testing::read_text(out / "client.log");
  path.signal_group(SIGKILL);
  ASSERT_TRUE(path.wait_for(10s));
  EXPECT_FALSE(std::filesystem::exists(out / "view_35.png"));
  const ProcessRun after = client("render --view 2 --width 24 --height 24");
  EXPECT_EQ(after.exit_code, 0) << after.err;
  // The server sees the client's end when its connection closes: wait for that, not a while.
  ProcessRun status;
  for (int i = 0; i < 500; ++i) {
    status = client("status");
    if (status.out.find("active streams 0") != std::string::npos) break;
    std::this_thread::sleep_for(20ms);
  }
  EXPECT_NE(status.out.find("active streams 0"), std::string::npos) << status.out;
}

// Last (gtest runs a fixture's tests in order): the server stops on SIGTERM, every rank exits.
TEST_F(ServiceCluster, SigtermStopsEveryRank) {
  EXPECT_TRUE(stop_server()) << log();
  EXPECT_NE(log().find("SIGTERM: stopping"), std::string::npos) << log();
  EXPECT_NE(log().find("stopped"), std::string::npos) << log();
}

TEST(ServiceRefusals, APublicAddressWithoutTlsIsRefused) {
  const std::filesystem::path dir = scratch("public");
  const ProcessRun r = shardcast::testing::run(
      shardcast::testing::mpiexec_line(
          {"--listen", "0.0.0.0:0", "--scene-root", kScenesDir.string(), "--scene", "bunny.ply"},
          1),
      120s);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("localhost only"), std::string::npos) << r.err;
  const ProcessRun missing = shardcast::testing::run(
      shardcast::testing::mpiexec_line(
          {"--scene-root", kScenesDir.string(), "--scene", "nope.ply"}, 1),
      120s);
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.err.find("no scene \"nope.ply\""), std::string::npos) << missing.err;
}

}  // namespace
