// shardcast-view end to end, under Xvfb against a real localhost cluster (mpiexec: the server
// and two workers on llvmpipe). Synthetic input through xdotool: the first frame is the orbit's
// view 0; a drag orbits the camera (and keeps its distance) in reduced frames, the full frame
// follows at rest, and the window's screenshot shows the new view; the wheel zooms; a key
// switches the channel; q quits with 0; SIGTERM ends the server with 0. Every process the test starts is in a process group of its own and killed
// when the test ends, passed or failed (tests/support/process.h).

#include <fcntl.h>
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <poll.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "scene/image/image_io.h"
#include "tests/support/mpiexec.h"
#include "tests/support/process.h"

namespace {

using shardcast::testing::Process;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

const fs::path kScenesDir = SHARDCAST_SCENES_DIR;

struct Vec {
  double x = 0, y = 0, z = 0;
  static Vec of(const nlohmann::json& a) { return {a[0], a[1], a[2]}; }
  Vec operator-(const Vec& o) const { return {x - o.x, y - o.y, z - o.z}; }
  double length() const { return std::sqrt(x * x + y * y + z * z); }
};

// Pixels whose channels differ by more than `tolerance` in sum.
std::size_t differing_pixels(const shardcast::scene::Rgb8Image& a,
                             const shardcast::scene::Rgb8Image& b, int tolerance = 24) {
  std::size_t n = 0;
  for (std::size_t i = 0; i + 2 < a.rgb.size() && i + 2 < b.rgb.size(); i += 3) {
    int d = 0;
    for (int k = 0; k < 3; ++k) d += std::abs(int{a.rgb[i + k]} - int{b.rgb[i + k]});
    if (d > tolerance) ++n;
  }
  return n;
}

// Pixels that are not (nearly) the colour of the top-left corner: the background.
std::size_t foreground_pixels(const shardcast::scene::Rgb8Image& image) {
  std::size_t n = 0;
  for (std::size_t i = 0; i + 2 < image.rgb.size(); i += 3) {
    int d = 0;
    for (int k = 0; k < 3; ++k) d += std::abs(int{image.rgb[i + k]} - int{image.rgb[k]});
    if (d > 24) ++n;
  }
  return n;
}

class ViewerXvfb : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / fmt::format("shardcast_view_{}", getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    if (HasFailure()) {
      for (const char* name : {"xvfb.log", "server.log", "viewer.log"}) {
        std::fprintf(stderr, "---- %s ----\n%s\n", name,
                     shardcast::testing::read_text(dir_ / name).c_str());
      }
    }
    // Children first (the destructors kill their groups), then their files.
    viewer_ = Process();
    cluster_ = Process();
    xvfb_ = Process();
    // SHARDCAST_KEEP_TEST_FILES=1 keeps the screenshots and logs of a passing run, to look at.
    if (HasFailure() || std::getenv("SHARDCAST_KEEP_TEST_FILES") != nullptr) {
      std::fprintf(stderr, "test files kept in %s\n", dir_.c_str());
    } else {
      fs::remove_all(dir_);
    }
  }

  // Xvfb on a display it picks itself (-displayfd): parallel tests never collide.
  void start_xvfb() {
    int fds[2];
    ASSERT_EQ(pipe2(fds, O_CLOEXEC), 0);
    Process::Spawn spawn;
    spawn.argv = {"Xvfb",        "-displayfd", "3",   "-screen", "0",
                  "1024x768x24", "-nolisten",  "tcp", "-noreset"};
    spawn.stderr_path = dir_ / "xvfb.log";
    spawn.extra_fd = fds[1];
    xvfb_ = Process(spawn);
    close(fds[1]);
    ASSERT_TRUE(xvfb_.started());
    std::string number;
    pollfd p{fds[0], POLLIN, 0};
    const auto give_up = std::chrono::steady_clock::now() + 30s;
    while (std::chrono::steady_clock::now() < give_up && number.find('\n') == std::string::npos) {
      if (poll(&p, 1, 200) <= 0) continue;
      char c[16];
      const ssize_t n = read(fds[0], c, sizeof(c));
      if (n <= 0) break;
      number.append(c, static_cast<std::size_t>(n));
    }
    close(fds[0]);
    ASSERT_NE(number.find('\n'), std::string::npos) << "Xvfb did not report its display";
    display_ = fmt::format(":{}", number.substr(0, number.find('\n')));
  }

