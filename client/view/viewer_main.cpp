// shardcast-view: the interactive remote viewer. A GLFW window shows the newest frame of an
// Interact stream; the mouse orbits (drag) and zooms (wheel), keys switch what is rendered.
//
//   shardcast-view --server HOST:PORT [--scene NAME] [--width 640 --height 480]
//                  [--encoding auto|raw|png|jpeg] [--screenshot FILE] [--print-camera]
//                  [--target-ms 50] [--max-reduction 8] [--rest-ms 100]
//
// While the camera moves the server renders reduced frames (fewer pixels) to meet --target-ms,
// and the full frame once the camera has rested; the window stretches whatever comes over it.
//
// Keys: 1-5 traversal DDA / PC / ACD / EACD / BVH; c, d, p channel colour / depth / primid; + and -
// the resolution scale (25% steps of the window); r back to orbit view 0; s a screenshot of the
// window (PNG, to --screenshot); q or Esc quits.
//
// The window shows a checkerboard until the first frame. The title carries the numbers (frames
// per second, latency from camera posted to frame decoded, traversal, channel, size, the
// reduction of a reduced frame, every rank's busy time); the bars along the bottom are the
// ranks' busy times as a share of the cluster's frame time. The GL is OpenGL 2.1's fixed
// function on purpose: a textured quad and a few rectangles need no shaders and no GL loader,
// and every Mesa driver (llvmpipe under Xvfb included) has it.
//
// Standard output is for programs (tests): with --print-camera one JSON line per frame shown
// with its resolved camera, and one JSON line per screenshot written. Exit codes: 0 quit by the
// user (or --exit-after-frames), 1 a server error, a lost server or no display, 2 bad flags.

#include <GLFW/glfw3.h>
#include <dlfcn.h>
#include <fmt/format.h>
#include <link.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <system_error>
#include <vector>

#include "client/connection.h"
#include "client/view/orbit_control.h"
#include "client/view/session.h"
#include "proto/address.h"
#include "proto/convert.h"
#include "scene/image/image_io.h"

namespace shardcast::view {
namespace {

namespace v1 = shardcast::v1;
using Clock = std::chrono::steady_clock;

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;

struct Options {
  SessionOptions session;
  int width = 640;
  int height = 480;
  std::string encoding = "auto";
  int jpeg_quality = 90;
  std::string traversal;  // empty: the scene's default
  std::string channel = "color";
  std::filesystem::path screenshot = "shardcast-view.png";
  bool print_camera = false;
  std::uint64_t exit_after_frames = 0;  // 0: run until quit
  double connect_timeout_s = 60.0;
  // The InteractRequest's interaction fields; 0: the server's defaults (50 ms, 8, 100 ms).
  double target_ms = 0.0;
  double max_reduction = 0.0;
  double rest_ms = 0.0;
};

v1::Traversal traversal_for_key(unsigned int key) {
  switch (key) {
    case '1':
      return v1::TRAVERSAL_DDA;
    case '2':
      return v1::TRAVERSAL_PC;
    case '3':
      return v1::TRAVERSAL_ACD;
    case '4':
      return v1::TRAVERSAL_EACD;
    case '5':
      return v1::TRAVERSAL_BVH;
    default:
      return v1::TRAVERSAL_UNSPECIFIED;
  }
}

// "TRAVERSAL_EACD" -> "EACD" for the title.
std::string short_name(const std::string& enum_name) {
  const auto underscore = enum_name.find('_');
  return underscore == std::string::npos ? enum_name : enum_name.substr(underscore + 1);
}

nlohmann::json to_json(const v1::Vec3& v) { return nlohmann::json::array({v.x(), v.y(), v.z()}); }

class Viewer {
 public:
  Viewer(GLFWwindow* window, const Options& options, Session& session)
      : window_(window), options_(options), session_(session) {
    // The flags were checked against these names (main), so the parses succeed.
    settings_.set_traversal(
        wire::parse_traversal(options.traversal).value_or(v1::TRAVERSAL_UNSPECIFIED));
    format_.set_channel(wire::parse_channel(options.channel).value_or(v1::CHANNEL_COLOR));
    // Raw frames cost nothing to decode but are 4 bytes a pixel: right over loopback, too big
    // for a real network, where JPEG's tenth of the bytes wins.
    const std::string encoding =
        options.encoding != "auto"                          ? options.encoding
        : wire::is_loopback(options.session.connect.server) ? "raw"
                                                            : "jpeg";
    format_.set_encoding(wire::parse_encoding(encoding).value_or(v1::ENCODING_JPEG));
    format_.set_jpeg_quality(static_cast<std::uint32_t>(options.jpeg_quality));

    glfwSetWindowUserPointer(window_, this);
    glfwSetCharCallback(window_, [](GLFWwindow* w, unsigned int c) { self(w).on_char(c); });
    glfwSetKeyCallback(window_, [](GLFWwindow* w, int key, int, int action, int) {
      if (key == GLFW_KEY_ESCAPE && action == GLFW_PRESS) glfwSetWindowShouldClose(w, GLFW_TRUE);
    });
    glfwSetMouseButtonCallback(window_, [](GLFWwindow* w, int button, int action, int) {
      if (button == GLFW_MOUSE_BUTTON_LEFT) self(w).on_left_button(action == GLFW_PRESS);
    });
    glfwSetCursorPosCallback(window_,
                             [](GLFWwindow* w, double x, double y) { self(w).on_cursor(x, y); });
    glfwSetScrollCallback(window_, [](GLFWwindow* w, double, double dy) {
      if (auto& orbit = self(w).orbit_) orbit->zoom(dy);
    });
    make_checkerboard();
  }

