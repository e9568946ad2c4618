#pragma once
// Wall-clock timing for the figures programs report (steady, so never negative).

#include <algorithm>
#include <chrono>
#include <vector>

namespace shardcast {

using Clock = std::chrono::steady_clock;

inline double milliseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// The p-quantile (0..1) of timing samples, the nearest sample's value; 0 for none.
inline double percentile(std::vector<double> values, double p) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const auto k = static_cast<std::size_t>(p * static_cast<double>(values.size() - 1) + 0.5);
  return values[std::min(k, values.size() - 1)];
}

}  // namespace shardcast