  // The server as rank 0 and two workers; returns once the port file names the port.
  // On `port` (0: any free one, written to the port file).
  void start_cluster(int port = 0) {
    const fs::path port_file = dir_ / "port";
    fs::remove(port_file);
    const std::string listen = fmt::format("localhost:{}", port);
    Process::Spawn spawn;
    // Every traversal, for the keys that switch among them.
    spawn.argv = shardcast::testing::mpiexec_line(
        {"--listen", listen, "--port-file", port_file.string(), "--scene-root",
         kScenesDir.string(), "--scene", "bunny.ply", "--traversal", "bvh,dda,pc,acd,eacd"},
        2);
    spawn.stderr_path = dir_ / "server.log";
    cluster_ = Process(spawn);
    ASSERT_TRUE(cluster_.started());
    const auto give_up = std::chrono::steady_clock::now() + 120s;
    for (;;) {
      const std::string text = shardcast::testing::read_text(port_file);
      if (text.find('\n') != std::string::npos) {
        port_ = std::stoi(text);
        break;
      }
      ASSERT_TRUE(cluster_.running())
          << "the cluster ended before listening, exit " << cluster_.exit_code().value_or(-1);
      ASSERT_LT(std::chrono::steady_clock::now(), give_up) << "no port file after 120 s";
      std::this_thread::sleep_for(100ms);
    }
  }

  void start_viewer(const std::vector<std::string>& extra = {}) {
    std::vector<std::string> env = {"DISPLAY=" + display_};
    // Under LeakSanitizer the known leaks of libraries the viewer uses (c-ares, Mesa: listed in
    // lsan_viewer.supp) are suppressed, for the viewer alone; its own code is never listed.
    const char* lsan = std::getenv("LSAN_OPTIONS");
    env.push_back(fmt::format("LSAN_OPTIONS={}{}suppressions={}:print_suppressions=0",
                              lsan != nullptr ? lsan : "", lsan != nullptr ? ":" : "",
                              SHARDCAST_VIEW_LSAN_SUPPRESSIONS));
    std::vector<std::string> argv = {SHARDCAST_VIEW, "--server", fmt::format("localhost:{}", port_),
                                     "--width", "640", "--height", "480", "--screenshot",
                                     (dir_ / "shot.png").string(), "--print-camera",
                                     "--connect-timeout", "120"};
    argv.insert(argv.end(), extra.begin(), extra.end());
    viewer_ =
        Process({.argv = argv,
                 .env = env,
                 .stderr_path = dir_ / "viewer.log",
                 .pipe_stdout = true});
    ASSERT_TRUE(viewer_.started());
  }

  // xdotool on our display; its stdout.
  std::string xdotool(const std::string& arguments) {
    std::vector<std::string> argv = shardcast::testing::words(arguments);
    argv.insert(argv.begin(), "xdotool");
    const auto r = shardcast::testing::run(argv, 30s, {"DISPLAY=" + display_});
    EXPECT_EQ(r.exit_code, 0) << "xdotool " << arguments << ": " << r.err;
    return r.out;
  }

