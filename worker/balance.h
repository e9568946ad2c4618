#pragma once
// Load balance that does not depend on the view: which workers hold which cells (replicas
// within the memory budget), and, per frame, which holder casts each of a cell's rays.
//
// Cells stay the BSP's, one per worker (worker w is cell w's primary). Where the budget leaves
// room a worker also holds copies of other cells, uploaded from the same triangles with the
// same options, so a ray gets the same answer on any holder and a frame stays bit-identical to
// one worker's whoever casts what. Per frame the master splits every cell's rays among the
// cell's holders (RaySplit): a cell's pixel ids are cut into pieces of predicted cost, each
// piece cast by one holder, and the rule is a pure function of (cell, pixel id) that every rank
// applies the same way, to a cell's first-round rays and to the rays passed into it alike.
//
//   Placement placement = plan_replicas(cell_bytes, room);      // after the primaries load
//   BalancePlanner planner(cells);
//   RaySplit split = planner.plan(router, placement, strategy);  // before each frame
//   ... split.worker_of(cell, pixel) ...                          // on every rank
//   planner.record(work, worker_cpu_ms);                          // after it: measured cost

#include <cstdint>
#include <span>
#include <vector>

#include "scene/ray_routing.h"
#include "worker/strategy.h"

namespace shardcast::worker {

// holders[c]: the workers that hold cell c (a BSP leaf), its primary first, the others in
// increasing order. A worker is the primary of one or more cells: cell w alone at one leaf a
// cell, the leaves of its BSP cell where the cells are cut finer (scene/bsp.h), or any other
// ownership map.
struct Placement {
  std::vector<std::vector<std::uint32_t>> holders;

