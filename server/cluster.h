#pragma once
// What the service drives: a cluster that opens scenes and renders frames, one call at a time on
// the thread that owns it (the MPI thread). MpiCluster is the real one, a Master over the MPI
// job's workers; the service tests drive a fake one through the same interface.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "server/master.h"

namespace shardcast::server {

struct CellSummary {
  scene::Bounds3d box;
  std::uint64_t triangles = 0;
  std::uint64_t gpu_bytes = 0;
  std::string device;  // GL renderer
  double load_ms = 0.0;
};

struct SceneSummary {
  std::filesystem::path path;  // as opened (absolute)
  std::uint64_t triangles = 0;
  scene::Bounds3d bounds;
  std::vector<CellSummary> cells;  // cell k is rank k + 1's
};

class Cluster {
 public:
  virtual ~Cluster() = default;
  virtual std::uint32_t world_size() const = 0;  // the master and its workers
  // Opens `scene` on every worker in place of the open one (a no-op for the open scene).
  virtual absl::StatusOr<SceneSummary> open(const std::filesystem::path& scene) = 0;
  virtual absl::StatusOr<ClusterFrameStats> render(const scene::Camera& camera,
                                                   const gpu::FrameSettings& settings,
                                                   worker::Strategy strategy, bool overlap,
                                                   scene::Frame& frame) = 0;
};

// The MPI job's workers under a Master, started by the first open().
class MpiCluster final : public Cluster {
 public:
  // `options` minus the scene: the budget, traversals and kernels every scene is loaded with.
  explicit MpiCluster(ClusterOptions options);
  ~MpiCluster() override;

  std::uint32_t world_size() const override;
  absl::StatusOr<SceneSummary> open(const std::filesystem::path& scene) override;
  absl::StatusOr<ClusterFrameStats> render(const scene::Camera& camera,
                                           const gpu::FrameSettings& settings,
                                           worker::Strategy strategy, bool overlap,
                                           scene::Frame& frame) override;
  // Tells the workers to exit; also in the destructor. Workers that were never started (no scene
  // opened) are dismissed.
  void shutdown();

 private:
  SceneSummary summary() const;

  ClusterOptions options_;
  std::unique_ptr<Master> master_;
  bool started_ = false;  // Master::start was tried: the workers have had their setup
};

}  // namespace shardcast::server
