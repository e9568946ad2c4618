#pragma once
// The master rank (rank 0 of the MPI job): the thesis's master. It builds the BSP from a
// streaming pass over the scene file, starts the workers (ranks 1..N, one cell each), places
// replicas of the cells where the workers' budget leaves room (worker/balance.h), and for
// each frame splits every cell's rays among its holders by their predicted cost, broadcasts the
// camera and the split, collects every worker's finished pixels and report, and composites the
// frame. shardcast-server's batch mode drives it, and the service through
// MpiCluster: everything here happens on the thread that calls it (MPI from one thread).
//
// Every wait on a worker has a deadline (ClusterOptions::worker_timeout_s and the modelled cost
// of the work asked), and every worker answers the master's pings from a thread of its own
// (worker/liveness.h). A worker past its deadline that answers is late: reported, with how
// late, and waited for. One that stops answering (gone, stopped, cut off) or is stuck in one
// step past the hang limit is dropped (told to exit, should it ever read it): the master
// re-plans the cells over the workers left, within the budget, has them re-read their parts,
// and casts the frame in flight again, so the frame comes late but the same (every frame is
// bit-identical for any worker count). Where the scene no longer fits the workers left, every
// frame is FAILED_PRECONDITION, saying how many workers it needs.
//
// Its units, a concern each: master.cpp (the setup, the plan of a scene over the workers,
// their loads, the end), master_frame.cpp (a frame), master_recovery.cpp (the commands and
// replies, each wait bounded, the ranks' health, the drop of a lost rank and the recovery) and
// master_placement.cpp (replicas and the moves of the BSP's planes).
//
//   auto master = Master::start(options);             // workers loaded, or an error
//   auto stats = (*master)->render(request, frame);  // a worker::FrameRequest
//   (*master)->shutdown();                            // also in the destructor

