#pragma once
// The cluster of the MPI job: its workers under a Master, started by the first open().

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <mutex>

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
  absl::StatusOr<ClusterFrameStats> render(const worker::FrameRequest& request,
                                           scene::Frame& frame) override;
  absl::StatusOr<SceneSummary> scene() const override;
  void idle() override;
  ClusterHealth health() const override;
  void on_health_change(std::function<void(const ClusterHealth&)> listener) override;
  // Tells the workers to exit; also in the destructor. Workers that were never started (no scene
  // opened) are dismissed.
  void shutdown();

 private:
  SceneSummary summary() const;

  void keep_health(const ClusterHealth& health);

  ClusterOptions options_;
  std::unique_ptr<Master> master_;
  mutable std::mutex health_mutex_;
  ClusterHealth health_;  // the master's, as it last changed
  std::function<void(const ClusterHealth&)> listener_;
  bool started_ = false;  // Master::start was tried: the workers have had their setup
};

}  // namespace shardcast::server
