#include "scene/frame.h"

#include <fmt/format.h>

#include <algorithm>
#include <cassert>
#include <cmath>

namespace shardcast::scene {

FrameDifference compare(const Frame& a, const Frame& b) {
  assert(a.width == b.width && a.height == b.height);
  FrameDifference d;
  d.pixels = a.pixel_count();
  std::vector<double> errors;
  for (std::size_t i = 0; i < d.pixels; ++i) {
    const bool hit_a = a.primid[i] != kNoTriangle;
    const bool hit_b = b.primid[i] != kNoTriangle;
    if (a.primid[i] != b.primid[i]) ++d.primid_mismatches;
    if (hit_a != hit_b) ++d.hit_miss_mismatches;
    if (hit_a && a.primid[i] == b.primid[i]) {
      const double za = a.z[i], zb = b.z[i];
      errors.push_back(std::abs(za - zb) / std::max(std::abs(zb), 1e-30));
    }
  }
  if (!errors.empty()) {
    const std::size_t k = std::min(errors.size() - 1, (errors.size() * 99) / 100);
    std::nth_element(errors.begin(), errors.begin() + static_cast<std::ptrdiff_t>(k),
                     errors.end());
    d.z_relative_error_p99 = errors[k];
    d.z_relative_error_max = *std::max_element(errors.begin(), errors.end());
  }
  return d;
}

namespace {
std::uint64_t fnv1a(const void* data, std::size_t bytes) {
  std::uint64_t hash = 0xcbf29ce484222325ull;
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < bytes; ++i) hash = (hash ^ p[i]) * 0x100000001b3ull;
  return hash;
}
}  // namespace

std::uint64_t primid_digest(const Frame& frame) {
  return fnv1a(frame.primid.data(), frame.primid.size() * sizeof(TriangleId));
}

std::string digest_hex(std::uint64_t digest) { return fmt::format("{:016x}", digest); }

std::uint64_t z_digest(const Frame& frame) {
  return fnv1a(frame.z.data(), frame.z.size() * sizeof(float));
}

}  // namespace shardcast::scene