  // The viewer's next JSON line that `accept`s, within `timeout`.
  std::optional<nlohmann::json> next_event(
      std::chrono::milliseconds timeout, const std::function<bool(const nlohmann::json&)>& accept) {
    const auto give_up = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          give_up - std::chrono::steady_clock::now());
      if (left.count() <= 0) return std::nullopt;
      std::optional<std::string> line = viewer_.read_line(left);
      if (!line) return std::nullopt;
      nlohmann::json event = nlohmann::json::parse(*line, nullptr, false);
      if (event.is_discarded()) {
        ADD_FAILURE() << "not JSON on the viewer's stdout: " << *line;
        continue;
      }
      if (event["event"] == "frame") last_frame_ = event;
      if (accept(event)) return event;
    }
  }

  // The frames that follow until none comes for `quiet`: the view has settled; the last one.
  nlohmann::json settle(std::chrono::milliseconds quiet = 1500ms) {
    while (next_event(quiet, [](const nlohmann::json& e) { return e["event"] == "frame"; })) {
    }
    return last_frame_;
  }

  // Presses s and waits for the file; moves it to `name` so the next one cannot overwrite it.
  shardcast::scene::Rgb8Image screenshot(const std::string& name) {
    xdotool(fmt::format("key --window {} s", window_));
    const auto event =
        next_event(30s, [](const nlohmann::json& e) { return e["event"] == "screenshot"; });
    EXPECT_TRUE(event.has_value()) << "no screenshot after s";
    const fs::path path = dir_ / name;
    std::error_code error;
    fs::rename(dir_ / "shot.png", path, error);
    EXPECT_FALSE(error) << error.message();
    auto image = shardcast::scene::read_png(path);
    EXPECT_TRUE(image.ok()) << image.status();
    return image.ok() ? *image : shardcast::scene::Rgb8Image{};
  }

  fs::path dir_;
  Process xvfb_, cluster_, viewer_;
  std::string display_;
  int port_ = 0;
  std::string window_;
  nlohmann::json last_frame_;
};

