#pragma once
// What the service drives: a cluster that opens scenes and renders frames, one call at a time on
// the thread that owns it (the MPI thread), and the values that cross this interface. Nothing
// here needs MPI or GL: MpiCluster (server/mpi_cluster.h) is the real cluster, a Master over the
// MPI job's workers; the service tests drive a fake one through the same interface.

#include <cstdint>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "scene/bounds.h"
#include "scene/camera.h"
#include "scene/empty_space.h"
#include "scene/frame.h"
#include "scene/grid.h"
#include "worker/frame_request.h"
#include "worker/messages.h"

namespace shardcast::server {

struct ClusterOptions {
  std::filesystem::path scene;
  std::uint64_t worker_memory = 0;  // GPU bytes per worker; 0: no budget
  std::vector<scene::Traversal> traversals = scene::kGridTraversals;  // maps built on first use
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
  // Leaves a worker's cell is cut into (scene/bsp.h), each loaded, replicated and split on its
  // own: finer replicas where a whole cell's copy does not fit. 0: chosen from the budget
  // (gpu::leaves_per_cell: 1 where it holds two whole cells of replica). 1 is one cell a
  // worker, the thesis's cut.
  std::uint32_t leaves = 0;
  // Hold replicas of other cells where the budget leaves room, for balanced frames
  // (worker/balance.h); off, every worker holds its own cell only and no frame is balanced.
  bool replicas = true;
  // Where the cells are cut into leaves, a replica move may also migrate leaves to new
  // primaries (a cost-aware packing under the budget, Master::plan_leaf_moves): on, where that
  // evens the window's loads out better than replicas alone; off, the primaries stay the BSP's
  // and only the replicas follow the cost; always, whatever the packing moves, at every window
  // (for tests and experiments: the mechanism without the judgement).
  enum class LeafMigration : std::uint8_t { kOff, kOn, kAlways };
  LeafMigration leaf_migration = LeafMigration::kOn;
  // Where no replica is held, balanced frames move the BSP's planes toward the measured cost:
  // at the end of every window of this many frames whose CPU time summed per worker has a
  // max / mean over `plane_move_above`, the cells are re-cut and the workers re-read their
  // parts by box (Master::render). 0: never.
  std::uint32_t plane_move_window = 6;
  double plane_move_above = 1.10;
  // A move pauses the frames while every worker re-reads its part: it is made only where the
  // hottest rank's predicted saving repays that pause within this many frames (the pause taken
  // as the last move's, or the workers' last load). 0: whatever the pause. A 100M-triangle
  // scene's move paused 106-134 s here to save ~4 ms a frame.
  std::uint32_t plane_move_payback = 1000;
  // A worker that leaves the master's pings unanswered this long, seconds, is lost: dropped,
  // and the cells re-planned over the rest (worker/liveness.h). It is also the floor of every
  // deadline the master gives a worker: a frame's adds a per-ray allowance, a load's the
  // measured cost of reading, building and compiling (Master). A worker past its deadline
  // that answers pings is only reported late, and waited for.
  double worker_timeout_s = 2.0;
  // A worker that answers pings but whose main thread stays in one step of work (not a wait)
  // this long, seconds, and at least 4 times the step's deadline, is taken for hung and lost.
  double worker_hang_s = 60.0;
};

// How the master sees a worker rank: answering in time, late (it answered after half its
// deadline, or is past it and alive), or lost (silent past the limit, hung, or MPI reports it
// gone: it was dropped).
enum class RankState : std::uint8_t { kOk, kLate, kLost };
struct RankHealth {
  std::uint32_t rank = 0;
  RankState state = RankState::kOk;
  std::int32_t cell = -1;  // the cell it holds; -1 for a lost rank
  std::string detail;      // why it is late or lost
};
// The cluster's health, readable from any thread (Cluster::health). `serving` is false while
// the cluster recovers from a lost worker, and after a loss it cannot recover from (`problem`
// says why: every frame is then refused with it).
struct ClusterHealth {
  std::vector<RankHealth> ranks;  // every worker rank of the job, in rank order
  bool serving = true;
  std::string problem;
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
  // The ranks' CPU time over the frame: on a machine with fewer cores than ranks the balance is
  // judged on this, as busy time also counts the time slices other ranks took.
  double max_cpu_ms = 0.0;
  double mean_cpu_ms = 0.0;
  double imbalance_cpu() const { return mean_cpu_ms > 0.0 ? max_cpu_ms / mean_cpu_ms : 1.0; }
  bool balanced = false;  // the rays were split among the cells' holders
  double plan_ms = 0.0;   // the master's split of the frame, before the workers start
  // The BSP's planes were moved before this frame (ClusterOptions::plane_move_window), and the
  // pause that cost: the new cut and every worker's reload, inside frame_ms.
  bool planes_moved = false;
  double plane_move_ms = 0.0;
  // The replicas were re-placed by cost before this frame (cells cut into leaves), and the
  // pause that cost, inside frame_ms.
  bool replicas_moved = false;
  double replica_move_ms = 0.0;
  std::size_t leaves_migrated = 0;  // by that move: leaves given new primaries
  // Each worker's uploads as it cast the frame (its own leaves' and its replicas'), and the
  // leaves it was the primary of.
  std::vector<std::uint64_t> held_bytes;
  std::vector<std::vector<std::uint32_t>> own_leaves;
  // A worker was lost during the frame: the cells were re-planned over the others (every
  // frame is the same for any worker count) and the frame cast again, inside frame_ms.
  bool recovered = false;
  double recovery_ms = 0.0;
};

struct CellSummary {
  scene::Bounds3d box;
  std::uint64_t triangles = 0;
  std::uint64_t gpu_bytes = 0;
  std::uint32_t rank = 0;  // the MPI rank holding it (not cell + 1 once a worker was lost)
  std::string device;  // GL renderer
  double load_ms = 0.0;
  // The replicas worker k holds beside its own cell (worker/balance.h): leaves of the BSP
  // (scene/bsp.h), cells at one leaf a cell; and their uploads' bytes.
  std::vector<std::uint32_t> replicas;
  std::uint64_t replica_bytes = 0;
  std::uint64_t bvh_bytes = 0;  // of gpu_bytes, the hierarchy's
  double bvh_build_ms = 0.0;    // of load_ms, building the hierarchy
};

struct SceneSummary {
  std::filesystem::path path;  // as opened (absolute)
  std::uint64_t triangles = 0;
  scene::Bounds3d bounds;
  std::vector<CellSummary> cells;
};

class Cluster {
 public:
  virtual ~Cluster() = default;
  virtual std::uint32_t world_size() const = 0;  // the master and its workers
  // Opens `scene` on every worker in place of the open one (a no-op for the open scene).
  virtual absl::StatusOr<SceneSummary> open(const std::filesystem::path& scene) = 0;
  // The open scene as it stands now: its cells change with a plane move
  // (ClusterFrameStats::planes_moved). FAILED_PRECONDITION where none is open.
  virtual absl::StatusOr<SceneSummary> scene() const = 0;
  // The frame `request` asks for, checked by the caller and at a reduction of 1
  // (worker/frame_request.h: the service casts a reduced frame as FrameRequest::cast()). With its
  // balance, each cell's rays are split among the workers holding it (worker/balance.h);
  // otherwise every cell's rays are its own worker's.
  virtual absl::StatusOr<ClusterFrameStats> render(const worker::FrameRequest& request,
                                                   scene::Frame& frame) = 0;
  // Called on the cluster's thread when it has nothing to do (about once a second): a real
  // cluster tells its workers the master is alive.
  virtual void idle() {}
  // Thread-safe.
  virtual ClusterHealth health() const = 0;
  // Called, on the cluster's thread, whenever health() changes.
  virtual void on_health_change(std::function<void(const ClusterHealth&)> listener) = 0;
};

}  // namespace shardcast::server
