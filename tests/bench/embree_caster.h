#pragma once
// Embree 3 (rtcIntersect1 over tiles on all cores) rendering the cameras of the conventions:
// the peer the GPU caster's speed is measured against, in the same run on the same machine.
// Benchmark-only (libembree-dev); nothing of the product links it.

#include <memory>

#include "absl/status/statusor.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/mesh.h"

namespace shardcast::bench {

class EmbreeCaster {
 public:
  // Builds Embree's BVH over the mesh, re-based to `origin` in float as the GPU caster does.
  static absl::StatusOr<std::unique_ptr<EmbreeCaster>> create(const scene::Mesh& mesh,
                                                              const glm::dvec3& origin);
  ~EmbreeCaster();
  EmbreeCaster(const EmbreeCaster&) = delete;
  EmbreeCaster& operator=(const EmbreeCaster&) = delete;

  // primid (global ids) and Z; RGB is left black (the comparison is about speed).
  // Into `frame`, reusing its arrays (as the GPU renderer does, so both pay the same memory).
  void render(const scene::Camera& camera, unsigned threads, scene::Frame& frame) const;

 private:
  struct State;
  explicit EmbreeCaster(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace shardcast::bench