TEST_F(ViewerXvfb, DragOrbitsWheelZoomsKeysSwitchAndItAllEndsCleanly) {
  ASSERT_NO_FATAL_FAILURE(start_xvfb());
  ASSERT_NO_FATAL_FAILURE(start_cluster());
  // A frame-time target no frame here meets: every frame of a moving camera comes reduced
  // (the server's choice of how much depends on this machine's speed; that it reduces does not).
  ASSERT_NO_FATAL_FAILURE(start_viewer({"--target-ms", "2"}));

  // The first frame: the standard orbit's view 0, looking along -Z at the centre.
  const auto first =
      next_event(180s, [](const nlohmann::json& e) { return e["event"] == "frame"; });
  ASSERT_TRUE(first.has_value()) << "no frame from the viewer";
  window_ = xdotool("search --sync --name ^shardcast-view");
  window_ = window_.substr(0, window_.find('\n'));
  ASSERT_FALSE(window_.empty());
  const nlohmann::json before = settle();
  const Vec eye0 = Vec::of(before["eye"]), target = Vec::of(before["target"]);
  const double distance0 = (eye0 - target).length();
  EXPECT_NEAR(eye0.x, target.x, 1e-9 * distance0);
  EXPECT_NEAR(eye0.y, target.y, 1e-9 * distance0);
  EXPECT_GT(eye0.z, target.z);
  EXPECT_EQ(before["width"], 640);
  EXPECT_EQ(before["height"], 480);
  const shardcast::scene::Rgb8Image shot1 = screenshot("before.png");

  // Drag 200 px right and 40 px down, in steps as a hand would: the eye swings to -X and up.
  xdotool(fmt::format(
      "mousemove --window {0} 200 200 mousedown 1 sleep 0.1 mousemove --window {0} 260 212 "
      "sleep 0.1 mousemove --window {0} 330 226 sleep 0.1 mousemove --window {0} 400 240 "
      "sleep 0.1 mouseup 1",
      window_));
  const auto moved = next_event(60s, [&](const nlohmann::json& e) {
    return e["event"] == "frame" && (Vec::of(e["eye"]) - eye0).length() > 1e-6 * distance0;
  });
  ASSERT_TRUE(moved.has_value()) << "no frame with a new camera after the drag";
  // While the camera moved, frames came reduced; at rest, the full frame of the last camera.
  std::vector<nlohmann::json> during = {*moved};
  while (auto next = next_event(1500ms, [](const nlohmann::json& e) { return e["event"] == "frame"; })) {
    during.push_back(*next);
  }
  const nlohmann::json after = during.back();
  const auto reduced = std::find_if(during.begin(), during.end(), [](const nlohmann::json& e) {
    return e["reduction"].get<double>() > 1.0;
  });
  ASSERT_NE(reduced, during.end()) << "no reduced frame while the camera moved: " << moved->dump();
  EXPECT_LT((*reduced)["width"].get<int>(), 640) << reduced->dump();
  EXPECT_LT((*reduced)["height"].get<int>(), 480) << reduced->dump();
  EXPECT_EQ(after["reduction"], 1.0) << "the last frame at rest is not the full one: "
                                     << after.dump();
  EXPECT_EQ(after["width"], 640);
  EXPECT_EQ(after["height"], 480);
  EXPECT_GE(after["camera_id"].get<int>(), (*reduced)["camera_id"].get<int>());
  const Vec eye1 = Vec::of(after["eye"]);
  EXPECT_LT(eye1.x, target.x - 0.5 * distance0) << after.dump();  // 50 degrees of yaw
  EXPECT_GT(eye1.y, target.y) << after.dump();                    // 10 degrees of pitch
  EXPECT_NEAR((eye1 - target).length(), distance0, 1e-9 * distance0);
  EXPECT_GT(after["camera_id"].get<int>(), before["camera_id"].get<int>());
  const shardcast::scene::Rgb8Image shot2 = screenshot("after.png");

  ASSERT_EQ(shot1.width, 640u);
  ASSERT_EQ(shot1.height, 480u);
  ASSERT_EQ(shot2.width, shot1.width);
  ASSERT_EQ(shot2.height, shot1.height);
  const std::size_t pixels = std::size_t{shot1.width} * shot1.height;
  // The bunny covers a good part of the window; seen from 50 degrees away, much changes.
  EXPECT_GT(foreground_pixels(shot1), pixels / 20);
  EXPECT_GT(foreground_pixels(shot2), pixels / 20) << "the new view is blank";
  EXPECT_GT(differing_pixels(shot1, shot2), pixels / 50) << "the screenshots barely differ";

  // The wheel: two notches in bring the eye closer, same direction.
  xdotool(fmt::format("mousemove --window {} 320 240 click 4 click 4", window_));
  const auto zoomed = next_event(60s, [&](const nlohmann::json& e) {
    return e["event"] == "frame" && (Vec::of(e["eye"]) - target).length() < 0.95 * distance0;
  });
  EXPECT_TRUE(zoomed.has_value()) << "the wheel did not zoom in";

  // Keys: d for the depth channel, 2 for proximity clouds.
  xdotool(fmt::format("key --window {} d 2", window_));
  const auto switched = next_event(60s, [](const nlohmann::json& e) {
    return e["event"] == "frame" && e["channel"] == "CHANNEL_DEPTH" &&
           e["traversal"] == "TRAVERSAL_PC";
  });
  EXPECT_TRUE(switched.has_value()) << "d and 2 did not switch channel and traversal";

  // q quits with 0, promptly.
  xdotool(fmt::format("key --window {} q", window_));
  ASSERT_TRUE(viewer_.wait_for(20s)) << "the viewer did not quit after q";
  EXPECT_EQ(viewer_.exit_code(), 0);

  // SIGTERM to the server (rank 0, below mpiexec): it and its workers end, mpiexec with 0.
  const std::vector<pid_t> servers =
      shardcast::testing::descendants_running(cluster_.pid(), SHARDCAST_SERVER);
  ASSERT_EQ(servers.size(), 1u) << "shardcast-server not found below mpiexec";
  ASSERT_EQ(kill(servers[0], SIGTERM), 0);
  ASSERT_TRUE(cluster_.wait_for(60s)) << "mpiexec still running 60 s after SIGTERM";
  EXPECT_EQ(cluster_.exit_code(), 0);
  EXPECT_TRUE(shardcast::testing::descendants_running(cluster_.pid(), SHARDCAST_WORKER).empty());
}

