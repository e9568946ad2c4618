// The service through an in-process channel over a fake cluster: every bad request gets its
// status code and message, frames decode in every encoding, unset settings keep the scene's
// defaults, Interact coalesces a burst of camera updates (bounded memory, the last camera's
// frame arrives, ids only increase), two clients get their own views, a client that leaves stops
// its work, and a bearer token is asked for. No assertion waits a while: the fake cluster holds
// frames at a gate, and the tests wait for the conditions they need.

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <gtest/gtest.h>
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#include <sanitizer/allocator_interface.h>
#endif
#endif

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <mutex>
#include <thread>
#include <vector>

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
// its Z the eye's distance to the target. Frames pass a gate: while it holds no permits a frame
// waits at it (tests that need a frame in progress, or a queue behind one, close it), and it
// records what it was asked for.
class FakeCluster final : public shardcast::server::Cluster {
 public:
  std::uint32_t world_size() const override { return 3; }
  shardcast::server::ClusterHealth health() const override { return {}; }
  void on_health_change(
      std::function<void(const shardcast::server::ClusterHealth&)> /*listener*/) override {}
  absl::StatusOr<shardcast::server::SceneSummary> open(
      const std::filesystem::path& scene) override {
    if (scene.extension() != ".ply") {
      return absl::InvalidArgumentError(scene.string() + ": not a PLY file");
    }
    shardcast::server::SceneSummary summary;
    summary.path = scene;
    summary.triangles = 12;
    summary.bounds = {glm::dvec3(-1.0), glm::dvec3(1.0)};
    summary.cells = {{{glm::dvec3(-1.0), glm::dvec3(0.0, 1.0, 1.0)}, 6, 1000, 1, "fake", 1.0, {1}, 1000},
                     {{glm::dvec3(0.0, -1.0, -1.0), glm::dvec3(1.0)}, 6, 1000, 2, "fake", 1.0, {}, 0}};
    summary.cells[1].bvh_bytes = 400;  // of its 1000: a hierarchy beside other arrays
    summary.cells[1].bvh_build_ms = 0.5;
    std::lock_guard lock(mutex_);
    scene_ = summary;
    return summary;
  }
  absl::StatusOr<shardcast::server::SceneSummary> scene() const override {
    std::lock_guard lock(mutex_);
    if (!scene_) return absl::FailedPreconditionError("no scene is open");
    return *scene_;
  }
  // The next frame moves the plane between the two cells to x = `plane`.
  void move_planes_to(double plane) {
    std::lock_guard lock(mutex_);
    moved_plane_ = plane;
  }
  absl::StatusOr<shardcast::server::ClusterFrameStats> render(
      const shardcast::worker::FrameRequest& request, Frame& frame) override {
    const Camera& camera = request.camera;
    {
      std::unique_lock lock(mutex_);
      ++started_;
      changed_.notify_all();
      changed_.wait(lock, [&] { return permits_ > 0; });
      --permits_;
      last_overlap_ = request.overlap;
      last_balance_ = request.balance;
      last_settings_ = request.settings;
    }
    ++renders;
    if (const double ms = ms_per_pixel.load() * camera.width * camera.height; ms > 0.0) {
      std::this_thread::sleep_for(std::chrono::duration<double, std::milli>(ms));
    }
    frame = Frame(camera.width, camera.height);
    for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
      frame.primid[i] = static_cast<std::uint32_t>(std::lround(camera.eye.x));
      frame.z[i] = static_cast<float>(glm::length(camera.eye - camera.target));
      frame.rgb[i] = glm::vec3(0.25f, 0.5f, static_cast<float>(i % 7) / 7.0f);
    }
    shardcast::server::ClusterFrameStats stats;
    {
      std::lock_guard lock(mutex_);
      if (moved_plane_ && scene_) {
        scene_->cells[0].box.hi.x = *moved_plane_;
        scene_->cells[1].box.lo.x = *moved_plane_;
        scene_->cells[0].triangles = 8;
        scene_->cells[1].triangles = 4;
        stats.planes_moved = true;
        stats.plane_move_ms = 0.5;
        moved_plane_.reset();
      }
    }
    stats.cells.resize(2);
    stats.cells[0].busy_ms = 1.0;
    stats.cells[1].busy_ms = 2.0;
    stats.frame_ms = std::max(1.0, ms_per_pixel.load() * static_cast<double>(frame.pixel_count()));
    stats.max_busy_ms = 2.0;
    stats.mean_busy_ms = 1.5;
    return stats;
  }

  // Frames wait at the gate from now on.
  void close_gate() {
    std::lock_guard lock(mutex_);
    permits_ = 0;
  }
  // Lets `frames` frames through (every frame, by default).
  void open_gate(long frames = std::numeric_limits<long>::max()) {
    std::lock_guard lock(mutex_);
    permits_ = frames;
    changed_.notify_all();
  }
  // Waits for the `count`th frame to reach the gate; false after 30 s.
  bool wait_until_started(int count) {
    std::unique_lock lock(mutex_);
    return changed_.wait_for(lock, std::chrono::seconds(30), [&] { return started_ >= count; });
  }
  bool last_overlap() const {
    std::lock_guard lock(mutex_);
    return last_overlap_;
  }
  bool last_balance() const {
    std::lock_guard lock(mutex_);
    return last_balance_;
  }
  shardcast::gpu::FrameSettings last_settings() const {
    std::lock_guard lock(mutex_);
    return last_settings_;
  }

  std::atomic<int> renders{0};
  // How long a frame takes, per pixel (also reported as its cluster time, at least 1 ms): what
  // the reduction of a moving camera is chosen from.
  std::atomic<double> ms_per_pixel{0.0};

 private:
  mutable std::mutex mutex_;
  std::condition_variable changed_;
  long permits_ = std::numeric_limits<long>::max();
  int started_ = 0;
  bool last_overlap_ = true;
  bool last_balance_ = false;
  shardcast::gpu::FrameSettings last_settings_;
  std::optional<shardcast::server::SceneSummary> scene_;
  std::optional<double> moved_plane_;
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
  void start(std::string token = "", v1::RenderSettings defaults = {},
             std::vector<shardcast::scene::Traversal> traversals =
                 shardcast::scene::kGridTraversals) {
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

    cluster_ = std::make_unique<FakeCluster>();
    shardcast::server::ServiceOptions options;
    options.scene_root = root_;
    options.max_side = 512;
    options.token = std::move(token);
    options.traversals = std::move(traversals);
    // As shardcast-server gives them: every setting specified.
    options.defaults.set_traversal(v1::TRAVERSAL_EACD);
    options.defaults.set_schedule(v1::SCHEDULE_SINGLE_PASS);
    options.defaults.set_strategy(v1::STRATEGY_RAY_PASSING);
    options.defaults.set_no_overlap(false);
    options.defaults.MergeFrom(defaults);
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
    if (cluster_) cluster_->open_gate();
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
  grpc::Status open(const std::string& name, v1::SceneInfo* info,
                    const v1::RenderSettings* defaults = nullptr) {
    grpc::ClientContext context;
    v1::OpenSceneRequest request;
    request.set_scene(name);
    if (defaults != nullptr) *request.mutable_defaults() = *defaults;
    return stub_->OpenScene(&context, request, info);
  }
  // The server's status, once every stream has ended (false after 30 s).
  bool wait_until_no_streams(v1::ServerStatus* status) {
    for (int tries = 0; tries < 3000; ++tries) {
      grpc::ClientContext context;
      if (stub_->GetStatus(&context, {}, status).ok() && status->active_streams() == 0) {
        return true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return false;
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
  start();
  v1::SceneInfo info;
  ASSERT_TRUE(open("inner/other.ply", &info).ok());
  EXPECT_EQ(info.scene(), "inner/other.ply");
  EXPECT_EQ(info.cells_size(), 2);
  EXPECT_EQ(info.cells(1).rank(), 2u);
  // Who holds what: rank 1 holds a replica of cell 1 (the fake cluster's placement).
  EXPECT_EQ(std::vector<std::uint32_t>(info.cells(1).holders().begin(), info.cells(1).holders().end()),
            (std::vector<std::uint32_t>{2, 1}));
  EXPECT_EQ(info.cells(0).holders_size(), 1);
  EXPECT_EQ(info.cells(0).bvh_bytes(), 0u);
  EXPECT_EQ(info.cells(1).bvh_bytes(), 400u);
  EXPECT_EQ(info.cells(0).bvh_build_ms(), 0.0);
  EXPECT_EQ(info.cells(1).bvh_build_ms(), 0.5);
  EXPECT_EQ(info.max_side(), 512u);
  EXPECT_EQ(info.defaults().traversal(), v1::TRAVERSAL_EACD);
  EXPECT_EQ(info.traversals_size(), 4);  // every traversal, by default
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

// A server of some traversals (shardcast-server --traversal eacd,dda: its workers' memory holds
// only their maps) refuses the others, by request and as a scene's defaults, naming those served.
TEST_F(ServiceTest, ATraversalNotServedIsRefusedNamingThoseServed) {
  using shardcast::scene::Traversal;
  start("", {}, {Traversal::kExtendedAnisotropicChessboard, Traversal::kDda});
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(1.0);
  v1::Frame frame;
  ASSERT_TRUE(render(request, &frame).ok());  // the default, eacd
  request.mutable_settings()->set_traversal(v1::TRAVERSAL_DDA);
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_EQ(cluster_->renders, 2);
  for (v1::Traversal refused : {v1::TRAVERSAL_PC, v1::TRAVERSAL_ACD}) {
    request.mutable_settings()->set_traversal(refused);
    const grpc::Status status = render(request, &frame);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(status.error_message().find("is not served here: this server serves eacd, dda"),
              std::string::npos)
        << status.error_message();
  }
  EXPECT_EQ(cluster_->renders, 2) << "a refused request reached the cluster";
  v1::RenderSettings defaults;
  defaults.set_traversal(v1::TRAVERSAL_PC);
  v1::SceneInfo info;
  const grpc::Status opened = open("inner/other.ply", &info, &defaults);
  EXPECT_EQ(opened.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(opened.error_message().find("traversal pc is not served"), std::string::npos);
  ASSERT_TRUE(open("inner/other.ply", &info).ok());
  EXPECT_EQ(info.defaults().traversal(), v1::TRAVERSAL_EACD);
  EXPECT_EQ(std::vector<int>(info.traversals().begin(), info.traversals().end()),
            (std::vector<int>{v1::TRAVERSAL_EACD, v1::TRAVERSAL_DDA}));
}

TEST_F(ServiceTest, BadRequestsGetInvalidArgumentNamingTheProblem) {
  start();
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
  start();
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(7.0, 24);
  v1::Frame frame;
  // No format: a PNG of the colour, and the reply says so.
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_EQ(frame.format().encoding(), v1::ENCODING_PNG);
  EXPECT_EQ(frame.format().channel(), v1::CHANNEL_COLOR);
  EXPECT_TRUE(frame.data().starts_with("\x89PNG"));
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
// in increasing camera order and the last camera sent gets its frame. The burst arrives while
// the first frame is held at the gate, so what the server must coalesce does not depend on how
// fast this machine writes.
TEST_F(ServiceTest, InteractCoalescesABurstOfCameraUpdates) {
  start();
  cluster_->close_gate();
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
    // Full frames only: one frame per camera taken (the frame held at the gate would make the
    // next ones reduced, each with its full frame after; InteractReduces... checks that).
    update.set_max_reduction(1.0);
    ASSERT_TRUE(stream->Write(update));
  }
  stream->WritesDone();
  EXPECT_TRUE(cluster_->wait_until_started(1));
  cluster_->open_gate();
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

// A moving camera's frames come reduced, their time near the target; once it rests, the full
// frame of the last update follows, once. Frames here take 1 us a pixel (262 ms at 512^2) and
// what the service adds to each (the frame's copy, its encoding, the write): the governor aims
// the whole, so the test reads the whole, from the update's write to the frame's read, over
// the last frames (a sanitized build under a parallel ctest adds a few ms a frame, and a
// frame's cost from its pixels alone then fell under the target's half: 24.3 ms).
TEST_F(ServiceTest, InteractReducesWhileTheCameraMovesAndSendsTheFullFrameAtRest) {
  start();
  cluster_->ms_per_pixel = 1e-3;
  constexpr double kTargetMs = 50.0;
  grpc::ClientContext context;
  auto stream = stub_->Interact(&context);
  v1::Frame frame;
  constexpr int kMoves = 10;
  std::vector<double> round_trips_ms;
  for (int k = 1; k <= kMoves; ++k) {
    v1::InteractRequest update;
    update.set_camera_id(static_cast<std::uint64_t>(k));
    *update.mutable_camera() = camera(static_cast<double>(k), 512);
    update.mutable_format()->set_encoding(v1::ENCODING_RAW_RGBA8);
    update.set_target_frame_ms(kTargetMs);
    update.set_rest_ms(2000.0);  // the updates of this loop come far faster: always moving
    const auto written = std::chrono::steady_clock::now();
    ASSERT_TRUE(stream->Write(update));
    ASSERT_TRUE(stream->Read(&frame));
    round_trips_ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - written)
            .count());
    ASSERT_EQ(frame.camera_id(), static_cast<std::uint64_t>(k));
    EXPECT_EQ(frame.camera().width(), 512u) << "the frame names the camera as asked";
    EXPECT_DOUBLE_EQ(frame.camera().eye().x(), static_cast<double>(k));
    if (k == 1) {
      EXPECT_EQ(frame.reduction(), 1.0) << "nothing is known of the cost before a frame";
      EXPECT_EQ(frame.width(), 512u);
      continue;
    }
    EXPECT_GT(frame.reduction(), 1.0) << "frame " << k;
    EXPECT_LE(frame.reduction(), 8.0) << "frame " << k;
    EXPECT_EQ(frame.width(), static_cast<std::uint32_t>(std::lround(512.0 / frame.reduction())));
    EXPECT_EQ(frame.height(), frame.width());
  }
  // Damped, the reduction has come most of the way to the one that meets the target: the
  // median of the last four frames' times.
  std::vector<double> last(round_trips_ms.end() - 4, round_trips_ms.end());
  std::sort(last.begin(), last.end());
  const double median_ms = 0.5 * (last[1] + last[2]);
  EXPECT_GT(median_ms, 0.5 * kTargetMs) << fmt::format("{}", fmt::join(round_trips_ms, " "));
  EXPECT_LT(median_ms, 1.5 * kTargetMs) << fmt::format("{}", fmt::join(round_trips_ms, " "));
  // The camera rests: the last update's full frame follows, then nothing more.
  stream->WritesDone();
  ASSERT_TRUE(stream->Read(&frame));
  EXPECT_EQ(frame.camera_id(), static_cast<std::uint64_t>(kMoves));
  EXPECT_EQ(frame.reduction(), 1.0);
  EXPECT_EQ(frame.width(), 512u);
  EXPECT_EQ(frame.height(), 512u);
  EXPECT_FALSE(stream->Read(&frame)) << "one full frame, not more";
  EXPECT_TRUE(stream->Finish().ok());
}

// With a short rest the full frame comes while the stream stays open; max_reduction 1 makes
// every frame full, one per update.
TEST_F(ServiceTest, InteractSendsTheFullFrameAfterTheRestAndNeverReducesAtOne) {
  start();
  cluster_->ms_per_pixel = 1e-3;
  {
    grpc::ClientContext context;
    auto stream = stub_->Interact(&context);
    v1::Frame frame;
    for (int k = 1; k <= 3; ++k) {
      v1::InteractRequest update;
      update.set_camera_id(static_cast<std::uint64_t>(k));
      *update.mutable_camera() = camera(static_cast<double>(k), 512);
      update.mutable_format()->set_encoding(v1::ENCODING_RAW_RGBA8);
      update.set_rest_ms(50.0);
      ASSERT_TRUE(stream->Write(update));
      ASSERT_TRUE(stream->Read(&frame));
      ASSERT_EQ(frame.camera_id(), static_cast<std::uint64_t>(k));
      if (frame.reduction() == 1.0) continue;  // the first; or a full frame after a slow read
      // The camera rests (nothing written): its full frame comes without WritesDone.
      ASSERT_TRUE(stream->Read(&frame));
      EXPECT_EQ(frame.camera_id(), static_cast<std::uint64_t>(k));
      EXPECT_EQ(frame.reduction(), 1.0);
      EXPECT_EQ(frame.width(), 512u);
    }
    stream->WritesDone();
    while (stream->Read(&frame)) {
    }
    EXPECT_TRUE(stream->Finish().ok());
  }
  grpc::ClientContext context;
  auto stream = stub_->Interact(&context);
  v1::Frame frame;
  for (int k = 1; k <= 4; ++k) {
    v1::InteractRequest update;
    update.set_camera_id(static_cast<std::uint64_t>(k));
    *update.mutable_camera() = camera(static_cast<double>(k), 512);
    update.mutable_format()->set_encoding(v1::ENCODING_RAW_RGBA8);
    update.set_max_reduction(1.0);
    ASSERT_TRUE(stream->Write(update));
    ASSERT_TRUE(stream->Read(&frame));
    EXPECT_EQ(frame.camera_id(), static_cast<std::uint64_t>(k));
    EXPECT_EQ(frame.reduction(), 1.0);
    EXPECT_EQ(frame.width(), 512u);
  }
  stream->WritesDone();
  EXPECT_FALSE(stream->Read(&frame)) << "max_reduction 1: one frame an update";
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(ServiceTest, InteractRefusesBadInteractionOptionsByName) {
  start();
  const auto refused = [&](const std::function<void(v1::InteractRequest&)>& spoil) {
    grpc::ClientContext context;
    auto stream = stub_->Interact(&context);
    v1::InteractRequest update;
    update.set_camera_id(1);
    *update.mutable_camera() = camera(1.0);
    spoil(update);
    stream->Write(update);
    stream->WritesDone();
    v1::Frame frame;
    EXPECT_FALSE(stream->Read(&frame));
    return stream->Finish();
  };
  const grpc::Status target =
      refused([](v1::InteractRequest& u) { u.set_target_frame_ms(-5.0); });
  EXPECT_EQ(target.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(target.error_message().find("target_frame_ms"), std::string::npos)
      << target.error_message();
  const grpc::Status reduction = refused(
      [](v1::InteractRequest& u) { u.set_max_reduction(std::numeric_limits<double>::quiet_NaN()); });
  EXPECT_EQ(reduction.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(reduction.error_message().find("max_reduction"), std::string::npos)
      << reduction.error_message();
  const grpc::Status rest = refused([](v1::InteractRequest& u) { u.set_rest_ms(1e9); });
  EXPECT_EQ(rest.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(rest.error_message().find("rest_ms"), std::string::npos) << rest.error_message();
}

TEST_F(ServiceTest, InteractRefusesABadUpdateWithItsMessage) {
  start();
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
  start();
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
// the next client. The path's second frame is held at the gate while the client leaves, so
// every step waits for what it needs, never for a while.
TEST_F(ServiceTest, AClientThatLeavesStopsItsWork) {
  start();
  cluster_->open_gate(1);
  {
    grpc::ClientContext context;
    v1::RenderPathRequest path;
    path.mutable_orbit()->set_width(16);
    path.mutable_orbit()->set_height(16);
    auto reader = stub_->RenderPath(&context, path);
    v1::PathFrame frame;
    ASSERT_TRUE(reader->Read(&frame));
    EXPECT_EQ(frame.count(), 36u);
    ASSERT_TRUE(cluster_->wait_until_started(2));
    context.TryCancel();
    while (reader->Read(&frame)) {
    }
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  v1::ServerStatus status;
  ASSERT_TRUE(wait_until_no_streams(&status)) << "the path's call did not end";
  // A deadline that passes while the frame waits (here: at the gate) is DEADLINE_EXCEEDED.
  {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(200));
    v1::RenderFrameRequest request;
    *request.mutable_camera() = camera(1.0);
    v1::Frame frame;
    EXPECT_EQ(stub_->RenderFrame(&context, request, &frame).error_code(),
              grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  cluster_->open_gate();
  // The next client's frame is queued behind whatever the two left behind, so once it is back
  // every earlier job has run or been dropped: the path's second frame (held when its client
  // left) and perhaps the expired frame, never a third frame of the path.
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(3.0);
  v1::Frame frame;
  EXPECT_TRUE(render(request, &frame).ok());
  EXPECT_GE(cluster_->renders, 3);
  EXPECT_LE(cluster_->renders, 4) << "the path went on after its client left";
  grpc::ClientContext context;
  ASSERT_TRUE(stub_->GetStatus(&context, {}, &status).ok());
  EXPECT_EQ(status.active_streams(), 0u);
  EXPECT_EQ(status.ranks(), 0u);  // set_world_size was not called: the fake's count is not used
  EXPECT_GE(status.frames_served(), 2u);
  EXPECT_EQ(status.scene(), "scene.ply");
  EXPECT_EQ(status.workers_size(), 2);
  ASSERT_EQ(status.workers(0).replicas_size(), 1);
  EXPECT_EQ(status.workers(0).replicas(0), 1u);
  EXPECT_EQ(status.workers(0).replica_bytes(), 1000u);
  EXPECT_EQ(status.workers(1).replicas_size(), 0);
  EXPECT_EQ(status.workers(0).bvh_bytes(), 0u);
  EXPECT_EQ(status.workers(1).bvh_bytes(), 400u);
  EXPECT_GT(status.resident_bytes(), 0u);
}

// A frame that moved the BSP's planes says so, and the service's scene (GetStatus: what each
// worker holds) is the cluster's new one from then on.
TEST_F(ServiceTest, APlaneMoveReachesTheFrameAndTheStatus) {
  start();
  cluster_->move_planes_to(0.25);
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(1.0);
  v1::Frame frame;
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(frame.stats().planes_moved());
  EXPECT_EQ(frame.stats().plane_move_ms(), 0.5);
  grpc::ClientContext context;
  v1::ServerStatus status;
  ASSERT_TRUE(stub_->GetStatus(&context, {}, &status).ok());
  ASSERT_EQ(status.workers_size(), 2);
  EXPECT_EQ(status.workers(0).triangles(), 8u);
  EXPECT_EQ(status.workers(1).triangles(), 4u);
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_FALSE(frame.stats().planes_moved());
}

// A request leaves no_overlap unset unless it says otherwise: the scene's default holds, from
// the server's options or the last OpenScene that set it (proto3 presence, not false).
TEST_F(ServiceTest, UnsetSettingsKeepTheScenesDefaults) {
  v1::RenderSettings no_overlap;
  no_overlap.set_no_overlap(true);
  start("", no_overlap);
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(1.0);
  v1::Frame frame;
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_FALSE(cluster_->last_overlap()) << "the server's --no-overlap was overridden";
  EXPECT_TRUE(frame.settings().no_overlap());
  EXPECT_TRUE(frame.settings().has_no_overlap());
  request.mutable_settings()->set_no_overlap(false);
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(cluster_->last_overlap()) << "an explicit no_overlap = false was ignored";

  // OpenScene's defaults change only what they set.
  v1::RenderSettings dda;
  dda.set_traversal(v1::TRAVERSAL_DDA);
  v1::SceneInfo info;
  ASSERT_TRUE(open("scene.ply", &info, &dda).ok());
  EXPECT_TRUE(info.defaults().no_overlap());
  EXPECT_EQ(info.defaults().traversal(), v1::TRAVERSAL_DDA);
  request.clear_settings();
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_FALSE(cluster_->last_overlap());
  EXPECT_EQ(cluster_->last_settings().traversal, shardcast::scene::Traversal::kDda);
  v1::RenderSettings overlap;
  overlap.set_no_overlap(false);
  ASSERT_TRUE(open("scene.ply", &info, &overlap).ok());
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(cluster_->last_overlap());
  EXPECT_EQ(cluster_->last_settings().traversal, shardcast::scene::Traversal::kDda);
}

// Balance is on where neither the server nor the request says otherwise; a request's false
// turns it off for its frame only, and a server started with it off keeps it off.
TEST_F(ServiceTest, BalanceIsOnUnlessSaidOtherwise) {
  start("", v1::RenderSettings());
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(1.0);
  v1::Frame frame;
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(cluster_->last_balance());
  request.mutable_settings()->set_balance(false);
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_FALSE(cluster_->last_balance());
  EXPECT_TRUE(frame.settings().has_balance());
  EXPECT_FALSE(frame.settings().balance());
  request.clear_settings();
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(cluster_->last_balance()) << "one request's balance = false outlived its frame";
}

TEST_F(ServiceTest, AServerStartedWithoutBalanceKeepsItOff) {
  v1::RenderSettings off;
  off.set_balance(false);
  start("", off);
  v1::RenderFrameRequest request;
  *request.mutable_camera() = camera(1.0);
  v1::Frame frame;
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_FALSE(cluster_->last_balance());
  request.mutable_settings()->set_balance(true);
  ASSERT_TRUE(render(request, &frame).ok());
  EXPECT_TRUE(cluster_->last_balance());
}

TEST_F(ServiceTest, ATokenIsAskedForWhenSet) {
  start("s3cret");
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