  // Every cell on its primary alone: cell c on worker c / leaves_per_worker.
  static Placement primaries(std::uint32_t cells, std::uint32_t leaves_per_worker = 1);
  // Every cell c on owner[c] alone.
  static Placement owned(std::span<const std::uint32_t> owner);
  std::uint32_t cell_count() const { return static_cast<std::uint32_t>(holders.size()); }
  // The workers 0 .. n - 1 that hold a cell.
  std::uint32_t worker_count() const;
  std::uint32_t primary_of(std::uint32_t cell) const { return holders[cell][0]; }
  // Every cell's primary, by cell.
  std::vector<std::uint32_t> owners() const;
  // The cells worker w is the primary of, in increasing order.
  std::vector<std::uint32_t> own_cells(std::uint32_t worker) const;
  // The cells worker w holds, its own first, then the replicas, each in increasing order.
  std::vector<std::uint32_t> cells_of(std::uint32_t worker) const;
  // Its replicas alone: cells_of less its own cells.
  std::vector<std::uint32_t> replicas_of(std::uint32_t worker) const;
  bool holds(std::uint32_t worker, std::uint32_t cell) const;
  std::size_t replica_count() const;
};

// The replicas a cluster's memory leaves room for, beside `primaries` (every cell on its primary,
// and the replicas it already has, which stay). `cell_bytes[c]` is cell c's upload as its
// primary reported it (a replica is the same upload); `room[w]` what worker w has left beside
// its own cells (and any replicas of `primaries`) and its largest frame. Chained, as in k-way
// replication (Samanta et al. 2001): every worker first takes a cell of the worker before it
// (w - 1 mod n), then one of the worker before that, and so on, the workers taking turns at each
// distance, so the copies spread evenly and a cell's holders overlap its neighbours'. Where
// workers own several cells (leaves), a worker takes one of each other worker's before a second
// of any, so its replicas come from several workers, and the workers at different distances
// from one owner take different ones of its cells. A worker skips a cell that does not fit and
// tries the next. A room of UINT64_MAX (no budget) takes every cell.
Placement plan_replicas(const Placement& primaries, std::span<const std::uint64_t> cell_bytes,
                        std::span<const std::uint64_t> room);

// Replicas placed by cost, where the cost of each cell is known (the last frames' CPU time per
// cell, `cell_load`): greedily, the copy that most lowers the busiest worker's load (as
// balanced_shares would split the cells) among the cells the busiest worker casts, onto a worker
// whose room takes it, until no copy lowers it by kLeastReplicaGain of the mean load; then the
// room left is chained (plan_replicas). The first copies go where the cost is, not by distance:
// at a tight budget, a chain's one or two leaves a worker are most often not the leaves the
// view makes dear. Never over a worker's room.
inline constexpr double kLeastReplicaGain = 0.01;
Placement plan_replicas_by_load(const Placement& primaries,
                                std::span<const std::uint64_t> cell_bytes,
                                std::span<const std::uint64_t> room,
                                std::span<const double> cell_load);
// Leaf migration: new primaries for some of the leaves, by cost (`cell_load`, the last frames'
// CPU time per leaf), where replicas in the room left cannot even the load out. A cost-aware
// packing under the memory cap: while it lowers the busiest worker's own load (each of its own
// leaves' whole cost) by kLeastReplicaGain of the mean, one of the busiest worker's leaves goes
// to the worker that leaves the pair's larger load least, or is swapped for a lighter leaf of
// that worker's; a move whose new primary must read the leaf (it holds no replica of it) pays
// kMigrationPenalty of the mean for a mean leaf's bytes, against one that does not. No worker
// ends with more own bytes than its capacity; each leaf moves once at most a plan.
// `capacity[w]`: what worker w may hold in all beside its largest frame. Returns every leaf's
// primary, by leaf.
inline constexpr double kMigrationPenalty = 0.01;
std::vector<std::uint32_t> plan_owners_by_load(const Placement& current,
                                               std::span<const std::uint64_t> cell_bytes,
                                               std::span<const std::uint64_t> capacity,
                                               std::span<const double> cell_load);
// One step from `current` toward `target` that never leaves a leaf without a holder and never
// puts a worker over its capacity: a copy the target does not want goes once a holder of the
// leaf in the target holds it, and each worker then loads what it lacks as its room allows
// (its new own leaves first). Until every leaf is on its new primary the steps go to the
// primaries alone, and the replicas come after. Between two steps the frames are cast on the
// step's placement:
// a leaf's old primary keeps casting it until its new one has loaded it. `current` itself
// where no step is possible (two full workers that would swap leaves).
Placement next_migration_step(const Placement& current, const Placement& target,
                              std::span<const std::uint64_t> cell_bytes,
                              std::span<const std::uint64_t> capacity);
// The steps from `current` to `target` (the last one `target`), or none where they take more
// than `most_steps` or get stuck. plan_owners_by_load plans owners one step short of
// kMostMigrationSteps, for the replicas' step after them.
inline constexpr std::size_t kMostMigrationSteps = 5;
std::vector<Placement> migration_steps(const Placement& current, const Placement& target,
                                       std::span<const std::uint64_t> cell_bytes,
                                       std::span<const std::uint64_t> capacity,
                                       std::size_t most_steps = kMostMigrationSteps);
// The busiest worker's load when `placement`'s holders share `loads` as balanced_shares does.
double balanced_max_load(const Placement& placement, std::span<const double> loads,
                         std::uint32_t workers);

// One cell's rays among its holders: the pixel ids [ends[k - 1], ends[k]) (from 0) go to
// workers[k]; the last end is at least the frame's pixel count.
struct CellSplit {
  std::vector<std::uint32_t> ends;
  std::vector<std::uint32_t> workers;
};

// Every cell's split; a cell without pieces (or a split without cells: balancing off) is cast
// by its primary alone: owners[c] (without owners, worker c).
struct RaySplit {
  std::vector<CellSplit> cells;
  std::vector<std::uint32_t> owners;

  // No cell split: each on its primary.
  static RaySplit primaries(const Placement& placement);
  std::uint32_t owner_of(std::uint32_t cell) const {
    return cell < owners.size() ? owners[cell] : cell;
  }