  ~Viewer() {
    const GLuint textures[] = {frame_texture_, checker_texture_};
    glDeleteTextures(2, textures);
  }

  // One turn of the event loop: what the session brought, the next request, the picture.
  void tick() {
    if (!orbit_) {
      if (std::optional<v1::SceneInfo> info = session_.scene_info()) {
        orbit_.emplace(wire::from_proto(info->bounds()));
        scene_name_ = info->scene();
        max_side_ = info->max_side();
        served_.assign(info->traversals().begin(), info->traversals().end());
      }
    }
    post_if_changed();
    if (std::optional<ShownFrame> shown = session_.take_frame()) show(std::move(*shown));
    draw();
    if (screenshot_wanted_) {
      screenshot_wanted_ = false;
      screenshot();
    }
    glfwSwapBuffers(window_);
    update_title();
  }

 private:
  static Viewer& self(GLFWwindow* window) {
    return *static_cast<Viewer*>(glfwGetWindowUserPointer(window));
  }

  std::string served_names() const {
    std::string names;
    for (int t : served_) {
      names += (names.empty() ? "" : ", ") +
               short_name(v1::Traversal_Name(static_cast<v1::Traversal>(t)));
    }
    return names;
  }

  // Printable commands come as characters, not key codes, so they follow the user's keyboard
  // layout and '+' is '+' whichever key makes it.
  void on_char(unsigned int c) {
    if (const v1::Traversal t = traversal_for_key(c); t != v1::TRAVERSAL_UNSPECIFIED) {
      // A traversal the server does not serve would end the stream with INVALID_ARGUMENT.
      if (!served_.empty() && std::find(served_.begin(), served_.end(), t) == served_.end()) {
        spdlog::warn("{} is not served by this server; it serves {}",
                     short_name(v1::Traversal_Name(t)), served_names());
        return;
      }
      settings_.set_traversal(t);
      return;
    }
    switch (c) {
      case 'c':
        format_.set_channel(v1::CHANNEL_COLOR);
        break;
      case 'd':
        format_.set_channel(v1::CHANNEL_DEPTH);
        break;
      case 'p':
        format_.set_channel(v1::CHANNEL_PRIMID);
        break;
      case '+':
      case '=':
        if (orbit_) orbit_->step_scale(+1);
        break;
      case '-':
        if (orbit_) orbit_->step_scale(-1);
        break;
      case 'r':
        if (orbit_) orbit_->reset();
        break;
      case 's':
        screenshot_wanted_ = true;
        break;
      case 'q':
        glfwSetWindowShouldClose(window_, GLFW_TRUE);
        break;
      default:
        break;
    }
  }

