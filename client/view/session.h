#pragma once
// The viewer's side of the service, off the UI thread: connecting (health, the open scene and
// its bounds), then one Interact stream for the whole session.
//
// Threads: the UI posts requests (post(); the latest wins: a request posted while the previous
// one is still unsent replaces it, as the server itself does with pending cameras); the session
// thread connects and then writes each new request with an increasing camera_id; a reader
// thread reads frames, decodes them to RGBA8 and leaves the newest for the UI (take_frame()),
// waking it with `wake`. Decoding off the UI thread keeps the window responsive while a JPEG
// or PNG is decoded.
//
// Ending: stop() cancels whatever call is in flight (ClientContext::TryCancel), so no blocking
// gRPC call outlives it and the destructor's joins return promptly. A server that goes away
// (or is not serving while its cluster recovers from a lost worker) is connected to again,
// after 0.5, 1, 2... 8 s, its scene reopened and the last camera sent again; state() says so
// meanwhile. A server error, or a server gone for longer than `reconnect_for`, ends the session
// with that status (error()); a stop() ends it with OK.

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "client/connection.h"
#include "shardcast/v1/shardcast.grpc.pb.h"

namespace shardcast::view {

struct SessionOptions {
  client::ConnectOptions connect;
  std::string scene;                                 // empty: the scene the server has open
  std::chrono::milliseconds connect_timeout{60000};  // until the server is SERVING
  // How long a server that went away is tried again before the session ends with its error.
  std::chrono::milliseconds reconnect_for{300000};
};

// A decoded frame for the window.
struct ShownFrame {
  shardcast::v1::Frame frame;      // everything but `data` (moved out into rgba)
  std::vector<std::uint8_t> rgba;  // width * height * 4, row 0 at the top
  double latency_ms = 0.0;         // its camera posted -> decoded
};

class Session {
 public:
  // `wake` is called from the session's threads whenever there is news for the UI (scene info,
  // a frame, the end); it must be cheap and thread-safe (glfwPostEmptyEvent).
  Session(SessionOptions options, std::function<void()> wake);
  ~Session();  // stop() and join
  Session(const Session&) = delete;
  Session& operator=(const Session&) = delete;

  void start();
  void stop();

  // Set once connected (the scene is open and the stream may be fed).
  std::optional<shardcast::v1::SceneInfo> scene_info() const;
  // The latest request wins; camera_id is filled in by the session.
  void post(const shardcast::v1::InteractRequest& request);
  // The newest decoded frame since the last call, if any.
  std::optional<ShownFrame> take_frame();
  // Whether the session has ended, and how: OK after stop(), the error otherwise.
  bool ended() const;
  absl::Status error() const;
  // Empty while streaming; otherwise what the session is doing ("reconnecting in 2 s: ...").
  std::string state() const;

 private:
  void run();
  absl::Status connect();
  absl::Status stream();
  // Makes `context` the call stop() cancels; false when stop() came first.
  bool track(grpc::ClientContext* context);
  void finish(absl::Status status);
  void set_state(std::string state);
  // Sleeps `time`, or less when stop() comes first; false then.
  bool pause(std::chrono::milliseconds time);

  const SessionOptions options_;
  const std::function<void()> wake_;
  std::optional<client::Connection> connection_;
  std::thread thread_;

  mutable std::mutex mutex_;
  std::condition_variable changed_;
  bool stopping_ = false;
  bool ended_ = false;
  absl::Status error_;
  grpc::ClientContext* active_call_ = nullptr;  // under mutex_
  std::optional<shardcast::v1::SceneInfo> scene_;
  std::optional<shardcast::v1::InteractRequest> pending_;  // posted, not yet written
  std::optional<shardcast::v1::InteractRequest> last_written_;  // sent again on a new stream
  std::string state_;
  bool stream_over_ = false;                               // the reader saw the end
  std::uint64_t next_camera_id_ = 1;
  // When each written camera was posted, for the latency of its frame.
  std::map<std::uint64_t, std::chrono::steady_clock::time_point> posted_at_;
  std::chrono::steady_clock::time_point pending_posted_at_;
  std::optional<ShownFrame> newest_;
};

}  // namespace shardcast::view
