#include "client/view/session.h"

#include <fmt/format.h>

#include <algorithm>
#include <string_view>
#include <utility>

namespace shardcast::view {
namespace {

namespace v1 = shardcast::v1;
using Clock = std::chrono::steady_clock;

// Bounded so a server that stops answering mid-call is reported, not waited on forever;
// opening a scene that is not open yet loads it on every worker, hence the long one.
constexpr std::chrono::milliseconds kStatusDeadline{10000};
constexpr std::chrono::milliseconds kOpenDeadline{300000};
// Each readiness poll is short so that stop() during the wait is noticed quickly.
constexpr std::chrono::milliseconds kHealthSlice{500};

// "OpenScene 'x': no scene..." with the gRPC status's code.
absl::Status with_call(std::string_view call, const grpc::Status& status) {
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      fmt::format("{}: {}", call, status.error_message()));
}

}  // namespace

Session::Session(SessionOptions options, std::function<void()> wake)
    : options_(std::move(options)), wake_(std::move(wake)) {}

Session::~Session() {
  stop();
  if (thread_.joinable()) thread_.join();
}

void Session::start() {
  thread_ = std::thread([this] { run(); });
}

void Session::stop() {
  std::lock_guard lock(mutex_);
  stopping_ = true;
  if (active_call_ != nullptr) active_call_->TryCancel();
  changed_.notify_all();
}

std::optional<v1::SceneInfo> Session::scene_info() const {
  std::lock_guard lock(mutex_);
  return scene_;
}

void Session::post(const v1::InteractRequest& request) {
  std::lock_guard lock(mutex_);
  pending_ = request;
  pending_posted_at_ = Clock::now();
  changed_.notify_all();
}

std::optional<ShownFrame> Session::take_frame() {
  std::lock_guard lock(mutex_);
  return std::exchange(newest_, std::nullopt);
}

bool Session::ended() const {
  std::lock_guard lock(mutex_);
  return ended_;
}

absl::Status Session::error() const {
  std::lock_guard lock(mutex_);
  return error_;
}

bool Session::track(grpc::ClientContext* context) {
  std::lock_guard lock(mutex_);
  active_call_ = context;
  if (context != nullptr && stopping_) context->TryCancel();
  return !stopping_;
}

namespace {

// A server gone or not serving (restarting, or its cluster recovering): worth connecting again.
bool worth_reconnecting(absl::StatusCode code) {
  return code == absl::StatusCode::kUnavailable || code == absl::StatusCode::kDeadlineExceeded ||
         code == absl::StatusCode::kAborted;
}

}  // namespace

void Session::run() {
  bool connected_once = false;
  std::optional<Clock::time_point> lost_at;
  std::chrono::milliseconds backoff{500};
  for (int attempt = 1;; ++attempt) {
    absl::Status status = connect();
    if (status.ok()) {
      connected_once = true;
      lost_at.reset();
      backoff = std::chrono::milliseconds(500);
      attempt = 1;
      set_state("");
      status = stream();
    }
    const bool stopped = !track(nullptr);
    // The first connection's failure is the user's to see at once (a wrong address).
    if (stopped || !connected_once || !worth_reconnecting(status.code())) {
      finish(std::move(status));
      return;
    }
    if (!lost_at) lost_at = Clock::now();
    if (Clock::now() - *lost_at > options_.reconnect_for) {
      finish(absl::Status(status.code(),
                          fmt::format("{} (gone for more than {} s)", std::string(status.message()),
                                      options_.reconnect_for.count() / 1000)));
      return;
    }
    set_state(fmt::format("reconnecting to {} (attempt {}, in {:.1f} s): {}",
                          options_.connect.server, attempt,
                          static_cast<double>(backoff.count()) / 1000.0, std::string(status.message())));
    if (!pause(backoff)) {
      finish(absl::OkStatus());
      return;
    }
    backoff = std::min(2 * backoff, std::chrono::milliseconds(8000));
    std::lock_guard lock(mutex_);
    stream_over_ = false;
    posted_at_.clear();
    if (!pending_ && last_written_) {
      pending_ = last_written_;  // the view the window shows, on the new stream
      pending_posted_at_ = Clock::now();
    }
  }
}

void Session::set_state(std::string state) {
  {
    std::lock_guard lock(mutex_);
    state_ = std::move(state);
  }
  wake_();
}

std::string Session::state() const {
  std::lock_guard lock(mutex_);
  return state_;
}

bool Session::pause(std::chrono::milliseconds time) {
  std::unique_lock lock(mutex_);
  return !changed_.wait_for(lock, time, [&] { return stopping_; });
}

void Session::finish(absl::Status status) {
  {
    std::lock_guard lock(mutex_);
    ended_ = true;
    // Whatever a call reported after stop() cancelled it is the cancel, not the server.
    error_ = stopping_ ? absl::OkStatus() : std::move(status);
  }
  wake_();
}

