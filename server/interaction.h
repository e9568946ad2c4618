#pragma once
// Interactive quality for an Interact stream: while the camera moves, frames are rendered at a
// reduction (the same camera, width and height divided by it) picked so that a frame meets the
// client's frame-time target; once the camera rests, the full frame follows. The way remote
// viewers stay fluid (ParaView's image reduction factor while interacting, VisIt's scalable
// rendering), with the reduction chosen from measured cost rather than fixed.
//
// The cost model is a line, frame ms = fixed + per-pixel ms x pixels, fitted to the stream's
// recent frames with exponential forgetting, so it follows the scene, the settings and the load
// of other clients within a few frames; the reduction moves toward the one the model predicts
// meets the target geometrically, half the way a frame (damped: a frame that was slow for
// another reason does not swing the next one to the floor), and stays within [1, max].

#include <chrono>
#include <cstdint>

#include "absl/status/statusor.h"
#include "scene/camera.h"
#include "shardcast/v1/shardcast.pb.h"

namespace shardcast::server {

struct InteractionOptions {
  double target_frame_ms = 50.0;
  double max_reduction = 8.0;  // 1: never reduce
  std::chrono::milliseconds rest{100};
};

// The request's options with their defaults filled in; INVALID_ARGUMENT names a value that is
// not finite, negative or out of range (a target above 60 s, a reduction above 64, a rest above
// 10 s).
absl::StatusOr<InteractionOptions> interaction_options(const shardcast::v1::InteractRequest& r);

class ReductionGovernor {
 public:
  explicit ReductionGovernor(InteractionOptions options) : options_(options) {}

  // The reduction for the next frame of a moving camera of `pixels` full-frame pixels: 1
  // until a frame has been measured.
  double next(std::uint64_t pixels);
  // A frame of `pixels` pixels took `frame_ms`, from the start of its making to its write.
  void observe(std::uint64_t pixels, double frame_ms);

  // The latest update's options (a client may change them along its stream).
  void set_options(const InteractionOptions& options) { options_ = options; }

 private:
  InteractionOptions options_;
  double reduction_ = 1.0;
  // The weighted sums of the line's fit: weight, pixels, ms, pixels^2, pixels x ms.
  double w_ = 0.0, p_ = 0.0, t_ = 0.0, pp_ = 0.0, pt_ = 0.0;
};

}  // namespace shardcast::server
