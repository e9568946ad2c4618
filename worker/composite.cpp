#include "worker/composite.h"

#include <fmt/format.h>

#include <limits>
#include <vector>

namespace shardcast::worker {

absl::Status composite(Strategy strategy, std::span<const FinishedPixels> parts,
                       std::uint32_t width, std::uint32_t height, scene::Frame& frame) {
  frame.resize(width, height);
  frame.clear();
  constexpr std::uint32_t kNoPart = std::numeric_limits<std::uint32_t>::max();
  std::vector<std::uint32_t> source(frame.pixel_count(), kNoPart);
  std::vector<float> best_t(strategy == Strategy::kSortLast ? frame.pixel_count() : 0,
                            std::numeric_limits<float>::infinity());
  for (std::uint32_t c = 0; c < parts.size(); ++c) {
    const FinishedPixels& finished = parts[c];
    if (strategy == Strategy::kSortLast && finished.t.size() != finished.size()) {
      return absl::InvalidArgumentError(
          fmt::format("part {} has {} pixels with {} keys", c, finished.size(), finished.t.size()));
    }
    for (std::size_t k = 0; k < finished.size(); ++k) {
      const std::uint32_t i = finished.pixels[k];
      if (i >= frame.pixel_count()) {
        return absl::InvalidArgumentError(fmt::format(
            "part {} has pixel {} of a {}x{} frame", c, i, width, height));
      }
      if (strategy == Strategy::kRayPassing) {
        if (source[i] != kNoPart) {
          return absl::InternalError(fmt::format("pixel ({}, {}) came from parts {} and {}",
                                                 i % width, i / width, source[i], c));
        }
      } else {
        const float t = finished.t[k];
        const bool nearer =
            t < best_t[i] || (t == best_t[i] && finished.primid[k] < frame.primid[i]);
        if (!nearer) continue;
        best_t[i] = t;
      }
      source[i] = c;
      frame.primid[i] = finished.primid[k];
      frame.z[i] = finished.z[k];
      frame.rgb[i] = finished.rgb[k];
    }
  }
  return absl::OkStatus();
}

}  // namespace shardcast::worker
