#pragma once
// The band rule of an overlapped round (CellFrame, the thesis's CPU/GPU overlap): a round is cast
// in up to kOverlapBands bands of rows while a CPU thread routes the band before, and a band is
// cut only where it still gets kRaysPerBand rays, since a cast has a fixed cost. The cost model
// of `shardcast-bench scale` counts the casts by the same rule.

#include <algorithm>
#include <cstdint>

namespace shardcast::worker {

inline constexpr std::uint64_t kOverlapBands = 4;
inline constexpr std::uint64_t kRaysPerBand = 4096;

// The bands a round of `rays` rays spanning `rows` rows (at least one) is cast in, with overlap.
constexpr std::uint64_t overlap_bands(std::uint64_t rays, std::uint64_t rows) {
  return std::clamp<std::uint64_t>(rays / kRaysPerBand, 1, std::min(kOverlapBands, rows));
}

}  // namespace shardcast::worker