#include <cstdint>
#include <filesystem>
#include <chrono>
#include <functional>
#include <future>
#include <type_traits>
#include <map>
#include <optional>
#include <span>
#include <string_view>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "gpu/upload_plan.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "server/cluster.h"
#include "worker/balance.h"
#include "worker/liveness.h"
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

  std::uint32_t worker_count() const { return setup_.workers; }
  // The leaves each worker's cell is cut into (ClusterOptions::leaves, resolved).
  std::uint32_t leaves_per_cell() const {
    return setup_.workers == 0
               ? 1
               : static_cast<std::uint32_t>(setup_.tree.cell_count() / setup_.workers);
  }
  // The MPI rank of worker w (the primary of cell w's leaves).
  int rank_of(std::uint32_t worker) const { return workers_[worker]; }
  // Each worker rank's state, and whether the cluster serves (server/cluster.h).
  ClusterHealth health() const;
  // Called whenever health() changes, on this thread.
  void on_health_change(std::function<void(const ClusterHealth&)> listener);
  // False once a rank was lost: MPI_Finalize would then wait for it forever.
  bool world_intact() const { return lost_ == 0; }
  // Tells the workers the master is alive, for a master with nothing to ask of them.
  void heartbeat();
  const std::vector<worker::WorkerReport>& worker_reports() const { return reports_; }
  // The BSP of the open scene: its build over the file's sample, in ms.
  double bsp_ms() const { return bsp_ms_; }
  // Who holds which cells: as the workers reported after loading their replicas.
  const worker::Placement& placement() const { return placement_; }
  // What worker w's budget leaves for replicas beside its own cell and its largest frame
  // (UINT64_MAX without a budget).
  std::uint64_t replica_room(std::uint32_t worker) const;
  // The balance's cost model and the plane-move window start over (a new path, or a camera
  // that jumps); the cut stays, but for a path whose first frame is unbalanced, which goes back
  // to the cut by triangle count.
  void forget_balance_history();
  const scene::BspTree& tree() const { return setup_.tree; }
  // The plane moves so far (ClusterOptions::plane_move_window): each predicted from its window's
  // cost, the CPU imbalance of the window's sums per worker (what a cut can take) and the mean
  // of its frames', what the new cut should reach, and what it would reach with no cap on the
  // cells' triangles (the part the budget holds back).
  struct PlaneMove {
    std::uint64_t before_frame = 0;
    double window_sum_imbalance = 1.0;
    double window_imbalance = 1.0;
    double predicted = 1.0;
    double predicted_unbounded = 1.0;
    double pause_ms = 0.0;
  };
  const std::vector<PlaneMove>& plane_moves() const { return plane_moves_; }
  // Where the cells are cut into leaves, the replicas follow the cost instead of the planes
  // (ClusterOptions::plane_move_window frames a window): each move re-placed by the window's
  // CPU time per leaf (worker::plan_replicas_by_load), from the busiest worker's predicted load
  // to the new placement's, and its pause.
  struct ReplicaMove {
    std::uint64_t before_frame = 0;
    double predicted_before = 1.0;  // max / mean, the window's loads over the placement
    double predicted_after = 1.0;
    std::size_t replicas = 0;  // after it
    std::size_t leaves_migrated = 0;  // leaves whose primary it changed
    bool for_view = false;  // placed for a path's first view, by its predicted rays
    double pause_ms = 0.0;
  };
  const std::vector<ReplicaMove>& replica_moves() const { return replica_moves_; }
  std::uint64_t triangle_count() const { return triangle_count_; }

  // One frame on the cluster, its request checked where it entered (worker/frame_request.h).
  // Errors: a worker's failure, naming the worker (the cluster stays usable); INTERNAL where the
  // composite finds a pixel twice or the ray counts do not add up. With the request's balance,
  // the rays of cells with replicas are split among their holders.
  absl::StatusOr<ClusterFrameStats> render(const worker::FrameRequest& request,
                                           scene::Frame& frame);

  void shutdown();

 private:
  Master() = default;
  absl::StatusOr<ClusterFrameStats> render_once(const worker::FrameRequest& request,
                                                scene::Frame& frame);
  // A frame's steps (server/master_frame.cpp). Before it, the cut it is cast on: a balanced
  // frame whose window asked for it moves the planes first, and an unbalanced path's first
  // frame goes back to the cut by triangle count.
  absl::Status prepare_cut(bool balance, ClusterFrameStats& stats);
  // The workers' replies to a frame: each report into `stats` (its cell, rays, rounds, busy and
  // CPU time), its finished pixels and its cells' work; the failures the reports name, as one
  // message (empty where none).
  absl::StatusOr<std::string> gather(
      const std::vector<std::vector<std::vector<std::byte>>>& replies, ClusterFrameStats& stats,
      std::vector<worker::FinishedPixels>& finished, std::vector<worker::CellWork>& work) const;
  // Late ranks that spent the frame waiting on the others' rays did not make it late: they go
  // back to ok, unless that would leave none late.
  void excuse_ranks_that_waited(const ClusterFrameStats& stats);
  // Sends `command` (and `then`, the setup of a kOpen) to every worker, with a new sequence.
  // UNAVAILABLE where a worker could not be sent it in time (it is then dropped).
  absl::Status send_command(worker::Command command, std::vector<std::byte> then = {});
  // A step's deadline: its seconds, and the figures they come from (for the log).
  struct StepDeadline {
    double seconds = 0.0;
    std::string basis;
  };
  // The workers' `per_rank` replies to the last command. Those past `deadline` that answer
  // pings are waited for and reported late; UNAVAILABLE where some were lost (they are
  // dropped), DEADLINE_EXCEEDED where all that did not reply wait on each other past the hang
  // limit (the work was given up, nobody lost).
  absl::StatusOr<std::vector<std::vector<std::vector<std::byte>>>> collect(
      int per_rank, const StepDeadline& deadline, std::string_view what);
  // Drops `ranks` (lost during `what`, each for its `why`): marked lost, told to exit, and
  // left out of every later setup. The UNAVAILABLE status that names them and their cells.
  absl::Status drop(std::span<const int> ranks, std::span<const std::string> why,
                    std::string_view what);
  // drop() for ranks whose messages could not be sent.
  absl::Status drop_unsent(std::span<const int> ranks, std::string_view what);
  // Re-plans the open scene's cells over the workers left and loads them, until a load
  // succeeds, the scene no longer fits (FAILED_PRECONDITION, kept: every frame says it) or no
  // worker is left.
  absl::Status recover();
  void publish_health();
  // f() on a thread of its own (it must not call MPI) while this one sends the workers
  // heartbeats: a scan of a large scene takes longer than a worker waits for a word.
  template <typename F>
  auto beating(F&& f) {
    std::future<std::invoke_result_t<F>> done = std::async(std::launch::async, std::forward<F>(f));
    while (done.wait_for(std::chrono::seconds(1)) != std::future_status::ready) heartbeat();
    return done.get();
  }
  // The deadline of a frame of `pixels` rays, and of a load of the open scene's cells: the
  // floor plus the slowest worker's measured cost of the last ones (priors before any).
  StepDeadline frame_deadline(const gpu::FrameSettings& settings, std::uint64_t pixels) const;
  StepDeadline load_deadline() const;
  // The load's cost model, fitted to the workers' reports of a load.
  void fit_load_cost(std::span<const worker::WorkerReport> reports);
  // The setup for `options` over `workers` cells: the header, the budget and the BSP (built in
  // bsp_ms).
  static absl::StatusOr<worker::Setup> plan(const ClusterOptions& options, std::uint32_t workers,
                                            std::uint64_t& triangle_count, double& bsp_ms);
  // Sends setup_ to the workers (and parts to those that cannot read the file) and collects
  // their reports.
  absl::Status load();
  // The workers' replicas, planned from their reported uploads and the budget left beside
  // each worker's cell and its largest frame; placement_ is what they then report holding.
  absl::Status hold_replicas();
  // Has the workers hold `planned`, their own leaves and replicas, in place of what they hold
  // (each keeps what it holds already and reads the rest); placement_ is then what they
  // report, each leaf's primary the worker that reports it as its own. FAILED_PRECONDITION
  // where a leaf is left without a holder.
  absl::Status hold(const worker::Placement& planned);
  // What replicas are planned with: every cell's upload as its primary reported it, and each
  // worker's replica_room().
  struct ReplicaBudget {
    std::vector<std::uint64_t> cell_bytes;
    std::vector<std::uint64_t> room;
    std::vector<std::uint64_t> capacity;  // all a worker may hold beside its largest frame
  };
  ReplicaBudget replica_budget() const;
  // A new scene's (or a new path's) replica moves: the window at the options' length where the
  // cells are cut into leaves, none else.
  void start_replica_window();
  // A frame's CPU time per cell into the replica-move window; true where the window just
  // closed, so that the next frame re-places the replicas first.
  bool count_for_replica_move(std::span<const worker::CellWork> work);
  // Re-places the replicas (and migrates leaves) by the window's cost: move_leaves. The
  // windows keep their length.
  absl::StatusOr<bool> move_replicas();
  // A path's first balanced frame places the replicas (and migrates leaves) for the view, by
  // the rays the planner predicts in each leaf (worker::BalancePlanner::predicted_loads): the
  // chain's placement knows nothing of the view, and a whole window of frames paid for that.
  // Whether it moved them.
  absl::StatusOr<bool> place_for_view(const scene::RayRouter& router,
                                      const worker::FrameRequest& request);
  // Re-places the replicas by `loads` per leaf (the CPU ms of `frames` frames where
  // `measured`, else a view's predicted rays) where that lowers the busiest worker's predicted
  // load by a twentieth and, for measured loads, the saving repays the pause; some leaves
  // migrate too where plan_leaf_moves says so. Whether it moved them.
  absl::StatusOr<bool> move_leaves(std::span<const double> loads, std::uint32_t frames,
                                   bool measured);
  // The placement a replica move goes to, by the window's cost per leaf: the replicas
  // re-placed beside the primaries, or, where it evens the loads out better
  // (ClusterOptions::leaf_migration), some leaves migrated to new primaries as well
  // (worker::plan_owners_by_load), `leaves_migrated` of them.
  worker::Placement plan_leaf_moves(std::span<const double> loads,
                                    std::size_t& leaves_migrated) const;
  // The next step of a migration toward migration_target_ (worker::next_migration_step): one
  // hold, before a frame, the frame then cast on what the workers hold. The target is dropped
  // once reached, stuck, or after twice worker::kMostMigrationSteps steps.
  absl::Status step_migration();
  // Has the workers read the parts of `cells[w]` (the last command's): collects who can read
  // the file, sends the parts to those that cannot, and returns every worker's report.
  absl::StatusOr<std::vector<worker::WorkerReport>> load_parts(
      const std::vector<std::vector<std::uint32_t>>& cells);
  // A frame's CPU time per worker into the plane-move window; true where the window just
  // closed with its sums per worker over the threshold, so that the next frame moves the
  // planes first.
  bool count_for_plane_move(const ClusterFrameStats& stats);
  void reset_plane_move_window();
  // Re-cuts the cells toward the window's cost per point (the sample of the file, each point
  // weighing its cell's CPU time over its points), each cell capped at what the budget holds,
  // and has every worker re-read its part: whether it moved them (not where the new cut would
  // not halve the window's excess over 1). A cut that does not load is undone, and no plane
  // moves again.
  absl::StatusOr<bool> move_planes();
  // Whether a move whose cut takes a window's CPU time per worker (over `frames` frames) to
  // `predicted` (max / mean) repays its pause within plane_move_payback_ frames; logs why not.
  bool move_pays(std::span<const double> window_cpu_ms, std::uint32_t frames,
                 double predicted) const;
  // A new scene's (or a new cut's) plane moves: the window at the options' length, no move yet.
  void start_plane_moves();
  // Has the workers load `tree`'s cells in place of theirs (load()).
  absl::Status load_cut(scene::BspTree tree);

  worker::Setup setup_;
  ClusterOptions options_;        // the open scene's, for a re-plan over fewer workers
  std::vector<int> workers_;      // the MPI ranks of the workers left, worker w holds cell w
  std::vector<RankHealth> health_;  // every worker rank of the job, rank r at r - 1
  std::string problem_;           // why the cluster cannot serve, after a loss
  bool recovering_ = false;
  std::uint32_t lost_ = 0;
  std::function<void(const ClusterHealth&)> on_health_;
  std::uint64_t sequence_ = 0;    // the last command's
  worker::LivenessMonitor liveness_;
  // What a load costs the slowest worker, fitted to the last load's reports: per triangle of a
  // part, its read and its grid build and upload; and the rest of a load (the GL context and
  // the kernels' compile), fixed. Before any load, priors that hold under the sanitizers.
  struct LoadCost {
    double read_ms_per_triangle = 0.005;
    double build_ms_per_triangle = 0.015;
    double fixed_ms = 0.0;  // before any load: 3 floors
    bool measured = false;
  };
  LoadCost load_cost_;
  // The recent frames' time per ray, by kernel (traversal and schedule): the frame deadline.
  std::map<std::uint32_t, double> ms_per_pixel_;
  std::vector<worker::WorkerReport> reports_;
  double bsp_ms_ = 0.0;
  worker::Placement placement_;
  // Where the leaves migrate to, while they do; the steps taken toward it.
  std::optional<worker::Placement> migration_target_;
  std::size_t migration_steps_ = 0;
  worker::BalancePlanner planner_{0, 0};
  std::vector<float> last_depth_;  // the last frame's Z: how far each pixel's ray went
  std::uint64_t triangle_count_ = 0;
  std::uint64_t frames_ = 0;
  // The frames toward the next plane move (server/master_placement.cpp).
  struct MoveWindow {
    // Frames a window takes: ClusterOptions::plane_move_window, doubled after each move that
    // did not pay (up to kLongestPlaneMoveWindow), 0 (never again) after a cut that did not load.
    std::uint32_t length = 0;
    std::vector<double> cpu_ms;  // per worker, over the window's frames
    double imbalance_sum = 0.0;  // the window's frames' CPU imbalance, summed
    std::uint32_t frames = 0;
    bool move_due = false;
    double excess_before_move = 0.0;  // the last move's window imbalance less 1, until judged
  };
  static constexpr std::uint32_t kLongestPlaneMoveWindow = 1024;
  MoveWindow move_window_;
  scene::BspTree triangle_cut_;  // the cut by triangle count, which unbalanced frames use
  bool path_start_ = false;      // no frame since forget_balance_history()
  std::vector<PlaneMove> plane_moves_;
  // The frames toward the next replica move (leaves only).
  struct ReplicaWindow {
    std::uint32_t length = 0;  // 0: never
    std::vector<double> cell_cpu_ms;
    std::uint32_t frames = 0;
    bool move_due = false;
    void clear() {
      cell_cpu_ms.clear();
      frames = 0;
      move_due = false;
    }
  };
  ReplicaWindow replica_window_;
  std::vector<ReplicaMove> replica_moves_;
  bool running_ = false;
  bool scene_open_ = false;
};

}  // namespace shardcast::server
