#pragma once
// Wall-clock timing for the figures programs report (steady, so never negative), the
// process's CPU time, which on an oversubscribed machine says what a rank's work took where
// its wall time also counts the others', and its resident memory's peak.

#include <sys/resource.h>
#include <time.h>

#include <cstdint>
#include <cstdio>

#include <algorithm>
#include <chrono>
#include <string_view>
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

// The most resident memory the process has had so far, in bytes.
inline std::uint64_t peak_rss_bytes() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return static_cast<std::uint64_t>(usage.ru_maxrss) * 1024;  // KiB on Linux
}

// A "NAME: N kB" field of /proc/self/status (VmRSS, VmHWM, RssAnon, ...), in bytes; 0 where
// the kernel does not give it.
inline std::uint64_t proc_status_bytes(std::string_view field) {
  std::FILE* status = std::fopen("/proc/self/status", "r");
  if (status == nullptr) return 0;
  char line[256];
  unsigned long long kib = 0;
  while (std::fgets(line, sizeof line, status) != nullptr) {
    const std::string_view text(line);
    if (text.starts_with(field) && text.size() > field.size() && text[field.size()] == ':') {
      if (std::sscanf(line + field.size() + 1, " %llu", &kib) != 1) kib = 0;
      break;
    }
  }
  std::fclose(status);
  return static_cast<std::uint64_t>(kib) * 1024;
}

// The process's private resident memory now, in bytes: what it holds beyond mapped files, whose
// pages are the page cache's and shared with every process that maps them (peak_rss_bytes
// counts those too).
inline std::uint64_t anonymous_rss_bytes() { return proc_status_bytes("RssAnon"); }

// The median of timing samples: the middle one, or the mean of the middle two; 0 for none.
inline double median(std::vector<double> values) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const std::size_t n = values.size();
  return n % 2 != 0 ? values[n / 2] : 0.5 * (values[n / 2 - 1] + values[n / 2]);
}

// The p-quantile (0..1) of timing samples, the nearest sample's value; 0 for none.
inline double percentile(std::vector<double> values, double p) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  const auto k = static_cast<std::size_t>(p * static_cast<double>(values.size() - 1) + 0.5);
  return values[std::min(k, values.size() - 1)];
}

}  // namespace shardcast