  void on_left_button(bool pressed) {
    dragging_ = pressed;
    if (pressed) glfwGetCursorPos(window_, &last_x_, &last_y_);
  }

  void on_cursor(double x, double y) {
    if (dragging_ && orbit_) orbit_->drag(x - last_x_, y - last_y_);
    last_x_ = x;
    last_y_ = y;
  }

  // The latest camera and settings; the session sends it only if it differs from the last.
  void post_if_changed() {
    if (!orbit_) return;
    int width = 0, height = 0;
    glfwGetFramebufferSize(window_, &width, &height);
    v1::InteractRequest request;
    *request.mutable_camera() =
        wire::to_proto(orbit_->camera(static_cast<std::uint32_t>(std::max(width, 0)),
                                      static_cast<std::uint32_t>(std::max(height, 0)), max_side_));
    *request.mutable_settings() = settings_;
    *request.mutable_format() = format_;
    request.set_target_frame_ms(options_.target_ms);
    request.set_max_reduction(options_.max_reduction);
    request.set_rest_ms(options_.rest_ms);
    std::string bytes = request.SerializeAsString();
    if (bytes == last_posted_) return;
    last_posted_ = std::move(bytes);
    session_.post(request);
  }

  void show(ShownFrame shown) {
    const v1::Frame& frame = shown.frame;
    if (frame_texture_ == 0) glGenTextures(1, &frame_texture_);
    glBindTexture(GL_TEXTURE_2D, frame_texture_);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    // A frame at a reduced resolution scale is stretched over the window: smoothly, except the
    // primid picture, whose colours are ids that a blend of two would misname.
    const GLint filter = frame.format().channel() == v1::CHANNEL_PRIMID ? GL_NEAREST : GL_LINEAR;
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, filter);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, filter);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_CLAMP_TO_EDGE);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_CLAMP_TO_EDGE);
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, static_cast<GLsizei>(frame.width()),
                 static_cast<GLsizei>(frame.height()), 0, GL_RGBA, GL_UNSIGNED_BYTE,
                 shown.rgba.data());
    if (const GLenum error = glGetError(); error != GL_NO_ERROR) {
      spdlog::warn("uploading a {}x{} frame: GL error 0x{:04x}", frame.width(), frame.height(),
                   error);
    }

    const Clock::time_point now = Clock::now();
    shown_at_.push_back(now);
    while (shown_at_.size() > 2 && now - shown_at_.front() > std::chrono::seconds(1)) {
      shown_at_.pop_front();
    }
    latency_ms_ = shown.latency_ms;
    ++frames_shown_;
    if (options_.print_camera) {
      const v1::Camera& camera = frame.camera();
      const nlohmann::json line = {
          {"event", "frame"},
          {"sequence", frame.sequence()},
          {"camera_id", frame.camera_id()},
          {"eye", to_json(camera.eye())},
          {"target", to_json(camera.target())},
          {"up", to_json(camera.up())},
          {"fov_y_deg", camera.fov_y_deg()},
          {"width", frame.width()},
          {"height", frame.height()},
          {"reduction", frame.reduction()},
          {"traversal", v1::Traversal_Name(frame.settings().traversal())},
          {"channel", v1::Channel_Name(frame.format().channel())},
          {"latency_ms", shown.latency_ms},
          {"cluster_ms", frame.stats().cluster_ms()},
      };
      fmt::print("{}\n", line.dump());
      std::fflush(stdout);
    }
    last_ = std::move(shown.frame);
    has_frame_ = true;
    if (options_.exit_after_frames != 0 && frames_shown_ >= options_.exit_after_frames) {
      glfwSetWindowShouldClose(window_, GLFW_TRUE);
    }
  }

  void draw() {
    int width = 0, height = 0;
    glfwGetFramebufferSize(window_, &width, &height);
    glViewport(0, 0, width, height);
    glClearColor(0.08f, 0.08f, 0.1f, 1.0f);
    glClear(GL_COLOR_BUFFER_BIT);
    glMatrixMode(GL_PROJECTION);
    glLoadIdentity();
    // Window pixels, y downwards, as the mouse and the frames' rows are.
    glOrtho(0.0, width, height, 0.0, -1.0, 1.0);
    glMatrixMode(GL_MODELVIEW);
    glLoadIdentity();

    glEnable(GL_TEXTURE_2D);
    glColor4f(1.0f, 1.0f, 1.0f, 1.0f);
    if (has_frame_) {
      // The frame has the window's aspect unless the window changed since; fit it, centred.
      const double fw = last_.width(), fh = last_.height();
      const double fit = std::min(width / fw, height / fh);
      const float x0 = static_cast<float>(0.5 * (width - fit * fw));
      const float y0 = static_cast<float>(0.5 * (height - fit * fh));
      const float x1 = static_cast<float>(x0 + fit * fw), y1 = static_cast<float>(y0 + fit * fh);
      glBindTexture(GL_TEXTURE_2D, frame_texture_);
      quad(x0, y0, x1, y1, 1.0f, 1.0f);
    } else {
      glBindTexture(GL_TEXTURE_2D, checker_texture_);
      quad(0.0f, 0.0f, static_cast<float>(width), static_cast<float>(height),
           static_cast<float>(width) / (2 * kCheckerPixels),
           static_cast<float>(height) / (2 * kCheckerPixels));
    }
    glDisable(GL_TEXTURE_2D);
    if (has_frame_) draw_busy_bars(width, height);
  }

  static void quad(float x0, float y0, float x1, float y1, float s1, float t1) {
    glBegin(GL_QUADS);
    glTexCoord2f(0.0f, 0.0f);
    glVertex2f(x0, y0);
    glTexCoord2f(s1, 0.0f);
    glVertex2f(x1, y0);
    glTexCoord2f(s1, t1);
    glVertex2f(x1, y1);
    glTexCoord2f(0.0f, t1);
    glVertex2f(x0, y1);
    glEnd();
  }

  static void rect(float x0, float y0, float x1, float y1) {
    glBegin(GL_QUADS);
    glVertex2f(x0, y0);
    glVertex2f(x1, y0);
    glVertex2f(x1, y1);
    glVertex2f(x0, y1);
    glEnd();
  }

  // One bar per rank, bottom up, its length the rank's busy time over the cluster's frame time
  // across half the window: equal bars are a balanced frame, a short one an idle rank.
  void draw_busy_bars(int width, int height) {
    const auto& ranks = last_.stats().ranks();
    if (ranks.empty()) return;
    double full = last_.stats().cluster_ms();
    for (const v1::RankStats& r : ranks) full = std::max(full, r.busy_ms());
    if (!(full > 0.0)) return;
    constexpr float kBar = 6.0f, kGap = 2.0f, kMargin = 4.0f;
    static constexpr std::array<std::array<float, 3>, 6> kColours = {{{0.95f, 0.45f, 0.2f},
                                                                      {0.3f, 0.75f, 0.3f},
                                                                      {0.3f, 0.55f, 0.95f},
                                                                      {0.9f, 0.8f, 0.2f},
                                                                      {0.75f, 0.4f, 0.85f},
                                                                      {0.3f, 0.8f, 0.8f}}};
    const float track = 0.5f * static_cast<float>(width);
    glEnable(GL_BLEND);
    glBlendFunc(GL_SRC_ALPHA, GL_ONE_MINUS_SRC_ALPHA);
    for (int i = 0; i < ranks.size(); ++i) {
      const float y1 = static_cast<float>(height) - kMargin - static_cast<float>(i) * (kBar + kGap);
      const float y0 = y1 - kBar;
      glColor4f(0.0f, 0.0f, 0.0f, 0.5f);
      rect(kMargin, y0, kMargin + track, y1);
      const auto& c = kColours[static_cast<std::size_t>(i) % kColours.size()];
      glColor4f(c[0], c[1], c[2], 0.9f);
      const double share = std::clamp(ranks[i].busy_ms() / full, 0.0, 1.0);
      rect(kMargin, y0, kMargin + static_cast<float>(share) * track, y1);
    }
    glDisable(GL_BLEND);
  }

  static constexpr int kCheckerPixels = 32;  // one checker square, window pixels

  void make_checkerboard() {
    const std::array<std::uint8_t, 16> texels = {70, 70, 80, 255, 40, 40, 48, 255,
                                                 40, 40, 48, 255, 70, 70, 80, 255};
    glGenTextures(1, &checker_texture_);
    glBindTexture(GL_TEXTURE_2D, checker_texture_);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_S, GL_REPEAT);
    glTexParameteri(GL_TEXTURE_2D, GL_TEXTURE_WRAP_T, GL_REPEAT);
    // 2x2 texels repeating every 2 checker squares.
    glTexImage2D(GL_TEXTURE_2D, 0, GL_RGBA8, 2, 2, 0, GL_RGBA, GL_UNSIGNED_BYTE, texels.data());
  }

  // The back buffer as drawn, before the swap: exactly the picture the user sees.
  void screenshot() {
    int width = 0, height = 0;
    glfwGetFramebufferSize(window_, &width, &height);
    if (width <= 0 || height <= 0) return;
    scene::Rgb8Image image;
    image.width = static_cast<std::uint32_t>(width);
    image.height = static_cast<std::uint32_t>(height);
    std::vector<std::uint8_t> rows(3 * image.width * image.height);
    glReadBuffer(GL_BACK);
    glPixelStorei(GL_PACK_ALIGNMENT, 1);
    glReadPixels(0, 0, width, height, GL_RGB, GL_UNSIGNED_BYTE, rows.data());
    // GL's row 0 is the bottom; the image's is the top.
    image.rgb.resize(rows.size());
    const std::size_t stride = 3 * image.width;
    for (std::size_t y = 0; y < image.height; ++y) {
      std::copy_n(rows.data() + (image.height - 1 - y) * stride, stride,
                  image.rgb.data() + y * stride);
    }
    absl::StatusOr<std::vector<std::uint8_t>> png = scene::encode_png(image);
    if (!png.ok()) {
      spdlog::error("screenshot: {}", client::describe(png.status()));
      return;
    }
    // Written aside and renamed, so whoever waits for the file never reads half of it.
    const std::filesystem::path& path = options_.screenshot;
    std::filesystem::path partial = path;
    partial += ".partial";
    {
      std::ofstream out(partial, std::ios::binary | std::ios::trunc);
      out.write(reinterpret_cast<const char*>(png->data()),
                static_cast<std::streamsize>(png->size()));
      if (!out) {
        spdlog::error("screenshot: cannot write {}", partial.string());
        return;
      }
    }
    std::error_code error;
    std::filesystem::rename(partial, path, error);
    if (error) {
      spdlog::error("screenshot: cannot rename {} to {}: {}", partial.string(), path.string(),
                    error.message());
      return;
    }
    spdlog::info("screenshot {}x{} written to {}", width, height, path.string());
    const nlohmann::json line = {{"event", "screenshot"},
                                 {"path", path.string()},
                                 {"width", width},
                                 {"height", height},
                                 {"sequence", has_frame_ ? last_.sequence() : 0}};
    fmt::print("{}\n", line.dump());
    std::fflush(stdout);
  }

  // At most four times a second: a window manager repaints its title bar on every change.
  void update_title() {
    const Clock::time_point now = Clock::now();
    if (now - titled_at_ < std::chrono::milliseconds(250)) return;
    titled_at_ = now;
    std::string title;
    if (const std::string state = session_.state(); !state.empty()) {
      title = "shardcast-view | " + state;
      if (state != shown_state_) {
        // For scripts (and the tests): the state changes on stdout with the frames.
        fmt::print("{}\n", nlohmann::json{{"event", "reconnecting"}, {"state", state}}.dump());
        std::fflush(stdout);
      }
      shown_state_ = state;
    } else if (!has_frame_) {
      title = fmt::format("shardcast-view | {} {}",
                          orbit_ ? "waiting for a frame from" : "connecting to",
                          options_.session.connect.server);
    } else {
      double fps = 0.0;
      if (shown_at_.size() >= 2) {
        const double span =
            std::chrono::duration<double>(shown_at_.back() - shown_at_.front()).count();
        if (span > 0.0) fps = static_cast<double>(shown_at_.size() - 1) / span;
      }
      if (now - shown_at_.back() > std::chrono::seconds(1)) fps = 0.0;  // idle: nothing moves
      // While the camera moves the server reduces its frames; the title says by how much.
      const std::string reduced =
          last_.reduction() > 1.0 ? fmt::format(" reduced 1/{:.1f}", last_.reduction()) : "";
      title = fmt::format(
          "shardcast-view {} | {:.1f} fps | {:.0f} ms | {} {} {}x{} ({:.0f}%){} | busy",
          scene_name_, fps, latency_ms_,
          short_name(v1::Traversal_Name(last_.settings().traversal())),
          short_name(v1::Channel_Name(last_.format().channel())), last_.width(), last_.height(),
          orbit_ ? 100.0 * orbit_->scale() : 100.0, reduced);
      for (const v1::RankStats& r : last_.stats().ranks()) {
        title += fmt::format(" r{} {:.1f}", r.rank(), r.busy_ms());
      }
      title += " ms";
    }
    glfwSetWindowTitle(window_, title.c_str());
  }

  GLFWwindow* window_;
  const Options& options_;
  Session& session_;
  std::optional<OrbitControl> orbit_;
  std::string scene_name_;
  std::uint32_t max_side_ = 0;
  std::vector<int> served_;  // the traversals the scene's server serves (v1::Traversal)
  v1::RenderSettings settings_;
  v1::FrameFormat format_;
  std::string last_posted_;

  bool dragging_ = false;
  double last_x_ = 0.0, last_y_ = 0.0;
  bool screenshot_wanted_ = false;

  GLuint frame_texture_ = 0;
  GLuint checker_texture_ = 0;
  v1::Frame last_;  // the frame shown (without its pixels)
  bool has_frame_ = false;
  std::uint64_t frames_shown_ = 0;
  std::deque<Clock::time_point> shown_at_;  // the last second's frames, for frames/s
  double latency_ms_ = 0.0;
  Clock::time_point titled_at_{};
  std::string shown_state_;
};

