#include "proto/convert.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <limits>
#include <utility>

namespace shardcast::wire {
namespace {

glm::dvec3 from_proto(const v1::Vec3& v) { return {v.x(), v.y(), v.z()}; }

void set(v1::Vec3& out, const glm::dvec3& v) {
  out.set_x(v.x);
  out.set_y(v.y);
  out.set_z(v.z);
}

}  // namespace

scene::Camera from_proto(const v1::Camera& camera) {
  scene::Camera out;
  out.eye = from_proto(camera.eye());
  out.target = from_proto(camera.target());
  if (camera.has_up()) out.up = from_proto(camera.up());
  if (camera.fov_y_deg() != 0.0) out.fov_y_deg = camera.fov_y_deg();
  out.width = camera.width();
  out.height = camera.height();
  return out;
}

v1::Camera to_proto(const scene::Camera& camera) {
  v1::Camera out;
  set(*out.mutable_eye(), camera.eye);
  set(*out.mutable_target(), camera.target);
  set(*out.mutable_up(), camera.up);
  out.set_fov_y_deg(camera.fov_y_deg);
  out.set_width(camera.width);
  out.set_height(camera.height);
  return out;
}

scene::Bounds3d from_proto(const v1::Bounds& bounds) {
  return {from_proto(bounds.min()), from_proto(bounds.max())};
}

v1::Bounds to_proto(const scene::Bounds3d& bounds) {
  v1::Bounds out;
  set(*out.mutable_min(), bounds.lo);
  set(*out.mutable_max(), bounds.hi);
  return out;
}

namespace {

// Each enum's one table: our value and the wire's.
constexpr std::array<std::pair<scene::Traversal, v1::Traversal>, 5> kTraversals = {{
    {scene::Traversal::kDda, v1::TRAVERSAL_DDA},
    {scene::Traversal::kProximityClouds, v1::TRAVERSAL_PC},
    {scene::Traversal::kAnisotropicChessboard, v1::TRAVERSAL_ACD},
    {scene::Traversal::kExtendedAnisotropicChessboard, v1::TRAVERSAL_EACD},
    {scene::Traversal::kBvh, v1::TRAVERSAL_BVH},
}};
constexpr std::array<std::pair<gpu::Schedule, v1::Schedule>, 2> kSchedules = {{
    {gpu::Schedule::kSinglePass, v1::SCHEDULE_SINGLE_PASS},
    {gpu::Schedule::kMultiPass, v1::SCHEDULE_MULTI_PASS},
}};
constexpr std::array<std::pair<worker::Strategy, v1::Strategy>, 2> kStrategies = {{
    {worker::Strategy::kRayPassing, v1::STRATEGY_RAY_PASSING},
    {worker::Strategy::kSortLast, v1::STRATEGY_SORT_LAST},
}};
constexpr std::array<std::pair<std::string_view, v1::Encoding>, 4> kEncodings = {{
    {"png", v1::ENCODING_PNG},
    {"jpeg", v1::ENCODING_JPEG},
    {"raw", v1::ENCODING_RAW_RGBA8},
    {"exr", v1::ENCODING_EXR},
}};
constexpr std::array<std::pair<std::string_view, v1::Channel>, 3> kChannels = {{
    {"color", v1::CHANNEL_COLOR},
    {"depth", v1::CHANNEL_DEPTH},
    {"primid", v1::CHANNEL_PRIMID},
}};

std::string_view to_name(scene::Traversal t) { return scene::to_string(t); }
std::string_view to_name(gpu::Schedule s) { return gpu::to_string(s); }
std::string_view to_name(worker::Strategy s) { return worker::to_string(s); }

template <typename Ours, typename Wire, std::size_t N>
Wire wire_of(const std::array<std::pair<Ours, Wire>, N>& table, Ours value) {
  for (const auto& [ours, wire] : table) {
    if (ours == value) return wire;
  }
  return Wire{};
}

// Ours of `value`, or INVALID_ARGUMENT: "traversal 9 is not one of dda, pc, acd, eacd".
template <typename Ours, typename Wire, std::size_t N>
absl::StatusOr<Ours> ours_of(const std::array<std::pair<Ours, Wire>, N>& table, Wire value,
                             std::string_view what) {
  std::string names;
  for (const auto& [ours, wire] : table) {
    if (wire == value) return ours;
    names += fmt::format("{}{}", names.empty() ? "" : ", ", to_name(ours));
  }
  return absl::InvalidArgumentError(
      fmt::format("{} {} is not one of {}", what, static_cast<int>(value), names));
}

// A flag's wire value: empty is UNSPECIFIED (0), a name is parsed to ours by `parse_ours`.
template <typename Wire, typename ParseOurs>
absl::StatusOr<Wire> parse_flag(std::string_view name, ParseOurs parse_ours) {
  if (name.empty()) return Wire{};
  auto ours = parse_ours(name);
  if (!ours.ok()) return ours.status();
  return to_proto(*ours);
}

}  // namespace

v1::Traversal to_proto(scene::Traversal traversal) { return wire_of(kTraversals, traversal); }
v1::Schedule to_proto(gpu::Schedule schedule) { return wire_of(kSchedules, schedule); }
v1::Strategy to_proto(worker::Strategy strategy) { return wire_of(kStrategies, strategy); }

absl::StatusOr<scene::Traversal> from_proto(v1::Traversal traversal) {
  return ours_of(kTraversals, traversal, "traversal");
}
absl::StatusOr<gpu::Schedule> from_proto(v1::Schedule schedule) {
  return ours_of(kSchedules, schedule, "schedule");
}
absl::StatusOr<worker::Strategy> from_proto(v1::Strategy strategy) {
  return ours_of(kStrategies, strategy, "strategy");
}

v1::RenderSettings to_proto(const gpu::FrameSettings& frame, worker::Strategy strategy,
                            bool overlap, bool balance) {
  v1::RenderSettings out;
  out.set_traversal(to_proto(frame.traversal));
  out.set_schedule(to_proto(frame.schedule));
  out.set_strategy(to_proto(strategy));
  out.set_no_overlap(!overlap);
  out.set_balance(balance);
  return out;
}

absl::StatusOr<v1::Traversal> parse_traversal(std::string_view name) {
  return parse_flag<v1::Traversal>(name, scene::parse_traversal);
}
absl::StatusOr<v1::Schedule> parse_schedule(std::string_view name) {
  return parse_flag<v1::Schedule>(name, gpu::parse_schedule);
}
absl::StatusOr<v1::Strategy> parse_strategy(std::string_view name) {
  return parse_flag<v1::Strategy>(name, worker::parse_strategy);
}

std::string_view to_string(v1::Encoding encoding) {
  for (const auto& [name, wire] : kEncodings) {
    if (wire == encoding) return name;
  }
  return "unspecified";
}
std::string_view to_string(v1::Channel channel) {
  for (const auto& [name, wire] : kChannels) {
    if (wire == channel) return name;
  }
  return "unspecified";
}
absl::StatusOr<v1::Encoding> parse_encoding(std::string_view name) {
  for (const auto& [known, wire] : kEncodings) {
    if (known == name) return wire;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown encoding \"{}\"; expected png, jpeg, raw or exr", name));
}
absl::StatusOr<v1::Channel> parse_channel(std::string_view name) {
  for (const auto& [known, wire] : kChannels) {
    if (known == name) return wire;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown channel \"{}\"; expected color, depth or primid", name));
}

}  // namespace shardcast::wire

namespace shardcast::wire {

int frame_message_bytes(std::uint32_t max_side) {
  constexpr std::uint64_t kBytesPerPixel = 20;
  constexpr std::uint64_t kHeadroom = std::uint64_t{1} << 20;
  const std::uint64_t bytes = std::uint64_t{max_side} * max_side * kBytesPerPixel + kHeadroom;
  return static_cast<int>(std::min<std::uint64_t>(bytes, std::numeric_limits<int>::max()));
}

}  // namespace shardcast::wire
