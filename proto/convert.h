#pragma once
// Between the wire types of shardcast.v1 and the scene's own: one definition for the server and
// every client, so a camera means the same on both ends of the wire.

#include <cstdint>
#include <string_view>

#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "scene/bounds.h"
#include "scene/camera.h"
#include "scene/empty_space.h"
#include "shardcast/v1/shardcast.pb.h"
#include "worker/strategy.h"

namespace shardcast::wire {

// The wire camera's defaults filled in (up unset: +Y; fov 0: 45 degrees); not validated here
// (scene::validate does that where the camera is used).
scene::Camera from_proto(const v1::Camera& camera);
v1::Camera to_proto(const scene::Camera& camera);

scene::Bounds3d from_proto(const v1::Bounds& bounds);
v1::Bounds to_proto(const scene::Bounds3d& bounds);

// The settings' enums. Their names are the scene's (scene::to_string, gpu::to_string,
// worker::to_string: "eacd", "multipass", "sort-last"); the wire's values map to them one to
// one, and from_proto refuses UNSPECIFIED and unknown numbers with INVALID_ARGUMENT naming them
// (a request's unspecified settings are resolved before, server/service.cpp).
v1::Traversal to_proto(scene::Traversal traversal);
v1::Schedule to_proto(gpu::Schedule schedule);
v1::Strategy to_proto(worker::Strategy strategy);
absl::StatusOr<scene::Traversal> from_proto(v1::Traversal traversal);
absl::StatusOr<gpu::Schedule> from_proto(v1::Schedule schedule);
absl::StatusOr<worker::Strategy> from_proto(v1::Strategy strategy);
// Every setting specified (no_overlap and balance included).
v1::RenderSettings to_proto(const gpu::FrameSettings& frame, worker::Strategy strategy,
                            bool overlap, bool balance);

// A client's --traversal/--schedule/--strategy flag: empty is UNSPECIFIED (the scene's
// default), anything else the value of that name; INVALID_ARGUMENT names the accepted ones.
absl::StatusOr<v1::Traversal> parse_traversal(std::string_view name);
absl::StatusOr<v1::Schedule> parse_schedule(std::string_view name);
absl::StatusOr<v1::Strategy> parse_strategy(std::string_view name);

// The frame formats, which only the wire has: "png", "jpeg", "raw" (RAW_RGBA8), "exr";
// "color", "depth", "primid". INVALID_ARGUMENT names the accepted ones.
std::string_view to_string(v1::Encoding encoding);
std::string_view to_string(v1::Channel channel);
absl::StatusOr<v1::Encoding> parse_encoding(std::string_view name);
absl::StatusOr<v1::Channel> parse_channel(std::string_view name);

}  // namespace shardcast::wire

namespace shardcast::wire {

// The largest message a frame of `max_side` x `max_side` pixels can make: an uncompressed
// conventions EXR (20 bytes a pixel) and room for the header and the frame's statistics. Both
// ends set their gRPC message limits from it; beyond 2 GiB - 1 (gRPC's int limit) it is capped.
int frame_message_bytes(std::uint32_t max_side);

}  // namespace shardcast::wire