// Sanitizer builds only: keeps every shared object loaded now (Mesa's DRI driver and its LLVM,
// once a context exists) loaded until exit. glfwTerminate closes the display, which unloads the
// driver; LeakSanitizer, reporting at exit, then sees the driver's lifetime allocations from
// frames of an unloaded module, unreachable and nameless to any suppression. Kept loaded, they
// stay reachable from the driver's globals, as they are for the process's whole life.
#if defined(__SANITIZE_ADDRESS__)
#define SHARDCAST_VIEW_ASAN 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define SHARDCAST_VIEW_ASAN 1
#endif
#endif
void pin_loaded_libraries() {
#ifdef SHARDCAST_VIEW_ASAN
  dl_iterate_phdr(
      [](dl_phdr_info* info, std::size_t, void*) {
        if (info->dlpi_name != nullptr && info->dlpi_name[0] == '/') {
          dlopen(info->dlpi_name, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE);
        }
        return 0;
      },
      nullptr);
#endif
}

int run(const Options& options) {
  glfwSetErrorCallback(
      [](int code, const char* message) { spdlog::error("GLFW 0x{:x}: {}", code, message); });
  if (glfwInit() != GLFW_TRUE) {
    fmt::print(stderr, "shardcast-view: no display (GLFW could not start; is DISPLAY set?)\n");
    return kExitFailure;
  }
  GLFWwindow* window =
      glfwCreateWindow(options.width, options.height, "shardcast-view", nullptr, nullptr);
  if (window == nullptr) {
    fmt::print(stderr, "shardcast-view: cannot open a {}x{} OpenGL window\n", options.width,
               options.height);
    glfwTerminate();
    return kExitFailure;
  }
  glfwMakeContextCurrent(window);
  pin_loaded_libraries();
  glfwSwapInterval(1);
  spdlog::info("OpenGL {} on {}", reinterpret_cast<const char*>(glGetString(GL_VERSION)),
               reinterpret_cast<const char*>(glGetString(GL_RENDERER)));

  absl::Status ended;
  {
    // The session's threads wake the event loop; they are joined before GLFW goes away.
    Session session(options.session, [] { glfwPostEmptyEvent(); });
    Viewer viewer(window, options, session);
    session.start();
    while (!glfwWindowShouldClose(window)) {
      // Frames and the session's news arrive with an empty event; the timeout keeps the title's
      // frames/s honest when nothing arrives.
      glfwWaitEventsTimeout(0.25);
      if (session.ended()) break;
      viewer.tick();
    }
    session.stop();
    ended = session.error();
  }
  glfwDestroyWindow(window);
  glfwTerminate();
  if (!ended.ok()) {
    fmt::print(stderr, "shardcast-view: {}\n", client::describe(ended));
    return kExitFailure;
  }
  return 0;
}

}  // namespace
}  // namespace shardcast::view

