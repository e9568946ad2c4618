#pragma once
// `shardcast bench --motion`: interactive quality as a viewer meets it. The camera orbits the
// scene at a steady rate of updates (as a drag does), open loop, for a few seconds, then rests;
// again a few times. It measures what the server's reduction gives while moving (frames a
// second, latency from update sent to frame received, the reductions used), how long after the
// last update its full frame arrives, what a full frame's encode and transport cost, and how far
// the reduced frames, stretched as shardcast-view stretches them, are from the full frames of
// their cameras (PSNR).

#include <cstdint>
#include <string>

#include "client/connection.h"
#include "shardcast/v1/shardcast.pb.h"

namespace shardcast::client {

struct MotionOptions {
  std::uint32_t width = 640, height = 480;
  double updates_per_s = 60.0;
  double move_s = 3.0;          // each movement
  int moves = 3;                // movements, each followed by a rest
  double degrees_per_s = 45.0;  // about the scene's vertical axis
  std::string encoding = "raw";
  // The InteractRequest's own fields; 0: the server's defaults.
  double target_frame_ms = 0.0;
  double max_reduction = 0.0;
  double rest_ms = 0.0;
  int psnr_samples = 8;  // reduced frames (a uniform choice) compared with their full frames
  bool json = false;
};

// Prints the table (or one JSON line); the exit code: 0, or 1 after an error.
// `info` is the open scene's (its bounds place the cameras).
int motion_bench(const Connection& connection, const shardcast::v1::SceneInfo& info,
                 const MotionOptions& options, const shardcast::v1::RenderSettings& settings);

}  // namespace shardcast::client
