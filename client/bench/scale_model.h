#pragma once
// The cost model past one machine: a cluster frame simulated on the CPU, for as many cells as
// one wants, and its time predicted from per-ray costs measured on this machine and a network
// model (`shardcast-bench scale`, docs/scale.md).
//
// What is simulated is exact where the cluster's code can be reused and counted where it
// cannot:
//  - the BSP is the master's (scene::sample_ply_points + build_bsp, as build_bsp_from_ply), the
//    routing the workers' own
//    (scene::RayRouter's first_cell / next_cell), the split of a cell's rays among its holders
//    the master's (worker::RaySplit from worker::BalancePlanner), the ray-id bytes the workers'
//    encoder (worker::encode_ray_ids) inside the frame of worker::encode_batches;
//  - where a ray stops is where the float64 BVH of the whole mesh hits it (scene/bvh.h): the
//    hit cell is the cell of the route whose segment holds the hit distance. The GPU's float
//    hits tie differently on a few pixels (1e-6 of them, README), so a frame's counts can differ
//    from a run's by as many rays;
//  - a cell's work is counted per piece (one worker's share of one cell), per round: the rays
//    it casts, the 3D-DDA voxel steps of their segments over the cell's grid (the resolution
//    scene::grid_resolution gives the cell's triangle count over the cell widened by
//    gpu::cell_margin, as the worker builds it) and how many of them are grid cells that list
//    triangles, its hits, the band casts the worker issues
//    (worker/cell_frame.cpp: up to 4 bands of at least 4096 rays) and the pixels of the rows
//    those casts span (clears, readback and the fragments of rows a cast covers).
//
// Time is then linear in those counts (CostModel, fitted by calibrate() to measured per-cell CPU
// times) plus, per rank and frame, a fixed overhead, a cost per exchange round and the routing
// of every pixel's first cell (each worker routes the whole frame: measured here on the same
// code). The network adds a
// latency and a per-message cost per round (every round is an all-to-all of N - 1 messages a
// worker: worker/worker_rank.cpp exchange_round) and the round's largest worker's bytes over the
// bandwidth; the master gathers the finished pixels over its one link, composites them and
// encodes the frame (both measured on this machine with the master's own functions).

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/bsp.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/ray_routing.h"
#include "worker/balance.h"

namespace shardcast::bench {

// A cell's uniform grid as its worker builds it: the cell widened by gpu::cell_margin and the
// resolution of its triangle count there (gpu/gpu_scene.cpp GpuScene::build_grid).
// `occupied`, where filled (mark_occupancy), says which grid cells list triangles: a walk pays
// a triangle loop in those and only steps through the others (a grazing ray's walk along a
// surface costs many times a walk through empty space).
struct CellGrid {
  scene::Bounds3d box;
  glm::ivec3 resolution{1};
  std::vector<std::uint64_t> occupied;  // a bit a grid cell, x fastest; empty: not known

  bool is_occupied(const glm::ivec3& c) const;
};
std::vector<CellGrid> cell_grids(const scene::BspTree& tree,
                                 std::span<const std::uint64_t> cell_triangles,
                                 double density = 2.0);
// Marks the grid cells that the bounding boxes of `triangles` (local indices into `mesh`)
// overlap: a superset of the SAT's lists, close to them for small triangles. `mesh` may be a
// coarser tessellation of the scene's surface than the one the grid's resolution is for.
void mark_occupancy(CellGrid& grid, const scene::Mesh& mesh,
                    std::span<const std::uint32_t> triangles);

// The 3D-DDA walk (Amanatides & Woo) of the segment [t0, t1] of the ray eye + t d through a
// grid: the cells it visits, and of them those that are occupied.
struct DdaSteps {
  double steps = 0.0;
  double occupied = 0.0;
};
DdaSteps dda_steps(const CellGrid& grid, const glm::dvec3& eye, const glm::dvec3& d, double t0,
                   double t1);

// Where every pixel's primary ray hits (scene::Frame's z: the distance along the unit ray),
// +inf for a miss, from the float64 BVH; `hits`, where given, gets the hits themselves (shading).
std::vector<double> hit_distances(const scene::Bvh& bvh, const scene::RayRouter& router,
                                  std::vector<std::optional<scene::RayHit>>* hits = nullptr,
                                  unsigned threads = 2);

// One worker's share of one cell over a frame (the unit the cost model prices).
struct PieceFlow {
  std::uint32_t worker = 0;
  std::uint32_t cell = 0;
  std::uint64_t rays_first = 0;   // cast in the first round (the ray enters the scene here)
  std::uint64_t rays_in = 0;      // first round and passed in
  std::uint64_t hits = 0;
  std::uint64_t rays_passed = 0;  // passed on to another cell
  std::uint64_t rays_left = 0;    // left the scene from here
  double dda_steps = 0.0;
  double occupied_steps = 0.0;    // of them, grid cells that list triangles
  std::uint32_t rounds = 0;       // rounds in which it cast
  std::uint32_t band_casts = 0;   // renderer casts (bands) over the frame
  std::uint64_t band_pixels = 0;  // pixels of the rows those casts spanned
};

// One worker over a frame, as its report (worker::CellReport) counts it.
struct WorkerFlow {
  std::uint64_t rays_in = 0;
  std::uint64_t hits = 0;
  std::uint64_t rays_passed = 0;
  std::uint64_t bytes_sent = 0;     // encoded ray-id batches, as report.bytes_sent
  std::uint64_t messages_sent = 0;  // non-empty batch messages
  std::uint32_t rounds = 0;         // rounds in which it cast
};

struct RoundFlow {
  std::uint64_t rays = 0;             // rays cast in the round, over every worker
  std::uint64_t bytes = 0;            // ray-id bytes sent after it, over every worker
  std::uint64_t max_worker_bytes = 0; // the most one worker sends or receives after it
};

struct FrameFlow {
  std::uint32_t workers = 0;
  std::uint32_t pixels = 0;
  std::uint64_t rays_started = 0;  // pixels whose ray enters the scene box
  std::uint64_t hits = 0;
  std::vector<PieceFlow> pieces;   // by (worker, cell), those that cast anything
  std::vector<WorkerFlow> per_worker;
  std::vector<RoundFlow> rounds;   // the frame's rounds (the longest route), each an exchange
  // Per worker, the pixels it finished (its hits, increasing), for the composite.
  std::vector<std::vector<std::uint32_t>> finished;
  std::uint64_t bytes_sent() const;
  // The most rounds one worker cast in: what the master reports as a frame's rounds (a worker
  // idle in some round does not count it).
  std::uint32_t max_worker_rounds() const;
};

// Routes every pixel of `router`'s frame through the cells, stopping each ray at the cell that
// holds `hit_distance[pixel]`. `split` says which worker casts a cell's ray (worker::RaySplit;
// empty: the cell's own worker, `workers` = cells); `workers` is the worker count.
FrameFlow route_frame(const scene::RayRouter& router, std::span<const double> hit_distance,
                      std::span<const CellGrid> grids, const worker::RaySplit& split,
                      std::uint32_t workers);

// CPU ms of a piece: the dot product of its counts with `piece`; of a rank: its pieces', its
// first-cell routing (measured, `routing_ms`), `rank_ms` and `exchange_ms` for every round it
// exchanges with peers (none at 1 worker).
struct CostModel {
  enum Term { kRays, kSteps, kOccupiedSteps, kHits, kBandCasts, kBandPixels, kTerms };
  static constexpr std::array<const char*, kTerms> kTermNames = {
      "rays_in", "dda_steps", "occupied_steps", "hits", "band_casts", "band_pixels"};
  std::array<double, kTerms> piece{};  // ms per unit
  double rank_ms = 0.0;                // per rank and frame, beyond routing and pieces
  double exchange_ms = 0.0;            // per rank and round with peers (N > 1)
  double wall_per_cpu = 0.5;           // a rank's busy wall ms per CPU ms (llvmpipe's threads)

