#pragma once
// Between the wire types of shardcast.v1 and the scene's own: one definition for the server and
// every client, so a camera means the same on both ends of the wire.

#include <cstdint>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/camera.h"
#include "shardcast/v1/shardcast.pb.h"

namespace shardcast::wire {

// The wire camera's defaults filled in (up unset: +Y; fov 0: 45 degrees); not validated here
// (scene::validate does that where the camera is used).
scene::Camera from_proto(const v1::Camera& camera);
v1::Camera to_proto(const scene::Camera& camera);

scene::Bounds3d from_proto(const v1::Bounds& bounds);
v1::Bounds to_proto(const scene::Bounds3d& bounds);

}  // namespace shardcast::wire

namespace shardcast::wire {

// The largest message a frame of `max_side` x `max_side` pixels can make: an uncompressed
// conventions EXR (20 bytes a pixel) and room for the header and the frame's statistics. Both
// ends set their gRPC message limits from it; beyond 2 GiB - 1 (gRPC's int limit) it is capped.
int frame_message_bytes(std::uint32_t max_side);

}  // namespace shardcast::wire
