// The service through an in-process channel over a fake cluster: every bad request gets its
// status code and message, frames decode in every encoding, Interact coalesces a burst of camera
// updates (bounded memory, the last camera's frame arrives, ids only increase), two clients get
// their own views, a client that leaves stops its work, and a bearer token is asked for.

#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#include <sanitizer/allocator_interface.h>
#endif
#endif

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <thread>

#include <glm/geometric.hpp>

#include "client/connection.h"
#include "proto/convert.h"
#include "scene/image/image_io.h"
#include "server/render_queue.h"
#include "server/service.h"

namespace {

namespace v1 = shardcast::v1;
using shardcast::scene::Camera;
using shardcast::scene::Frame;

// Renders a frame that says which camera made it: every pixel's primid is the eye's x rounded,
// its Z the eye's distance to the target; each frame takes `delay`.
class FakeCluster final : public shardcast::server::Cluster {
 public:
  explicit FakeCluster(std::chrono::milliseconds delay) : delay_(delay) {}
  std::uint32_t world_size() const override { return 3; }
  absl::StatusOr<shardcast::server::SceneSummary> open(
      const std::filesystem::path& scene) override {
    if (scene.extension() != ".ply") {
      return absl::InvalidArgumentError(scene.string() + ": not a PLY file");
    }
    shardcast::server::SceneSummary summary;
    summary.path = scene;
    summary.triangles = 12;
    summary.bounds = {glm::dvec3(-1.0), glm::dvec3(1.0)};
    summary.cells = {{{glm::dvec3(-1.0), glm::dvec3(0.0, 1.0, 1.0)}, 6, 1000, "fake", 1.0},
                     {{glm::dvec3(0.0, -1.0, -1.0), glm::dvec3(1.0)}, 6, 1000, "fake", 1.0}};
    return summary;
  }
  absl::StatusOr<shardcast::server::ClusterFrameStats> render(
      const Camera& camera, const shardcast::gpu::FrameSettings&, shardcast::worker::Strategy,
      bool, Frame& frame) override {
    ++renders;
    std::this_thread::sleep_for(delay_);
    frame = Frame(camera.width, camera.height);
    for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
      frame.primid[i] = static_cast<std::uint32_t>(std::lround(camera.eye.x));
      frame.z[i] = static_cast<float>(glm::length(camera.eye - camera.target));
      frame.rgb[i] = glm::vec3(0.25f, 0.5f, static_cast<float>(i % 7) / 7.0f);
    }
    shardcast::server::ClusterFrameStats stats;
    stats.cells.resize(2);
    stats.cells[0].busy_ms = 1.0;
    stats.cells[1].busy_ms = 2.0;
    stats.frame_ms = static_cast<double>(delay_.count());
    stats.max_busy_ms = 2.0;
    stats.mean_busy_ms = 1.5;
    return stats;
  }
  std::atomic<int> renders{0};

 private:
  std::chrono::milliseconds delay_;
};

// Resident memory of what is live. Under AddressSanitizer freed blocks stay resident in its
// quarantine (up to 256 MiB), so RSS would grow with every message a burst frees; the
// allocator's caches are handed back first, and what remains is what the process holds.
std::uint64_t resident_bytes() {
#if defined(__has_feature)
#if __has_feature(address_sanitizer)
  __sanitizer_purge_allocator();
#endif
#endif
  std::ifstream statm("/proc/self/statm");
  std::uint64_t size = 0, resident = 0;
  statm >> size >> resident;
  return resident * static_cast<std::uint64_t>(sysconf(_SC_PAGESIZE));
}

v1::Camera camera(double eye_x, std::uint32_t side = 16) {
  Camera c;
  c.eye = {eye_x, 0.5, 5.0};
  c.target = {0.0, 0.0, 0.0};
  c.width = side;
  c.height = side;
  return shardcast::wire::to_proto(c);
}