  static std::array<double, kTerms> terms(const PieceFlow& p);
  double piece_ms(const PieceFlow& p) const;
  // A rank's CPU ms beyond its pieces, in a frame of `flow.rounds.size()` exchanges.
  double overhead_ms(std::uint32_t workers, std::size_t exchanges, double routing_ms) const {
    return routing_ms + rank_ms + (workers > 1 ? exchange_ms * static_cast<double>(exchanges) : 0.0);
  }
};

// "rays_in 1.2e-05 ms, ..., rank 0.9 ms, exchange 0.5 ms, wall/CPU 1.08": for tables and logs.
std::string describe(const CostModel& model);

// One measured piece (a rank's report of one cell it cast) beside the simulated one.
struct CalibrationSample {
  PieceFlow simulated;
  double measured_cpu_ms = 0.0;
};
// A measured rank's CPU ms beyond its measured pieces and the simulated routing, with the
// frame's exchanges with peers (0 at 1 worker).
struct RankSample {
  double residual_ms = 0.0;
  double peer_exchanges = 0.0;
};
// Non-negative least squares over the terms (every subset of the terms tried, the best fit with
// no negative coefficient kept: a negative cost would be a fit to noise that extrapolates to
// negative times at other sizes); the same for the ranks' rank_ms and exchange_ms.
// INVALID_ARGUMENT for no samples.
absl::StatusOr<CostModel> calibrate(std::span<const CalibrationSample> samples,
                                    std::span<const RankSample> ranks, double wall_per_cpu);

// A network of one link a node: a message's latency, each further message's cost to its sender
// (the all-to-all's N - 1 sends), and the bandwidth.
struct NetworkModel {
  std::string name;
  double latency_us = 0.0;
  double message_us = 0.0;
  double bandwidth_gbps = 0.0;  // gigabits per second
  double transfer_ms(std::uint64_t bytes) const {
    return static_cast<double>(bytes) * 8.0 / (bandwidth_gbps * 1e9) * 1e3;
  }
};
// "25gbe" and "ib100"; nullopt for another name.
std::optional<NetworkModel> network_preset(const std::string& name);

// The master's share of a frame, measured (composite, encode) and modelled (gather).
struct MasterCost {
  double composite_ms = 0.0;
  double encode_ms = 0.0;
  std::uint64_t gather_bytes = 0;  // every worker's finished pixels, encoded
};

struct FramePrediction {
  std::uint32_t workers = 0;
  std::vector<double> rank_cpu_ms;  // per worker
  double max_rank_cpu_ms = 0.0;     // the hottest rank's work (CPU)
  std::uint32_t hottest = 0;
  double compute_ms = 0.0;   // wall: the hottest rank's work x CostModel::wall_per_cpu
  double latency_ms = 0.0;   // rounds x (latency + (N - 1) messages), plus camera and gather
  double bytes_ms = 0.0;     // per round the busiest worker's bytes, plus the master's gather
  double composite_ms = 0.0;
  double encode_ms = 0.0;
  double frame_ms = 0.0;
};
// `routing_ms`: one worker's CPU ms to route the frame's first cells (every worker does).
FramePrediction predict(const FrameFlow& flow, const CostModel& model, const NetworkModel& network,
                        double routing_ms, const MasterCost& master);

}  // namespace shardcast::bench