  std::uint32_t worker_of(std::uint32_t cell, std::uint32_t pixel) const;
  // Whether `worker` casts any of the cell's rays.
  bool casts(std::uint32_t worker, std::uint32_t cell) const;
};

// What a worker measured of one cell it holds over one frame.
struct CellWork {
  std::uint32_t cell = 0;
  std::uint64_t rays_in = 0;
  std::uint64_t rays_passed = 0;
  double cpu_ms = 0.0;  // the worker process's CPU time over the cell's casts
};

// The master's planner: a cost model per cell, learned from the frames it has seen, and the
// split of the next frame by it.
//
// A ray's predicted work in a cell is the cell's cost per ray times the chance the ray is
// still going when it gets there: 1 in the cell it enters first, times each earlier cell's
// pass-on fraction after; or, where the last frame's depth is given, 1 in every cell the ray
// enters before the distance at which the same pixel's ray hit last frame, and 0 after. (A
// pass-on fraction spreads a cell's passed rays over all its pixels, where they are the few
// that graze the surface: at 8 workers a cell behind another was predicted to get few rays,
// given whole to one holder, and got 26k.) Costs and fractions come from the last frames,
// damped (an exponential average), so a moving camera does not make the split oscillate; a
// planner without history (a path's first frame) takes every cell's cost per ray as 1 and
// every ray as reaching every cell it crosses, so it splits by the ray counts alone. Each
// holder's piece of a cell also has a fixed cost (fitted from the cells that several holders
// cast), and each worker an overhead of its own. The rays are walked cell to cell on a sample
// of the pixels (every `stride`-th row and column, the stride chosen so about kSamples rays
// are walked), the walk of scene::RayRouter that the workers' own routing follows.
//
// The split: every cell's predicted total is shared among its holders so that the busiest
// worker is as light as the placement allows (balanced_shares), and each holder's share is one
// run of the cell's pixel ids, in holder order. A split must stay put while the loads do:
// where many splits are equally even, one planned from scratch each frame flips between them,
// and a holder's new run of a cell costs what the cell's mean cost per ray does not say (a run
// over the silhouette against one over the middle). Kept, a run's error is learnt as its
// worker's overhead and corrected the next frame. So the shares start from the last frame's
// fractions. (McNaughton's wrap-around, the cells cut end to end where every worker holds
// every cell, is as stable and splits fewer cells, but measured no better. Shares dealt as
// several runs spread over the cell, so that an error of the prediction within a cell falls
// on every holder alike, measured no better balance for 10 % more CPU: each run widens its
// holder's casts.)
class BalancePlanner {
 public:
  static constexpr std::uint32_t kSamples = 32768;
  static constexpr double kDamping = 0.5;  // the weight of the newest frame
  // A cell's cost is learnt from a frame where it had at least this share of the frame's rays.
  static constexpr double kLeastRaysToLearn = 0.01;

  BalancePlanner(std::uint32_t cells, std::uint32_t workers);

  // `last_depth`, where given (the last frame's scene::Frame::z at this frame's size), says how
  // far each ray went: a ray is taken to reach the cells it enters before that distance, and
  // no further, in place of the cells' pass-on fractions (ray passing).
  RaySplit plan(const scene::RayRouter& router, const Placement& placement, Strategy strategy,
                std::span<const float> last_depth = {});
  // Each leaf's predicted work in the frame `router` casts, as plan() predicts it (ray counts
  // where the planner has no history); empty where `placement` is not the router's leaves.
  std::vector<double> predicted_loads(const scene::RayRouter& router, const Placement& placement,
                                      Strategy strategy,
                                      std::span<const float> last_depth = {}) const;
  // A frame's measured work: every worker's for every cell it cast, and each worker's CPU time
  // over the frame (empty where not known). What a worker took beyond the model's prediction
  // for it (the fixed costs of its casts, its exchanges, a slower device) is learnt as that
  // worker's own load, damped, and the next splits start from it.
  void record(std::span<const CellWork> work, std::span<const double> worker_cpu_ms);
  void forget();  // a new scene, or a camera that jumps

  // The model, for reports and tests: CPU ms per ray, and the fraction of a cell's rays that
  // it passes on.
  double cost_per_ray(std::uint32_t cell) const { return cost_per_ray_[cell]; }
  double pass_on(std::uint32_t cell) const { return pass_on_[cell]; }
  bool has_history() const { return has_history_; }
  // The fixed CPU ms of a holder's piece of a cell (its casts' set-up, clears and readback),
  // fitted over the cells cast by several holders: the model's cost of splitting a cell.
  double piece_cost() const { return piece_cost_; }

 private:
  std::vector<double> cost_per_ray_;
  std::vector<double> pass_on_;
  std::vector<double> overhead_;   // per worker, CPU ms a frame beyond the cells' prediction
  std::vector<double> predicted_;  // per worker, the last plan's (CPU ms, with history)
  // The last plan's shares as fractions of each cell's load, per holder, and the placement
  // they were for: the next plan starts from them.
  std::vector<std::vector<double>> fractions_;
  std::vector<std::vector<std::uint32_t>> fractions_holders_;
  double piece_cost_ = 0.0;
  bool has_history_ = false;
  bool has_overhead_ = false;
  bool has_piece_cost_ = false;
};

// The shares of each cell's load per holder that even out the workers' loads as far as the
// placement allows: shares[c][k] for holders[c][k], summing to loads[c] per cell. `base[w]` is
// worker w's load besides its shares (empty: none); every nonzero share costs its holder
// `piece_cost` beside it. `start[c][k]`, where given, is the fraction of cell c's load that
// holder k had in the last frame: the moves start from there instead of every cell on its own
// worker. Exposed for the tests.
std::vector<std::vector<double>> balanced_shares(
    const Placement& placement, std::span<const double> loads, std::uint32_t workers,
    std::span<const double> base = {}, double piece_cost = 0.0,
    std::span<const std::vector<double>> start = {});

}  // namespace shardcast::worker