class ServiceTest : public ::testing::Test {
 protected:
  void start(std::chrono::milliseconds delay, std::string token = "") {
    root_ = std::filesystem::temp_directory_path() /
            ("shardcast_service_" + std::to_string(getpid()) + "_" +
             ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(root_);
    std::filesystem::create_directories(root_ / "inner");
    std::ofstream(root_ / "scene.ply") << "ply\n";
    std::ofstream(root_ / "inner" / "other.ply") << "ply\n";
    std::ofstream(root_ / "notes.txt") << "not a scene\n";
    std::ofstream(root_.parent_path() / "outside.ply") << "ply\n";
    std::filesystem::create_symlink(root_.parent_path() / "outside.ply", root_ / "link.ply");

    cluster_ = std::make_unique<FakeCluster>(delay);
    shardcast::server::ServiceOptions options;
    options.scene_root = root_;
    options.max_side = 512;
    options.token = std::move(token);
    options.defaults.set_traversal(v1::TRAVERSAL_EACD);
    options.defaults.set_schedule(v1::SCHEDULE_SINGLE_PASS);
    options.defaults.set_strategy(v1::STRATEGY_RAY_PASSING);
    service_ = std::make_unique<shardcast::server::RenderService>(queue_, options);
    service_->set_scene(*cluster_->open(root_ / "scene.ply"));
    grpc::ServerBuilder builder;
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    cluster_thread_ = std::thread([this] { queue_.run(*cluster_); });
    grpc::ChannelArguments arguments;
    arguments.SetMaxReceiveMessageSize(64 << 20);
    stub_ = v1::Render::NewStub(server_->InProcessChannel(arguments));
  }
  void TearDown() override {
    queue_.stop();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
    if (cluster_thread_.joinable()) cluster_thread_.join();
    std::filesystem::remove_all(root_);
    std::filesystem::remove(root_.parent_path() / "outside.ply");
  }

  grpc::Status render(const v1::RenderFrameRequest& request, v1::Frame* frame) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
    return stub_->RenderFrame(&context, request, frame);
  }
  grpc::Status open(const std::string& name, v1::SceneInfo* info) {
    grpc::ClientContext context;
    v1::OpenSceneRequest request;
    request.set_scene(name);
    return stub_->OpenScene(&context, request, info);
  }

  std::filesystem::path root_;
  shardcast::server::RenderQueue queue_;
  std::unique_ptr<FakeCluster> cluster_;
  std::unique_ptr<shardcast::server::RenderService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::thread cluster_thread_;
  std::unique_ptr<v1::Render::Stub> stub_;
};

