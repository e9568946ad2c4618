#pragma once
// The cluster of the MPI job: its workers under a Master, started by the first open().

#include <cstdint>
#include <filesystem>
#include <memory>

#include "absl/status/statusor.h"
#include "server/cluster.h"
#include "server/master.h"

namespace shardcast::server {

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
                                           bool balance, scene::Frame& frame) override;
  absl::StatusOr<SceneSummary> scene() const override;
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