// A server that goes away mid-stream and does not come back within --reconnect-for ends the
// viewer with an error (exit 1), not a hang.
TEST_F(ViewerXvfb, LosingTheServerIsAnError) {
  ASSERT_NO_FATAL_FAILURE(start_xvfb());
  ASSERT_NO_FATAL_FAILURE(start_cluster());
  ASSERT_NO_FATAL_FAILURE(start_viewer({"--reconnect-for", "3"}));
  ASSERT_TRUE(next_event(180s, [](const nlohmann::json& e) { return e["event"] == "frame"; }))
      << "no frame from the viewer";
  const std::vector<pid_t> servers =
      shardcast::testing::descendants_running(cluster_.pid(), SHARDCAST_SERVER);
  ASSERT_EQ(servers.size(), 1u);
  ASSERT_EQ(kill(servers[0], SIGTERM), 0);
  ASSERT_TRUE(viewer_.wait_for(30s)) << "the viewer hung after losing its server";
  EXPECT_EQ(viewer_.exit_code(), 1);
  EXPECT_NE(shardcast::testing::read_text(dir_ / "viewer.log").find("shardcast-view: "),
            std::string::npos);
  EXPECT_TRUE(cluster_.wait_for(60s));
}

// A server that goes away and comes back on its port: the viewer says it is reconnecting (its
// title, and a line on stdout), connects again, reopens the scene and shows frames again.
TEST_F(ViewerXvfb, TheViewerReconnectsWhenItsServerComesBack) {
  ASSERT_NO_FATAL_FAILURE(start_xvfb());
  ASSERT_NO_FATAL_FAILURE(start_cluster());
  ASSERT_NO_FATAL_FAILURE(start_viewer());
  ASSERT_TRUE(next_event(180s, [](const nlohmann::json& e) { return e["event"] == "frame"; }))
      << "no frame from the viewer";
  const int port = port_;
  const std::vector<pid_t> servers =
      shardcast::testing::descendants_running(cluster_.pid(), SHARDCAST_SERVER);
  ASSERT_EQ(servers.size(), 1u);
  ASSERT_EQ(kill(servers[0], SIGTERM), 0);
  ASSERT_TRUE(cluster_.wait_for(60s));
  const auto reconnecting = next_event(60s, [](const nlohmann::json& e) {
    return e["event"] == "reconnecting";
  });
  ASSERT_TRUE(reconnecting.has_value()) << "the viewer did not say it reconnects";
  EXPECT_NE((*reconnecting)["state"].get<std::string>().find("reconnecting to"),
            std::string::npos);
  ASSERT_NO_FATAL_FAILURE(start_cluster(port));
  ASSERT_TRUE(next_event(180s, [](const nlohmann::json& e) { return e["event"] == "frame"; }))
      << "no frame after the server came back";
  window_ = xdotool("search --sync --name ^shardcast-view");
  window_ = window_.substr(0, window_.find('\n'));
  ASSERT_FALSE(window_.empty());
  xdotool(fmt::format("key --window {} q", window_));
  ASSERT_TRUE(viewer_.wait_for(20s)) << "the viewer did not quit after q";
  EXPECT_EQ(viewer_.exit_code(), 0);
}

// Without a server the viewer reports the failure and exits non-zero instead of hanging.
TEST_F(ViewerXvfb, NoServerIsAnErrorNotAHang) {
  ASSERT_NO_FATAL_FAILURE(start_xvfb());
  port_ = 1;  // nothing listens on port 1 (root's tcpmux, never served here)
  viewer_ = Process({.argv = {SHARDCAST_VIEW, "--server", "localhost:1", "--connect-timeout", "2"},
                     .env = {"DISPLAY=" + display_,
                             fmt::format("LSAN_OPTIONS=suppressions={}:print_suppressions=0",
                                         SHARDCAST_VIEW_LSAN_SUPPRESSIONS)},
                     .stderr_path = dir_ / "viewer.log"});
  ASSERT_TRUE(viewer_.wait_for(30s)) << "the viewer hung without a server";
  EXPECT_EQ(viewer_.exit_code(), 1);
  EXPECT_NE(shardcast::testing::read_text(dir_ / "viewer.log").find("UNAVAILABLE"),
            std::string::npos);
}

}  // namespace
