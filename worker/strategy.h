#pragma once
// How a cluster frame is split among the workers (worker/cell_frame.h): the wire, the planner
// and the kernels' cast windows all name it, so it stands apart from the messages.

#include <cstdint>
#include <string_view>

#include "absl/status/statusor.h"

namespace shardcast::worker {

enum class Strategy : std::uint8_t { kRayPassing, kSortLast };
std::string_view to_string(Strategy strategy);  // "passing", "sort-last"
// The inverse of to_string; InvalidArgument names the accepted spellings.
absl::StatusOr<Strategy> parse_strategy(std::string_view name);

}  // namespace shardcast::worker
