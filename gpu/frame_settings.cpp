#include "gpu/frame_settings.h"

#include <fmt/format.h>

namespace shardcast::gpu {

std::string_view to_string(Schedule schedule) {
  switch (schedule) {
    case Schedule::kMultiPass:
      return "multipass";
    case Schedule::kSinglePass:
      return "single";
  }
  return "unknown";
}

absl::StatusOr<Schedule> parse_schedule(std::string_view name) {
  for (Schedule s : {Schedule::kMultiPass, Schedule::kSinglePass}) {
    if (name == to_string(s)) return s;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown schedule \"{}\"; expected multipass or single", name));
}

}  // namespace shardcast::gpu