int main(int argc, char** argv) {
  using shardcast::view::Options;
  Options options;
  CLI::App app{"shardcast-view: the interactive remote viewer of a shardcast server"};
  shardcast::client::add_connect_flags(app, options.session.connect);
  app.add_option("--scene", options.session.scene,
                 "scene to open (a name under the server's scene root); default: the open one");
  app.add_option("--width", options.width, "window width, pixels")
      ->check(CLI::Range(1, 16384))
      ->capture_default_str();
  app.add_option("--height", options.height, "window height, pixels")
      ->check(CLI::Range(1, 16384))
      ->capture_default_str();
  app.add_option("--encoding", options.encoding,
                 "frame encoding: auto (raw on localhost, jpeg otherwise), raw, png, jpeg")
      ->check(CLI::IsMember({"auto", "raw", "png", "jpeg"}))
      ->capture_default_str();
  app.add_option("--jpeg-quality", options.jpeg_quality, "JPEG quality, 1..100")
      ->check(CLI::Range(1, 100))
      ->capture_default_str();
  app.add_option("--traversal", options.traversal, "initial traversal (default: the scene's)")
      ->check(CLI::IsMember({"dda", "pc", "acd", "eacd", "bvh"}));
  app.add_option("--channel", options.channel, "initial channel")
      ->check(CLI::IsMember({"color", "depth", "primid"}))
      ->capture_default_str();
  app.add_option("--screenshot", options.screenshot, "PNG file the 's' key writes")
      ->capture_default_str();
  app.add_flag("--print-camera", options.print_camera,
               "print a JSON line with the camera of every frame shown");
  app.add_option("--exit-after-frames", options.exit_after_frames,
                 "quit after this many frames (0: never)");
  app.add_option("--connect-timeout", options.connect_timeout_s,
                 "seconds to wait for the server to be serving")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  app.add_option("--target-ms", options.target_ms,
                 "frame time asked for while the camera moves; the server reduces frames to "
                 "meet it (0: the server's default, 50 ms)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--max-reduction", options.max_reduction,
                 "the coarsest reduction allowed while moving (1: always full resolution; 0: "
                 "the server's default, 8)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--rest-ms", options.rest_ms,
                 "how long the camera rests before the full frame (0: the server's, 100 ms)")
      ->check(CLI::NonNegativeNumber);
  double reconnect_for_s = 300.0;
  app.add_option("--reconnect-for", reconnect_for_s,
                 "seconds a server that went away is connected to again (with backoff) before "
                 "the viewer gives up")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : shardcast::view::kExitUsage;
  }
  options.session.connect_timeout =
      std::chrono::milliseconds(static_cast<long long>(options.connect_timeout_s * 1000.0));
  options.session.reconnect_for =
      std::chrono::milliseconds(static_cast<long long>(reconnect_for_s * 1000.0));
  // Logs go to stderr: stdout carries the JSON lines.
  spdlog::set_default_logger(spdlog::stderr_color_mt("view"));
  return shardcast::view::run(options);
}
