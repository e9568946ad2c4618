#pragma once
// What a caster produces for one camera: the per-pixel reports of shared/conventions.md, row 0
// at the top. Every caster (reference, GPU, cluster) fills this one type, so tests compare
// casters by comparing Frames.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "scene/mesh.h"

namespace shardcast::scene {

struct Frame {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::vector<TriangleId> primid;  // kNoTriangle for a miss
  std::vector<float> z;            // distance from the eye along the unit ray; +inf for a miss
  std::vector<glm::vec3> rgb;      // linear, clamped to [0, 1]; 0 for a miss

  Frame() = default;
  Frame(std::uint32_t w, std::uint32_t h)
      : width(w),
        height(h),
        primid(std::size_t{w} * h, kNoTriangle),
        z(std::size_t{w} * h, std::numeric_limits<float>::infinity()),
        rgb(std::size_t{w} * h, glm::vec3(0.0f)) {}

  // Gives the frame the size w x h, keeping its arrays' memory where it can; the contents are
  // left as they are (the caller overwrites every pixel or calls clear()).
  void resize(std::uint32_t w, std::uint32_t h) {
    width = w;
    height = h;
    primid.resize(std::size_t{w} * h);
    z.resize(std::size_t{w} * h);
    rgb.resize(std::size_t{w} * h);
  }
  // Every pixel a miss.
  void clear() {
    std::fill(primid.begin(), primid.end(), kNoTriangle);
    std::fill(z.begin(), z.end(), std::numeric_limits<float>::infinity());
    std::fill(rgb.begin(), rgb.end(), glm::vec3(0.0f));
  }

  std::size_t pixel_count() const { return std::size_t{width} * height; }
  std::size_t index(std::uint32_t x, std::uint32_t y) const {
    return std::size_t{y} * width + x;
  }
};

// FNV-1a over the primid values and over Z's bits: equal frames have equal digests, so programs
// can print them (--json) and a test compares clusters with one worker across processes.
std::uint64_t primid_digest(const Frame& frame);
std::uint64_t z_digest(const Frame& frame);
// A digest as every --json output prints it: 16 lowercase hex digits.
std::string digest_hex(std::uint64_t digest);

// How two frames of the same size differ; the measures the accuracy tests bound.
struct FrameDifference {
  std::size_t pixels = 0;
  std::size_t primid_mismatches = 0;  // pixels whose primid differs
  std::size_t hit_miss_mismatches = 0;  // one hits, the other misses (holes or phantom hits)
  double z_relative_error_p99 = 0.0;  // over pixels both hit with the same primid
  double z_relative_error_max = 0.0;
};
FrameDifference compare(const Frame& a, const Frame& b);

}  // namespace shardcast::scene
