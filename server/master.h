#pragma once
// The master rank (rank 0 of the MPI job): the thesis's master. It builds the BSP from a
// streaming pass over the scene file, starts the workers (ranks 1..N, one cell each), and for
// each frame broadcasts the camera, collects every worker's finished pixels and report, and
// composites the frame. shardcast-server's batch mode drives it, and the gRPC service of the
// next layer will: everything here happens on the thread that calls it (MPI from one thread).
//
//   auto master = Master::start(options);             // workers loaded, or an error
//   auto stats = (*master)->render(camera, settings, Strategy::kRayPassing, frame);
//   (*master)->shutdown();                            // also in the destructor

#include <cstdint>
#include <filesystem>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/renderer.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "worker/cell_frame.h"
#include "worker/protocol.h"

namespace shardcast::server {

struct ClusterOptions {
  std::filesystem::path scene;
  std::uint64_t worker_memory = 0;  // GPU bytes per worker; 0: no budget
  std::vector<scene::Traversal> traversals = gpu::kAllTraversals;
  double grid_density = scene::GridOptions{}.density;  // each worker's grid (scene/grid.h)
  // Re-base coordinates on the scene's centre before they become float (gpu/gpu_scene.h); off,
  // the world origin is used: the float caster the re-basing is measured against.
  bool rebase = true;
  std::vector<gpu::FrameSettings> warm;  // kernels every worker builds before the first frame
  std::uint64_t max_bsp_points = std::uint64_t{1} << 24;  // a sample beyond this
  // The largest frame to plan the budget for: its render targets (and multi-pass state, if a
  // warmed kernel is multi-pass) count against each worker's memory beside its cell.
  std::uint32_t frame_width = 512;
  std::uint32_t frame_height = 512;
  // Send every worker its part over MPI, as for workers that cannot read the file (a scene on
  // the master's disk only); by default only those get it.
  bool send_parts = false;
};

// A frame's figures: each worker's report (the thesis's Figure 4.12, per rank) and the frame's.
struct ClusterFrameStats {
  std::vector<worker::CellReport> cells;  // by cell
  double frame_ms = 0.0;
  double composite_ms = 0.0;
  std::uint64_t rays_started = 0;  // rays that enter the scene
  std::uint64_t rays_ended = 0;    // over the cells: hits and rays leaving the scene
  int rounds = 0;                  // the most any worker cast
  double max_busy_ms = 0.0;
  double mean_busy_ms = 0.0;
  double imbalance() const { return mean_busy_ms > 0.0 ? max_busy_ms / mean_busy_ms : 1.0; }
};

class Master {
 public:
  // The workers are the world's ranks but this one. Errors (the workers are then shut down):
  // FAILED_PRECONDITION without workers; RESOURCE_EXHAUSTED when the scene needs more workers
  // under the budget than there are (saying how many); a worker's load error, naming it.
  static absl::StatusOr<std::unique_ptr<Master>> start(const ClusterOptions& options);
  // Tells workers waiting for a setup to exit: for a master that fails before start().
  static void dismiss_workers();
  // The fewest workers whose cells fit `worker_memory` beside the largest frame (per-cell
  // triangles ~ T / n, plus 5%).
  // RESOURCE_EXHAUSTED where the frame's targets alone exceed the budget.
  static absl::StatusOr<std::uint32_t> workers_needed(std::uint64_t triangles,
                                                      std::uint64_t vertices,
                                                      const ClusterOptions& options);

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
  const scene::BspTree& tree() const { return setup_.tree; }
  std::uint64_t triangle_count() const { return triangle_count_; }

  // One frame on the cluster. Errors: INVALID_ARGUMENT for a camera the conventions reject
  // (checked here, before the workers are asked); a worker's failure, naming the worker (the
  // cluster stays usable); INTERNAL where the composite finds a pixel twice or the ray counts
  // do not add up.
  absl::StatusOr<ClusterFrameStats> render(const scene::Camera& camera,
                                           const gpu::FrameSettings& settings,
                                           worker::Strategy strategy, scene::Frame& frame,
                                           bool overlap = true);

  void shutdown();

 private:
  Master() = default;
  // The setup for `options` over `workers` cells: the header, the budget and the BSP.
  static absl::StatusOr<worker::Setup> plan(const ClusterOptions& options, std::uint32_t workers,
                                            std::uint64_t& triangle_count);
  // Sends setup_ to the workers (and parts to those that cannot read the file) and collects
  // their reports.
  absl::Status load();

  worker::Setup setup_;
  std::vector<worker::WorkerReport> reports_;
  std::uint64_t triangle_count_ = 0;
  std::uint64_t frames_ = 0;
  bool running_ = false;
  bool scene_open_ = false;
};

}  // namespace shardcast::server
