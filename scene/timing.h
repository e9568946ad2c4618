#pragma once
// Wall-clock timing for the figures programs report (steady, so never negative).

#include <chrono>

namespace shardcast {

using Clock = std::chrono::steady_clock;

inline double milliseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

}  // namespace shardcast
