#pragma once
// The camera updates of one Interact stream, read on a thread of their own so that the stream's
// frames are made while the client sends: the latest update wins (a client that moves faster
// than frames are made skips the cameras in between, never queues them). Each update is
// checked as it is read; the first bad one ends the reads, and the stream ends with its error.

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "shardcast/v1/shardcast.grpc.pb.h"

namespace shardcast::server {

template <typename Update>
class CameraUpdates {
 public:
  using Clock = std::chrono::steady_clock;
  using Stream = grpc::ServerReaderWriter<shardcast::v1::Frame, shardcast::v1::InteractRequest>;
  // An update as read, checked, and when it came; an error refuses it (and ends the reads).
  using Check = std::function<absl::StatusOr<Update>(const shardcast::v1::InteractRequest&,
                                                     Clock::time_point received)>;

  // What a wait ended on.
  struct Event {
    std::optional<Update> update;  // the latest update, taken
    bool reads_done = false;       // the client has sent its last update (or left)
    absl::Status refused;          // the reads ended on a bad update: the stream's error
  };

  // Starts reading. camera_id must increase along the stream (INVALID_ARGUMENT otherwise).
  CameraUpdates(grpc::ServerContext& context, Stream& stream, Check check)
      : context_(context),
        reader_([this, &stream, check = std::move(check)] { read(stream, check); }) {}

  // The reader may still be blocked in Read (a client that keeps its stream open after an
  // error of ours): it has a moment to see the client's end, then the call is cancelled.
  ~CameraUpdates() {
    {
      std::unique_lock lock(mutex_);
      if (!changed_.wait_for(lock, std::chrono::seconds(1), [&] { return reads_done_; })) {
        context_.TryCancel();
      }
    }
    reader_.join();
  }
  CameraUpdates(const CameraUpdates&) = delete;
  CameraUpdates& operator=(const CameraUpdates&) = delete;

  // Waits until an update comes, the reads end or `until`, whichever is first.
  Event wait_until(Clock::time_point until) {
    std::unique_lock lock(mutex_);
    changed_.wait_until(lock, until, [&] { return latest_ || reads_done_; });
    Event event;
    event.update = std::exchange(latest_, std::nullopt);
    event.reads_done = reads_done_;
    event.refused = refused_;
    return event;
  }

 private:
  void read(Stream& stream, const Check& check) {
    std::uint64_t last_id = 0;
    bool first = true;
    shardcast::v1::InteractRequest request;
    while (stream.Read(&request)) {
      const Clock::time_point received = Clock::now();
      absl::StatusOr<Update> update =
          !first && request.camera_id() <= last_id
              ? absl::InvalidArgumentError("camera_id " + std::to_string(request.camera_id()) +
                                           " follows " + std::to_string(last_id) +
                                           ": the ids of a stream must increase")
              : check(request, received);
      std::lock_guard lock(mutex_);
      if (!update.ok()) {
        refused_ =
            absl::Status(update.status().code(), "camera " + std::to_string(request.camera_id()) +
                                                     ": " + std::string(update.status().message()));
        break;
      }
      latest_ = *std::move(update);
      last_id = request.camera_id();
      first = false;
      changed_.notify_one();
    }
    std::lock_guard lock(mutex_);
    reads_done_ = true;
    changed_.notify_one();
  }

  grpc::ServerContext& context_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::optional<Update> latest_;
  bool reads_done_ = false;
  absl::Status refused_;
  std::thread reader_;  // last: it starts once the state above is there
};

}  // namespace shardcast::server
