#pragma once
// Embree 3 rendering the cameras of the conventions: the peer the GPU caster's speed is measured
// against, in the same run on the same machine. Benchmark-only (libembree-dev); nothing of the
// product links it.
//
// The baseline is Embree as its users cast coherent primary rays: packets of the CPU's native
// width (16 with AVX-512, 8 with AVX2) over square pixel blocks, the coherent context flag, tiles
// shared dynamically over every core, and the same outputs as the GPU caster (primid, Z and the
// conventions' Phong). rtcIntersect1 is kept as a second, weaker row for comparison with older
// figures.

#include <memory>
#include <string_view>

#include "absl/status/statusor.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/mesh.h"

namespace shardcast::bench {

enum class EmbreeRays {
  kPacket,  // rtcIntersect16/8/4 (the native width), coherent context
  kSingle,  // rtcIntersect1, incoherent context (Embree's default)
};

class EmbreeCaster {
 public:
  // Builds Embree's BVH over the mesh, re-based to `origin` in float as the GPU caster does.
  static absl::StatusOr<std::unique_ptr<EmbreeCaster>> create(const scene::Mesh& mesh,
                                                              const glm::dvec3& origin);
  ~EmbreeCaster();
  EmbreeCaster(const EmbreeCaster&) = delete;
  EmbreeCaster& operator=(const EmbreeCaster&) = delete;

  // The widest packet the device casts natively (16, 8 or 4; 1 where it has none).
  int packet_width() const;
  // "rtcIntersect16" and the like, for tables.
  std::string_view method(EmbreeRays rays) const;

  // primid (global ids), Z and RGB, shaded in float by the conventions' formula, into `frame`,
  // reusing its arrays (as the GPU renderer does, so both pay the same memory).
  void render(const scene::Camera& camera, unsigned threads, EmbreeRays rays,
              scene::Frame& frame) const;

 private:
  struct State;
  explicit EmbreeCaster(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace shardcast::bench
