#pragma once
// The master rank (rank 0 of the MPI job): the thesis's master. It builds the BSP from a
// streaming pass over the scene file, starts the workers (ranks 1..N, one cell each), places
// replicas of the cells where the workers' budget leaves room (worker/balance.h), and for
// each frame splits every cell's rays among its holders by their predicted cost, broadcasts the
// camera and the split, collects every worker's finished pixels and report, and composites the
// frame. shardcast-server's batch mode drives it, and the service through
// MpiCluster: everything here happens on the thread that calls it (MPI from one thread).
//
//   auto master = Master::start(options);             // workers loaded, or an error
//   auto stats = (*master)->render(camera, settings, Strategy::kRayPassing, frame);
//   (*master)->shutdown();                            // also in the destructor

#include <cstdint>
#include <filesystem>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "server/cluster.h"
#include "worker/balance.h"
#include "worker/messages.h"

namespace shardcast::server {

class Master {
 public:
  // The workers are the world's ranks but this one. Errors (the workers are then shut down):
  // FAILED_PRECONDITION without workers; RESOURCE_EXHAUSTED when the scene needs more workers
  // under the budget than there are (saying how many); a worker's load error, naming it.
  static absl::StatusOr<std::unique_ptr<Master>> start(const ClusterOptions& options);
  // Tells workers waiting for a setup to exit: for a master that fails before start().
  static void dismiss_workers();

  ~Master();
  Master(const Master&) = delete;
  Master& operator=(const Master&) = delete;

  // Replaces the open scene by another on the same workers. Errors found before the workers are
  // asked (the file, the budget, the BSP) keep the open scene; a worker's load error leaves none
  // open, and frames are then FAILED_PRECONDITION until a scene opens.
  absl::Status open(const ClusterOptions& options);
  bool scene_open() const { return scene_open_; }
  const std::string& scene_path() const { return setup_.scene_path; }

  std::uint32_t worker_count() const { return setup_.cells; }
  const std::vector<worker::WorkerReport>& worker_reports() const { return reports_; }
  // Who holds which cells: as the workers reported after loading their replicas.
  const worker::Placement& placement() const { return placement_; }
  // What worker w's budget leaves for replicas beside its own cell and its largest frame
  // (UINT64_MAX without a budget).
  std::uint64_t replica_room(std::uint32_t worker) const;
  // The balance's cost model starts over (a new path, or a camera that jumps).
  void forget_balance_history() { planner_.forget(); }
  const scene::BspTree& tree() const { return setup_.tree; }
  std::uint64_t triangle_count() const { return triangle_count_; }

  // One frame on the cluster. Errors: INVALID_ARGUMENT for a camera the conventions reject
  // (checked here, before the workers are asked); a worker's failure, naming the worker (the
  // cluster stays usable); INTERNAL where the composite finds a pixel twice or the ray counts
  // do not add up. `balance`: the rays of cells with replicas are split among their holders.
  absl::StatusOr<ClusterFrameStats> render(const scene::Camera& camera,
                                           const gpu::FrameSettings& settings,
                                           worker::Strategy strategy, scene::Frame& frame,
                                           bool overlap = true, bool balance = true);

  void shutdown();

 private:
  Master() = default;
  // The setup for `options` over `workers` cells: the header, the budget and the BSP.
  static absl::StatusOr<worker::Setup> plan(const ClusterOptions& options, std::uint32_t workers,
                                            std::uint64_t& triangle_count);
  // Sends setup_ to the workers (and parts to those that cannot read the file) and collects
  // their reports.
  absl::Status load();
  // The workers' replicas, planned from their reported uploads and the budget left beside
  // each worker's cell and its largest frame; placement_ is what they then report holding.
  absl::Status hold_replicas();
  // Sends the parts of `cells[w]` to each worker w that cannot read the file, in order.
  void send_parts(const std::vector<std::vector<std::uint32_t>>& cells);

  worker::Setup setup_;
  std::uint64_t frame_bytes_ = 0;  // the largest frame's targets, as the budget plans them
  bool replicas_ = true;           // ClusterOptions::replicas
  std::vector<worker::WorkerReport> reports_;
  worker::Placement placement_;
  worker::BalancePlanner planner_{0};
  std::uint64_t triangle_count_ = 0;
  std::uint64_t frames_ = 0;
  bool running_ = false;
  bool scene_open_ = false;
};

}  // namespace shardcast::server
