#pragma once
// Wall-clock timing for the figures programs report (steady, so never negative), and the
// process's CPU time, which on an oversubscribed machine says what a rank's work took where
// its wall time also counts the others'.

#include <time.h>

#include <algorithm>
#include <chrono>
#include <vector>

namespace shardcast {

using Clock = std::chrono::steady_clock;

inline double milliseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

// The CPU time of the whole process so far, every thread's (a GL driver's included), in ms.
inline double process_cpu_ms() {
  timespec now{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &now);
  return static_cast<double>(now.tv_sec) * 1e3 + static_cast<double>(now.tv_nsec) * 1e-6;
}

// The p-quantile (0..1) of timing samples, the nearest sample's value; 0 for none.
inline double percentile(std::vector<double> values, double p) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const auto k = static_cast<std::size_t>(p * static_cast<double>(values.size() - 1) + 0.5);
  return values[std::min(k, values.size() - 1)];
}

}  // namespace shardcast
