// The service end to end: a real mpiexec cluster on localhost (a master serving gRPC and its
// workers on llvmpipe), driven through the shardcast client. A frame through the service equals
// shardcast-render's for the same camera (primid, bit for bit), also after OpenScene switches
// scenes; the orbit path writes its frames and timings; health and reflection answer generic
// tools; bad requests get their codes; a client killed mid-stream leaves the server serving; and
// SIGTERM stops every rank.

#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>
#include <signal.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <thread>

#include "client/connection.h"
#include "grpc/reflection/v1alpha/reflection_probe.grpc.pb.h"
#include "scene/image/image_io.h"
#include "tests/support/job.h"

namespace {

using shardcast::testing::JobRun;
using shardcast::testing::scratch;
using shardcast::testing::shell;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

// One server under mpiexec for the whole suite (starting a cluster costs seconds).
class ServiceCluster : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = scratch("service_cluster");
    root_ = dir_ / "scenes";
    std::filesystem::create_directories(root_ / "hard");
    std::filesystem::copy_file(kScenesDir / "bunny.ply", root_ / "bunny.ply");
    std::filesystem::copy_file(kScenesDir / "hard" / "stadium.ply", root_ / "hard" / "stadium.ply");
    port_file_ = dir_ / "port";
    const std::string command = fmt::format(
        "timeout -k 10 600 mpiexec -n 1 {} --listen localhost:0 --port-file {} --scene-root {} "
        "--scene bunny.ply --max-side 1024 : -n 2 {} >{} 2>&1 &",
        SHARDCAST_SERVER, port_file_.string(), root_.string(), SHARDCAST_WORKER,
        (dir_ / "server.log").string());
    ASSERT_EQ(std::system(command.c_str()), 0);
    for (int i = 0; i < 600 && !std::filesystem::exists(port_file_); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    std::ifstream(port_file_) >> port_;
    ASSERT_GT(port_, 0) << log();
    // ctest runs each test in a process of its own: every one starts once the workers serve.
    const JobRun ready = client("status --wait 300");
    ASSERT_EQ(ready.exit_code, 0) << ready.err << log();
  }
  static void TearDownTestSuite() { stop_server(); }

  // SIGTERM to the server rank: it stops serving, tells the workers to exit, and mpiexec ends.
  static int stop_server() {
    if (stopped_) return 0;
    stopped_ = true;
    // Only the server's own process: mpiexec's command line names the server and the port file
    // too, but starts with mpiexec.
    const JobRun kill = shell(
        fmt::format("pkill -TERM -f '^{} .*{}'", SHARDCAST_SERVER, port_file_.string()), 10);
    // mpiexec ends when every rank has: wait for it (and fail on stragglers).
    const JobRun gone = shell(
        // "[m]piexec": the pattern must not match this shell's own command line.
        fmt::format("sh -c 'for i in $(seq 100); do pgrep -f \"[m]piexec.*{}\" >/dev/null || "
                    "exit 0; sleep 0.2; done; exit 1'",
                    port_file_.string()),
        30);
    return kill.exit_code == 0 && gone.exit_code == 0 ? 0 : 1;
  }

  static std::string log() {
    std::ifstream in(dir_ / "server.log");
    return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  }
  // An IP literal, not "localhost": Debian's c-ares 1.18 leaks 10 bytes answering "localhost"
  // from /etc/hosts (c-ares issue 439), which fails the sanitizer build's clients at exit.
  static std::string server() { return fmt::format("127.0.0.1:{}", port_); }
  static JobRun client(const std::string& arguments, int timeout_s = 300) {
    return shell(fmt::format("{} --server {} {}", SHARDCAST_CLIENT, server(), arguments),
                 timeout_s);
  }

  static inline std::filesystem::path dir_, root_, port_file_;
  static inline int port_ = 0;
  static inline bool stopped_ = false;
};

std::vector<std::uint32_t> primids(const std::filesystem::path& exr) {
  absl::StatusOr<shardcast::scene::Frame> frame = shardcast::scene::read_exr(exr);
  EXPECT_TRUE(frame.ok()) << frame.status();
  return frame.ok() ? frame->primid : std::vector<std::uint32_t>{};
}

TEST_F(ServiceCluster, ServesWhenTheWorkersHaveLoaded) {
  const JobRun status = client("status --wait 120");
  ASSERT_EQ(status.exit_code, 0) << status.err << log();
  EXPECT_NE(status.out.find("ranks          3 (a master and 2 workers)"), std::string::npos)
      << status.out;
  EXPECT_NE(status.out.find("llvmpipe"), std::string::npos) << status.out;
  EXPECT_NE(log().find("plaintext, localhost only"), std::string::npos);
}

