#include "worker/strategy.h"

#include <fmt/format.h>

namespace shardcast::worker {

std::string_view to_string(Strategy strategy) {
  return strategy == Strategy::kSortLast ? "sort-last" : "passing";
}

absl::StatusOr<Strategy> parse_strategy(std::string_view name) {
  for (Strategy s : {Strategy::kRayPassing, Strategy::kSortLast}) {
    if (name == to_string(s)) return s;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown strategy \"{}\"; expected passing or sort-last", name));
}

}  // namespace shardcast::worker