absl::Status Session::connect() {
  absl::StatusOr<client::Connection> connection = client::Connection::open(options_.connect);
  if (!connection.ok()) return connection.status();
  connection_ = std::move(*connection);

  const Clock::time_point give_up =
      Clock::now() + (scene_ ? std::min(options_.connect_timeout, options_.reconnect_for)
                             : options_.connect_timeout);
  for (;;) {
    if (!track(nullptr)) return absl::CancelledError("stopped");
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(give_up - Clock::now());
    const absl::Status serving = connection_->wait_until_serving(
        std::clamp(left, std::chrono::milliseconds(1), kHealthSlice));
    if (serving.ok()) break;
    if (Clock::now() >= give_up) {
      return absl::Status(
          serving.code(),
          fmt::format("{} did not become ready in {} ms: {}", options_.connect.server,
                      options_.connect_timeout.count(), std::string(serving.message())));
    }
  }

  std::string scene = options_.scene;
  if (scene.empty()) {
    std::unique_ptr<grpc::ClientContext> context = connection_->context(kStatusDeadline);
    if (!track(context.get())) return absl::CancelledError("stopped");
    v1::ServerStatus status;
    const grpc::Status result =
        connection_->stub().GetStatus(context.get(), v1::GetStatusRequest(), &status);
    track(nullptr);
    if (!result.ok()) return with_call("GetStatus", result);
    if (status.scene().empty()) {
      return absl::FailedPreconditionError("the server has no scene open; name one with --scene");
    }
    scene = status.scene();
  }

  // OpenScene of the scene that is open only returns its info: that is how the viewer learns
  // the bounds it orbits about.
  std::unique_ptr<grpc::ClientContext> context = connection_->context(kOpenDeadline);
  if (!track(context.get())) return absl::CancelledError("stopped");
  v1::OpenSceneRequest request;
  request.set_scene(scene);
  v1::SceneInfo info;
  const grpc::Status result = connection_->stub().OpenScene(context.get(), request, &info);
  track(nullptr);
  if (!result.ok()) return with_call(fmt::format("OpenScene '{}'", scene), result);
  {
    std::lock_guard lock(mutex_);
    scene_ = std::move(info);
  }
  wake_();
  return absl::OkStatus();
}

absl::Status Session::stream() {
  std::unique_ptr<grpc::ClientContext> context = connection_->context();
  if (!track(context.get())) return absl::CancelledError("stopped");
  std::unique_ptr<grpc::ClientReaderWriter<v1::InteractRequest, v1::Frame>> stream =
      connection_->stub().Interact(context.get());

  absl::Status reader_error;
  std::thread reader([&] {
    v1::Frame frame;
    while (stream->Read(&frame)) {
      absl::StatusOr<std::vector<std::uint8_t>> rgba = client::decode_rgba8(frame);
      if (!rgba.ok()) {
        reader_error = absl::Status(
            rgba.status().code(),
            fmt::format("frame {}: {}", frame.sequence(), std::string(rgba.status().message())));
        context->TryCancel();
        break;
      }
      const Clock::time_point decoded = Clock::now();
      frame.clear_data();
      {
        std::lock_guard lock(mutex_);
        ShownFrame shown;
        if (auto it = posted_at_.find(frame.camera_id()); it != posted_at_.end()) {
          shown.latency_ms =
              std::chrono::duration<double, std::milli>(decoded - it->second).count();
        }
        // Frames come in camera_id order, so older cameras will never get one.
        posted_at_.erase(posted_at_.begin(), posted_at_.upper_bound(frame.camera_id()));
        shown.frame = std::move(frame);
        shown.rgba = std::move(*rgba);
        newest_ = std::move(shown);
      }
      frame = v1::Frame();
      wake_();
    }
    std::lock_guard lock(mutex_);
    stream_over_ = true;
    changed_.notify_all();
  });

  for (;;) {
    v1::InteractRequest request;
    {
      std::unique_lock lock(mutex_);
      changed_.wait(lock, [&] { return stopping_ || stream_over_ || pending_.has_value(); });
      if (stopping_ || stream_over_) break;
      request = std::move(*pending_);
      pending_.reset();
      last_written_ = request;
      request.set_camera_id(next_camera_id_++);
      posted_at_[request.camera_id()] = pending_posted_at_;
    }
    // A failed write means the call is over; the reader sees that too and Finish says why.
    if (!stream->Write(request)) break;
  }
  // Stopping: stop() has cancelled the call, which ends the reader's Read. Otherwise the call
  // is over already and its status, the server's, must not become a cancel.
  reader.join();
  const grpc::Status status = stream->Finish();
  track(nullptr);
  if (!reader_error.ok()) return reader_error;
  if (status.ok()) return absl::UnavailableError("the server ended the Interact stream");
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                      fmt::format("the Interact stream ended: {}", status.error_message()));
}

}  // namespace shardcast::view