TEST_F(ServiceCluster, AFrameEqualsShardcastRendersForTheSameCamera) {
  ASSERT_EQ(client("status --wait 120").exit_code, 0);
  for (const std::string scene : {"bunny.ply", "hard/stadium.ply", "bunny.ply"}) {
    const JobRun info = client(fmt::format("info --scene {}", scene));
    ASSERT_EQ(info.exit_code, 0) << info.err;
    EXPECT_NE(info.out.find("| 1 | 2 |"), std::string::npos) << info.out;
    const std::filesystem::path out = scratch("through_service");
    const std::filesystem::path reference = scratch("reference");
    const std::string camera = "--view 7 --width 80 --height 60";
    const JobRun through = client(fmt::format("render {} --out {}", camera, out.string()));
    ASSERT_EQ(through.exit_code, 0) << through.err;
    const JobRun alone = shell(fmt::format("{} {} {} --traversal eacd --out {}", SHARDCAST_RENDER,
                                           (root_ / scene).string(), camera, reference.string()),
                               300);
    ASSERT_EQ(alone.exit_code, 0) << alone.err;
    const std::vector<std::uint32_t> served = primids(out / "view_07.exr");
    ASSERT_EQ(served.size(), 80u * 60u);
    EXPECT_EQ(served, primids(reference / "view_07.exr")) << scene;
    EXPECT_TRUE(std::filesystem::exists(out / "view_07.png"));
  }
}

TEST_F(ServiceCluster, TheOrbitPathWritesNumberedFramesAndTimings) {
  const std::filesystem::path out = scratch("orbit");
  const JobRun path = client(fmt::format("path --orbit --width 32 --height 32 --out {}", out.string()));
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
  const JobRun outside = client("info --scene ../../etc/passwd");
  EXPECT_EQ(outside.exit_code, 2);
  EXPECT_NE(outside.err.find("NOT_FOUND"), std::string::npos) << outside.err;
  const JobRun huge = client("render --view 0 --width 2000 --height 100");
  EXPECT_EQ(huge.exit_code, 2);
  EXPECT_NE(huge.err.find("INVALID_ARGUMENT"), std::string::npos) << huge.err;
  EXPECT_NE(huge.err.find("cap of 1024"), std::string::npos) << huge.err;
  const JobRun bad_traversal = client("render --view 0 --width 8 --height 8 --traversal bvh");
  EXPECT_EQ(bad_traversal.exit_code, 2);
  EXPECT_NE(bad_traversal.err.find("--traversal bvh"), std::string::npos) << bad_traversal.err;
  // A file under the root that is not a scene: the open scene stays open.
  std::ofstream(root_ / "broken.ply") << "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n";
  const JobRun broken = client("info --scene broken.ply");
  EXPECT_NE(broken.exit_code, 0);
  EXPECT_NE(broken.err.find("broken.ply"), std::string::npos) << broken.err;
  EXPECT_EQ(client("render --view 1 --width 16 --height 16").exit_code, 0);
  const JobRun nowhere = shell(fmt::format("{} --server 127.0.0.1:1 status", SHARDCAST_CLIENT), 60);
  EXPECT_EQ(nowhere.exit_code, 1);
  EXPECT_NE(nowhere.err.find("UNAVAILABLE"), std::string::npos) << nowhere.err;
}

TEST_F(ServiceCluster, AClientKilledMidStreamLeavesTheServerServing) {
  const std::filesystem::path out = scratch("killed");
  // SIGKILL a path client after its first frames, then the server serves the next client.
  shell(fmt::format("sh -c '{} --server {} path --orbit --width 96 --height 96 --out {} & "
                    "pid=$!; while [ ! -e {}/view_01.png ]; do sleep 0.05; done; kill -9 $pid'",
                    SHARDCAST_CLIENT, server(), out.string(), out.string()),
        120);
  EXPECT_FALSE(std::filesystem::exists(out / "view_35.png"));
  const JobRun after = client("render --view 2 --width 24 --height 24");
  EXPECT_EQ(after.exit_code, 0) << after.err;
  JobRun status;
  for (int i = 0; i < 50; ++i) {
    status = client("status");
    if (status.out.find("active streams 0") != std::string::npos) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_NE(status.out.find("active streams 0"), std::string::npos) << status.out;
}

// Last (gtest runs a fixture's tests in order): the server stops on SIGTERM, every rank exits.
TEST_F(ServiceCluster, SigtermStopsEveryRank) {
  EXPECT_EQ(stop_server(), 0) << log();
  EXPECT_NE(log().find("SIGTERM: stopping"), std::string::npos) << log();
  EXPECT_NE(log().find("stopped"), std::string::npos) << log();
}

TEST(ServiceRefusals, APublicAddressWithoutTlsIsRefused) {
  const std::filesystem::path dir = scratch("public");
  const JobRun r = shell(fmt::format("mpiexec -n 1 {} --listen 0.0.0.0:0 --scene-root {} --scene "
                                     "bunny.ply : -n 1 {}",
                                     SHARDCAST_SERVER, kScenesDir.string(), SHARDCAST_WORKER),
                         120);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.err.find("localhost only"), std::string::npos) << r.err;
  const JobRun missing = shell(fmt::format("mpiexec -n 1 {} --scene-root {} --scene nope.ply "
                                           ": -n 1 {}",
                                           SHARDCAST_SERVER, kScenesDir.string(), SHARDCAST_WORKER),
                               120);
  EXPECT_EQ(missing.exit_code, 2);
  EXPECT_NE(missing.err.find("no scene \"nope.ply\""), std::string::npos) << missing.err;
}

}  // namespace