TEST_F(ServiceTest, OpenSceneFindsOnlyFilesUnderTheRoot) {
  start(std::chrono::milliseconds(0));
  v1::SceneInfo info;
  ASSERT_TRUE(open("inner/other.ply", &info).ok());
  EXPECT_EQ(info.scene(), "inner/other.ply");
  EXPECT_EQ(info.cells_size(), 2);
  EXPECT_EQ(info.cells(1).rank(), 2u);
  EXPECT_EQ(info.max_side(), 512u);
  EXPECT_EQ(info.defaults().traversal(), v1::TRAVERSAL_EACD);
  for (const std::string name :
       {"", "missing.ply", "../outside.ply", "inner/../../outside.ply", "link.ply", "inner"}) {
    const grpc::Status status = open(name, &info);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::NOT_FOUND) << name;
    EXPECT_NE(status.error_message().find("no scene"), std::string::npos) << name;
  }
  const grpc::Status absolute = open((root_ / "scene.ply").string(), &info);
  EXPECT_EQ(absolute.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_NE(absolute.error_message().find("absolute"), std::string::npos);
  // A file under the root the cluster cannot load: its error, with its code.
  const grpc::Status text = open("notes.txt", &info);
  EXPECT_EQ(text.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(text.error_message().find("not a PLY"), std::string::npos);
}

TEST_F(ServiceTest, BadRequestsGetInvalidArgumentNamingTheProblem) {
  start(std::chrono::milliseconds(0));
  struct Case {
    const char* what;
    std::function<void(v1::RenderFrameRequest&)> spoil;
    const char* message;
  };
  const std::vector<Case> cases = {
      {"NaN eye", [](auto& r) { r.mutable_camera()->mutable_eye()->set_x(std::nan("")); }, "NaN"},
      {"eye at target",
       [](auto& r) { *r.mutable_camera()->mutable_eye() = r.camera().target(); }, "eye"},
      {"over the cap", [](auto& r) { r.mutable_camera()->set_width(513); }, "cap of 512"},
      {"zero size", [](auto& r) { r.mutable_camera()->set_height(0); }, ""},
      {"fov 180", [](auto& r) { r.mutable_camera()->set_fov_y_deg(180.0); }, "fov"},
      {"traversal 9",
       [](auto& r) { r.mutable_settings()->set_traversal(static_cast<v1::Traversal>(9)); },
       "traversal 9"},
      {"encoding 7",
       [](auto& r) { r.mutable_format()->set_encoding(static_cast<v1::Encoding>(7)); },
       "encoding 7"},
      {"JPEG quality 101", [](auto& r) { r.mutable_format()->set_jpeg_quality(101); }, "101"},
  };
  for (const Case& c : cases) {
    v1::RenderFrameRequest request;
    *request.mutable_camera() = camera(1.0);
    c.spoil(request);
    v1::Frame frame;
    const grpc::Status status = render(request, &frame);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << c.what;
    EXPECT_NE(status.error_message().find(c.message), std::string::npos)
        << c.what << ": " << status.error_message();
  }
  EXPECT_EQ(cluster_->renders, 0) << "a refused request reached the cluster";

  grpc::ClientContext context;
  v1::RenderPathRequest path;
  path.mutable_orbit()->add_views(36);
  path.mutable_orbit()->set_width(8);
  path.mutable_orbit()->set_height(8);
  auto reader = stub_->RenderPath(&context, path);
  v1::PathFrame frame;
  EXPECT_FALSE(reader->Read(&frame));
  const grpc::Status status = reader->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(status.error_message().find("orbit view 36"), std::string::npos);
}

TEST_F(ServiceTest, FramesDecodeInEveryEncoding) {
  start(std::chrono::milliseconds(0));
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(7.0, 24);
  v1::Frame frame;
  request.mutable_format()->set_encoding(v1::ENCODING_EXR);
  ASSERT_TRUE(render(request, &frame).ok());
  const auto& data = frame.data();
  absl::StatusOr<Frame> exr = shardcast::scene::decode_exr(
      {reinterpret_cast<const std::uint8_t*>(data.data()), data.size()});
  ASSERT_TRUE(exr.ok()) << exr.status();
  ASSERT_EQ(exr->width, 24u);
  EXPECT_EQ(exr->primid[100], 7u);
  EXPECT_FLOAT_EQ(exr->z[5], static_cast<float>(std::sqrt(49.0 + 0.25 + 25.0)));
  EXPECT_EQ(frame.stats().primid_digest(), shardcast::scene::primid_digest(*exr));
  EXPECT_EQ(frame.settings().traversal(), v1::TRAVERSAL_EACD);
  EXPECT_EQ(frame.stats().ranks_size(), 2);

  std::vector<std::uint8_t> first;
  for (v1::Encoding encoding : {v1::ENCODING_PNG, v1::ENCODING_RAW_RGBA8, v1::ENCODING_JPEG}) {
    request.mutable_format()->set_encoding(encoding);
    ASSERT_TRUE(render(request, &frame).ok());
    absl::StatusOr<std::vector<std::uint8_t>> rgba = shardcast::client::decode_rgba8(frame);
    ASSERT_TRUE(rgba.ok()) << rgba.status();
    ASSERT_EQ(rgba->size(), 24u * 24u * 4u);
    if (first.empty()) {
      first = *rgba;
      EXPECT_EQ(first[0], shardcast::scene::encode_srgb8(0.25f));
    } else if (encoding == v1::ENCODING_RAW_RGBA8) {
      EXPECT_EQ(*rgba, first) << "PNG and raw RGBA8 are both lossless";
    } else {
      EXPECT_NEAR((*rgba)[4 * 50 + 1], first[4 * 50 + 1], 12) << "JPEG is lossy but close";
    }
  }
  // The data channels as pictures: a constant depth and a constant id are uniform images.
  for (v1::Channel channel : {v1::CHANNEL_DEPTH, v1::CHANNEL_PRIMID}) {
    request.mutable_format()->set_encoding(v1::ENCODING_RAW_RGBA8);
    request.mutable_format()->set_channel(channel);
    ASSERT_TRUE(render(request, &frame).ok());
    EXPECT_EQ(frame.data()[0], frame.data()[4 * 300]);
    EXPECT_NE(static_cast<int>(frame.data()[0]), 0) << "hits are never black";
  }
}

// A burst of camera updates: the server keeps only the latest, so memory stays put, frames come
// in increasing camera order and the last camera sent gets its frame.
TEST_F(ServiceTest, InteractCoalescesABurstOfCameraUpdates) {
  start(std::chrono::milliseconds(10));
  grpc::ClientContext context;
  auto stream = stub_->Interact(&context);
  std::vector<std::uint64_t> received;
  std::thread reader([&] {
    v1::Frame frame;
    while (stream->Read(&frame)) {
      received.push_back(frame.camera_id());
      EXPECT_EQ(frame.sequence(), received.size());
      // The frame is the camera's own: the fake writes the eye's x into every primid.
      EXPECT_DOUBLE_EQ(frame.camera().eye().x(), static_cast<double>(frame.camera_id() % 50));
    }
  });
  const std::uint64_t before = resident_bytes();
  constexpr std::uint64_t kUpdates = 10000;
  for (std::uint64_t id = 1; id <= kUpdates; ++id) {
    v1::InteractRequest update;
    update.set_camera_id(id);
    *update.mutable_camera() = camera(static_cast<double>(id % 50), 64);
    ASSERT_TRUE(stream->Write(update));
  }
  stream->WritesDone();
  reader.join();
  EXPECT_TRUE(stream->Finish().ok());
  const std::uint64_t after = resident_bytes();
  ASSERT_FALSE(received.empty());
  EXPECT_EQ(received.back(), kUpdates) << "the last camera must get its frame";
  EXPECT_TRUE(std::is_sorted(received.begin(), received.end()));
  EXPECT_EQ(std::adjacent_find(received.begin(), received.end()), received.end());
  EXPECT_LT(received.size(), kUpdates / 10) << "updates were queued, not coalesced";
  EXPECT_EQ(cluster_->renders, static_cast<int>(received.size()));
  // Ten thousand 64x64 frames would be ~800 MiB of pixels; the burst must leave the process
  // where it was, give or take allocator slack.
  EXPECT_LT(after, before + (32u << 20)) << before << " -> " << after;
}

TEST_F(ServiceTest, InteractRefusesABadUpdateWithItsMessage) {
  start(std::chrono::milliseconds(0));
  grpc::ClientContext context;
  auto stream = stub_->Interact(&context);
  v1::InteractRequest update;
  update.set_camera_id(5);
  *update.mutable_camera() = camera(1.0);
  ASSERT_TRUE(stream->Write(update));
  update.set_camera_id(4);
  stream->Write(update);
  stream->WritesDone();
  v1::Frame frame;
  while (stream->Read(&frame)) {
  }
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(status.error_message().find("must increase"), std::string::npos)
      << status.error_message();
}

TEST_F(ServiceTest, TwoClientsEachGetTheirOwnViews) {
  start(std::chrono::milliseconds(5));
  constexpr int kUpdates = 30;
  std::array<std::vector<std::uint32_t>, 2> primids;
  std::array<std::thread, 2> clients;
  for (int c = 0; c < 2; ++c) {
    clients[c] = std::thread([&, c] {
      grpc::ClientContext context;
      auto stream = stub_->Interact(&context);
      v1::Frame frame;
      // One update at a time, each waiting for its frame: both clients stay busy together.
      for (int k = 1; k <= kUpdates; ++k) {
        v1::InteractRequest update;
        update.set_camera_id(static_cast<std::uint64_t>(k));
        *update.mutable_camera() = camera(c == 0 ? 11.0 : 22.0);
        update.mutable_format()->set_encoding(v1::ENCODING_EXR);
        ASSERT_TRUE(stream->Write(update));
        ASSERT_TRUE(stream->Read(&frame));
        const auto& data = frame.data();
        absl::StatusOr<Frame> exr = shardcast::scene::decode_exr(
            {reinterpret_cast<const std::uint8_t*>(data.data()), data.size()});
        ASSERT_TRUE(exr.ok());
        primids[c].push_back(exr->primid[0]);
      }
      stream->WritesDone();
      EXPECT_TRUE(stream->Finish().ok());
    });
  }
  for (std::thread& t : clients) t.join();
  ASSERT_EQ(primids[0].size(), static_cast<std::size_t>(kUpdates));
  ASSERT_EQ(primids[1].size(), static_cast<std::size_t>(kUpdates));
  for (std::uint32_t p : primids[0]) EXPECT_EQ(p, 11u);
  for (std::uint32_t p : primids[1]) EXPECT_EQ(p, 22u);
}

// A client that leaves mid-path: its remaining frames are not rendered and the server serves
// the next client.
TEST_F(ServiceTest, AClientThatLeavesStopsItsWork) {
  start(std::chrono::milliseconds(30));
  {
    grpc::ClientContext context;
    v1::RenderPathRequest path;
    path.mutable_orbit()->set_width(16);
    path.mutable_orbit()->set_height(16);
    auto reader = stub_->RenderPath(&context, path);
    v1::PathFrame frame;
    ASSERT_TRUE(reader->Read(&frame));
    EXPECT_EQ(frame.count(), 36u);
    context.TryCancel();
    while (reader->Read(&frame)) {
    }
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const int rendered = cluster_->renders;
  EXPECT_LT(rendered, 8) << "the path went on after its client left";
  // A deadline that passes while queued behind nothing but a slow frame: DEADLINE_EXCEEDED.
  {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(5));
    v1::RenderFrameRequest request;
    *request.mutable_camera() = camera(1.0);
    v1::Frame frame;
    EXPECT_EQ(stub_->RenderFrame(&context, request, &frame).error_code(),
              grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(3.0);
  v1::Frame frame;
  EXPECT_TRUE(render(request, &frame).ok());
  grpc::ClientContext context;
  v1::ServerStatus status;
  ASSERT_TRUE(stub_->GetStatus(&context, {}, &status).ok());
  EXPECT_EQ(status.active_streams(), 0u);
  EXPECT_EQ(status.ranks(), 0u);  // set_world_size was not called: the fake's count is not used
  EXPECT_GE(status.frames_served(), 2u);
  EXPECT_EQ(status.scene(), "scene.ply");
  EXPECT_EQ(status.workers_size(), 2);
  EXPECT_GT(status.resident_bytes(), 0u);
}

TEST_F(ServiceTest, ATokenIsAskedForWhenSet) {
  start(std::chrono::milliseconds(0), "s3cret");
  v1::ServerStatus status;
  {
    grpc::ClientContext context;
    const grpc::Status s = stub_->GetStatus(&context, {}, &status);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED);
    EXPECT_NE(s.error_message().find("bearer token"), std::string::npos);
  }
  {
    grpc::ClientContext context;
    context.AddMetadata("authorization", "Bearer wrong");
    EXPECT_EQ(stub_->GetStatus(&context, {}, &status).error_code(),
              grpc::StatusCode::UNAUTHENTICATED);
  }
  grpc::ClientContext context;
  context.AddMetadata("authorization", "Bearer s3cret");
  EXPECT_TRUE(stub_->GetStatus(&context, {}, &status).ok());
}

}  // namespace
