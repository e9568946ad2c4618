#include "client/bench/scale_model.h"

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <map>
#include <numeric>
#include <thread>
#include <tuple>

#include <fmt/format.h>
#include <glm/common.hpp>

#include "gpu/upload_plan.h"
#include "scene/grid.h"
#include "worker/bands.h"
#include "worker/messages.h"

namespace shardcast::bench {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// A piece's rays in one round: how many, and the rows they span.
struct RoundRays {
  std::uint64_t rays = 0;
  std::uint32_t first_row = std::numeric_limits<std::uint32_t>::max();
  std::uint32_t last_row = 0;
};

}  // namespace

std::vector<CellGrid> cell_grids(const scene::BspTree& tree,
                                 std::span<const std::uint64_t> cell_triangles, double density) {
  const glm::dvec3 margin(gpu::cell_margin(tree.root_box));
  scene::GridOptions options;
  options.density = density;
  std::vector<CellGrid> grids(tree.cell_count());
  for (std::size_t c = 0; c < grids.size(); ++c) {
    grids[c].box = scene::Bounds3d(tree.cells[c].lo - margin, tree.cells[c].hi + margin);
    const std::uint64_t triangles = c < cell_triangles.size() ? cell_triangles[c] : 0;
    grids[c].resolution = triangles == 0 ? glm::ivec3(1)
                                         : scene::grid_resolution(grids[c].box, triangles, options);
  }
  return grids;
}

namespace {

// Grid cell c's index, x fastest.
std::size_t linear_index(const glm::ivec3& resolution, const glm::ivec3& c) {
  return static_cast<std::size_t>(c.x) +
         static_cast<std::size_t>(resolution.x) *
             (static_cast<std::size_t>(c.y) +
              static_cast<std::size_t>(resolution.y) * static_cast<std::size_t>(c.z));
}

}  // namespace

bool CellGrid::is_occupied(const glm::ivec3& c) const {
  if (occupied.empty()) return false;
  const std::size_t i = linear_index(resolution, c);
  return (occupied[i / 64] >> (i % 64)) & 1u;
}

namespace {

// The grid cell holding p on each axis, clamped to the grid.
glm::ivec3 grid_cell(const CellGrid& grid, const glm::dvec3& p) {
  glm::ivec3 c(0);
  const glm::dvec3 extent = grid.box.hi - grid.box.lo;
  for (int k = 0; k < 3; ++k) {
    const int n = grid.resolution[k];
    if (n <= 1 || extent[k] <= 0.0) continue;
    const double u = (p[k] - grid.box.lo[k]) / extent[k] * n;
    c[k] = std::clamp(static_cast<int>(std::floor(u)), 0, n - 1);
  }
  return c;
}

}  // namespace

void mark_occupancy(CellGrid& grid, const scene::Mesh& mesh,
                    std::span<const std::uint32_t> triangles) {
  const glm::ivec3 n = grid.resolution;
  const std::size_t cells =
      static_cast<std::size_t>(n.x) * static_cast<std::size_t>(n.y) * static_cast<std::size_t>(n.z);
  grid.occupied.assign((cells + 63) / 64, 0);
  for (std::uint32_t t : triangles) {
    const glm::uvec3& tri = mesh.triangles[t];
    glm::dvec3 lo = mesh.positions[tri.x], hi = lo;
    for (std::uint32_t v : {tri.y, tri.z}) {
      lo = glm::min(lo, mesh.positions[v]);
      hi = glm::max(hi, mesh.positions[v]);
    }
    const glm::ivec3 a = grid_cell(grid, lo), b = grid_cell(grid, hi);
    for (int z = a.z; z <= b.z; ++z) {
      for (int y = a.y; y <= b.y; ++y) {
        for (int x = a.x; x <= b.x; ++x) {
          const std::size_t i = linear_index(n, {x, y, z});
          grid.occupied[i / 64] |= std::uint64_t{1} << (i % 64);
        }
      }
    }
  }
}

DdaSteps dda_steps(const CellGrid& grid, const glm::dvec3& eye, const glm::dvec3& d, double t0,
                   double t1) {
  DdaSteps out;
  if (!(t1 >= t0)) return out;
  const glm::dvec3 extent = grid.box.hi - grid.box.lo;
  glm::ivec3 c = grid_cell(grid, eye + t0 * d);
  const glm::ivec3 last = grid_cell(grid, eye + t1 * d);
  glm::ivec3 step(0);
  glm::dvec3 t_next(kInf), t_delta(kInf);
  for (int k = 0; k < 3; ++k) {
    const int n = grid.resolution[k];
    if (n <= 1 || extent[k] <= 0.0 || d[k] == 0.0 || c[k] == last[k]) continue;
    const double size = extent[k] / n;
    step[k] = d[k] > 0.0 ? 1 : -1;
    const double plane = grid.box.lo[k] + size * (c[k] + (step[k] > 0 ? 1 : 0));
    t_next[k] = (plane - eye[k]) / d[k];
    t_delta[k] = size / std::abs(d[k]);
  }
  // Every axis moves |last - c| times: the walk's length is fixed, its order by t.
  int left = std::abs(last.x - c.x) + std::abs(last.y - c.y) + std::abs(last.z - c.z);
  for (;;) {
    out.steps += 1.0;
    if (grid.is_occupied(c)) out.occupied += 1.0;
    if (left-- == 0) break;
    int k = 0;
    for (int j = 1; j < 3; ++j) {
      if (t_next[j] < t_next[k]) k = j;
    }
    c[k] += step[k];
    t_next[k] = c[k] == last[k] ? kInf : t_next[k] + t_delta[k];
  }
  return out;
}

std::vector<double> hit_distances(const scene::Bvh& bvh, const scene::RayRouter& router,
                                  std::vector<std::optional<scene::RayHit>>* hits,
                                  unsigned threads) {
  const std::uint32_t width = router.camera().width;
  const std::uint32_t height = router.camera().height;
  std::vector<double> z(std::size_t{width} * height, kInf);
  if (hits != nullptr) hits->assign(z.size(), std::nullopt);
  const auto rows = [&](std::uint32_t first, std::uint32_t step) {
    for (std::uint32_t y = first; y < height; y += step) {
      for (std::uint32_t x = 0; x < width; ++x) {
        const std::size_t id = std::size_t{y} * width + x;
        const std::optional<scene::RayHit> hit =
            bvh.intersect(scene::Ray{router.camera().eye, router.direction(x, y)});
        if (!hit) continue;
        z[id] = hit->t;
        if (hits != nullptr) (*hits)[id] = hit;
      }
    }
  };
  std::vector<std::thread> pool;
  for (unsigned t = 1; t < std::max(threads, 1u); ++t) pool.emplace_back(rows, t, threads);
  rows(0, std::max(threads, 1u));
  for (std::thread& t : pool) t.join();
  return z;
}

std::uint64_t FrameFlow::bytes_sent() const {
  return std::transform_reduce(per_worker.begin(), per_worker.end(), std::uint64_t{0},
                               std::plus<>(), [](const WorkerFlow& w) { return w.bytes_sent; });
}

std::uint32_t FrameFlow::max_worker_rounds() const {
  return std::transform_reduce(
      per_worker.begin(), per_worker.end(), std::uint32_t{0},
      [](std::uint32_t a, std::uint32_t b) { return std::max(a, b); },
      [](const WorkerFlow& w) { return w.rounds; });
}

FrameFlow route_frame(const scene::RayRouter& router, std::span<const double> hit_distance,
                      std::span<const CellGrid> grids, const worker::RaySplit& split,
                      std::uint32_t workers) {
  const scene::Camera& camera = router.camera();
  const std::uint32_t width = camera.width;
  const std::uint32_t height = camera.height;
  FrameFlow flow;
  flow.workers = workers;
  flow.pixels = width * height;
  flow.per_worker.resize(workers);
  flow.finished.resize(workers);
  std::map<std::pair<std::uint32_t, std::uint32_t>, std::size_t> piece_of;  // (worker, cell)
  std::vector<std::vector<RoundRays>> piece_rounds;
  // Passed ids by (round, sender, receiver), then (to cell, from cell): what exchange_round
  // carries, in the order the workers append them (pixels ascending within a batch).
  using BatchKey = std::tuple<std::uint32_t, std::uint32_t, std::uint32_t>;
  std::map<BatchKey, std::map<std::pair<std::uint32_t, std::uint32_t>, std::vector<std::uint32_t>>>
      passed;
  const auto piece = [&](std::uint32_t w, std::uint32_t c) -> std::size_t {
    auto [it, added] = piece_of.try_emplace({w, c}, flow.pieces.size());
    if (added) {
      flow.pieces.push_back(PieceFlow{.worker = w, .cell = c});
      piece_rounds.emplace_back();
    }
    return it->second;
  };
  for (std::uint32_t y = 0; y < height; ++y) {
    for (std::uint32_t x = 0; x < width; ++x) {
      const std::optional<std::uint32_t> first = router.first_cell(x, y);
      if (!first) continue;
      const std::uint32_t id = y * width + x;
      ++flow.rays_started;
      const double t_hit = hit_distance[id];
      const glm::dvec3 d = router.direction(x, y);
      std::uint32_t cell = *first;
      for (std::uint32_t round = 0;; ++round) {
        const std::uint32_t w = split.worker_of(cell, id);
        PieceFlow& p = flow.pieces[piece(w, cell)];
        std::vector<RoundRays>& rounds = piece_rounds[piece(w, cell)];
        if (rounds.size() <= round) rounds.resize(round + 1);
        RoundRays& r = rounds[round];
        ++r.rays;
        r.first_row = std::min(r.first_row, y);
        r.last_row = std::max(r.last_row, y);
        ++p.rays_in;
        if (round == 0) ++p.rays_first;
        if (flow.rounds.size() <= round) flow.rounds.resize(round + 1);
        ++flow.rounds[round].rays;
        const std::optional<std::uint32_t> next = router.next_cell(x, y, cell);
        const bool hit_here =
            std::isfinite(t_hit) && (!next || t_hit < router.entry_distance(x, y, *next));
        double t0 = 0.0, t1 = scene::kClipFarAway;
        const CellGrid& grid = grids[cell];
        if (scene::clip_to_box(camera.eye, d, grid.box.lo, grid.box.hi, t0, t1)) {
          const DdaSteps walk =
              dda_steps(grid, camera.eye, d, t0, hit_here ? std::min(t_hit, t1) : t1);
          p.dda_steps += walk.steps;
          p.occupied_steps += walk.occupied;
        }
        if (hit_here) {
          ++p.hits;
          ++flow.hits;
          flow.finished[w].push_back(id);
          break;
        }
        if (!next) {
          ++p.rays_left;
          break;
        }
        ++p.rays_passed;
        passed[{round, w, split.worker_of(*next, id)}][{*next, cell}].push_back(id);
        cell = *next;
      }
    }
  }
  // A piece's casts: per round, the bands of worker/bands.h over the rows it spans.
  for (std::size_t k = 0; k < flow.pieces.size(); ++k) {
    PieceFlow& p = flow.pieces[k];
    for (const RoundRays& r : piece_rounds[k]) {
      if (r.rays == 0) continue;
      const std::uint64_t rows = r.last_row + 1 - r.first_row;
      p.band_casts += static_cast<std::uint32_t>(worker::overlap_bands(r.rays, rows));
      p.band_pixels += rows * width;
      ++p.rounds;
    }
  }
  // A worker's rounds: those in which any of its pieces cast.
  std::vector<std::vector<bool>> cast_in(workers, std::vector<bool>(flow.rounds.size(), false));
  for (std::size_t k = 0; k < flow.pieces.size(); ++k) {
    const PieceFlow& p = flow.pieces[k];
    WorkerFlow& w = flow.per_worker[p.worker];
    w.rays_in += p.rays_in;
    w.hits += p.hits;
    w.rays_passed += p.rays_passed;
    for (std::size_t r = 0; r < piece_rounds[k].size(); ++r) {
      if (piece_rounds[k][r].rays > 0) cast_in[p.worker][r] = true;
    }
  }
  for (std::uint32_t w = 0; w < workers; ++w) {
    flow.per_worker[w].rounds =
        static_cast<std::uint32_t>(std::count(cast_in[w].begin(), cast_in[w].end(), true));
  }
  // The bytes, encoded by the workers' own codec (the frame tag's value does not change them).
  std::vector<std::vector<std::uint64_t>> out_bytes(flow.rounds.size(),
                                                    std::vector<std::uint64_t>(workers, 0));
  std::vector<std::vector<std::uint64_t>> in_bytes = out_bytes;
  for (const auto& [key, by_cells] : passed) {
    const auto [round, from, to] = key;
    std::vector<worker::RayBatch> batches;
    for (const auto& [cells, ids] : by_cells) batches.push_back({cells.first, cells.second, ids});
    const std::uint64_t bytes = worker::encode_batches(0, batches).size();
    flow.per_worker[from].bytes_sent += bytes;
    ++flow.per_worker[from].messages_sent;
    flow.rounds[round].bytes += bytes;
    if (from != to) {  // a worker's rays to a cell it holds itself stay home
      out_bytes[round][from] += bytes;
      in_bytes[round][to] += bytes;
    }
  }
  for (std::size_t r = 0; r < flow.rounds.size(); ++r) {
    flow.rounds[r].max_worker_bytes =
        std::max(*std::max_element(out_bytes[r].begin(), out_bytes[r].end()),
                 *std::max_element(in_bytes[r].begin(), in_bytes[r].end()));
  }
  return flow;
}

std::array<double, CostModel::kTerms> CostModel::terms(const PieceFlow& p) {
  return {static_cast<double>(p.rays_in), p.dda_steps, p.occupied_steps,
          static_cast<double>(p.hits),
          static_cast<double>(p.band_casts), static_cast<double>(p.band_pixels)};
}

double CostModel::piece_ms(const PieceFlow& p) const {
  const std::array<double, kTerms> t = terms(p);
  return std::inner_product(t.begin(), t.end(), piece.begin(), 0.0);
}

namespace {

// Least squares of y on the columns of `x` chosen by `mask`, by the normal equations (a few
// unknowns, scaled so every column has unit norm); nullopt where they are singular.
template <std::size_t kColumns>
std::optional<std::array<double, kColumns>> least_squares(
    std::span<const std::array<double, kColumns>> x, std::span<const double> y, unsigned mask) {
  std::vector<std::size_t> cols;
  for (std::size_t k = 0; k < kColumns; ++k) {
    if ((mask >> k) & 1u) cols.push_back(k);
  }
  const std::size_t n = cols.size();
  std::vector<double> scale(n, 0.0);
  for (std::size_t i = 0; i < n; ++i) {
    for (const auto& row : x) scale[i] += row[cols[i]] * row[cols[i]];
    scale[i] = std::sqrt(scale[i]);
    if (scale[i] == 0.0) return std::nullopt;
  }
  std::vector<std::vector<double>> a(n, std::vector<double>(n + 1, 0.0));
  for (std::size_t s = 0; s < x.size(); ++s) {
    for (std::size_t i = 0; i < n; ++i) {
      const double xi = x[s][cols[i]] / scale[i];
      for (std::size_t j = 0; j < n; ++j) a[i][j] += xi * x[s][cols[j]] / scale[j];
      a[i][n] += xi * y[s];
    }
  }
  for (std::size_t i = 0; i < n; ++i) {  // Gauss-Jordan with partial pivoting
    std::size_t pivot = i;
    for (std::size_t r = i + 1; r < n; ++r) {
      if (std::abs(a[r][i]) > std::abs(a[pivot][i])) pivot = r;
    }
    if (std::abs(a[pivot][i]) < 1e-12) return std::nullopt;
    std::swap(a[i], a[pivot]);
    for (std::size_t r = 0; r < n; ++r) {
      if (r == i) continue;
      const double f = a[r][i] / a[i][i];
      for (std::size_t j = i; j <= n; ++j) a[r][j] -= f * a[i][j];
    }
  }
  std::array<double, kColumns> beta{};
  for (std::size_t i = 0; i < n; ++i) beta[cols[i]] = a[i][n] / a[i][i] / scale[i];
  return beta;
}

// The non-negative least squares fit over every subset of the columns; nullopt where none is.
template <std::size_t kColumns>
std::optional<std::array<double, kColumns>> non_negative_fit(
    std::span<const std::array<double, kColumns>> x, std::span<const double> y) {
  std::optional<std::array<double, kColumns>> best;
  double best_sse = kInf;
  for (unsigned mask = 1; mask < (1u << kColumns); ++mask) {
    const std::optional<std::array<double, kColumns>> beta = least_squares<kColumns>(x, y, mask);
    if (!beta || std::any_of(beta->begin(), beta->end(), [](double b) { return b < 0.0; })) {
      continue;
    }
    double sse = 0.0;
    for (std::size_t s = 0; s < x.size(); ++s) {
      const double e = std::inner_product(x[s].begin(), x[s].end(), beta->begin(), 0.0) - y[s];
      sse += e * e;
    }
    if (sse < best_sse) {
      best_sse = sse;
      best = beta;
    }
  }
  return best;
}

}  // namespace

absl::StatusOr<CostModel> calibrate(std::span<const CalibrationSample> samples,
                                    std::span<const RankSample> ranks, double wall_per_cpu) {
  if (samples.empty()) return absl::InvalidArgumentError("calibration: no measured pieces");
  std::vector<std::array<double, CostModel::kTerms>> x;
  std::vector<double> y;
  for (const CalibrationSample& s : samples) {
    x.push_back(CostModel::terms(s.simulated));
    y.push_back(s.measured_cpu_ms);
  }
  const std::optional<std::array<double, CostModel::kTerms>> piece =
      non_negative_fit<CostModel::kTerms>(x, y);
  if (!piece) return absl::InvalidArgumentError("calibration: no non-negative fit");
  CostModel model;
  model.piece = *piece;
  model.wall_per_cpu = wall_per_cpu;
  if (!ranks.empty()) {
    std::vector<std::array<double, 2>> rx;
    std::vector<double> ry;
    for (const RankSample& r : ranks) {
      rx.push_back({1.0, r.peer_exchanges});
      ry.push_back(r.residual_ms);
    }
    if (const std::optional<std::array<double, 2>> rank = non_negative_fit<2>(rx, ry)) {
      model.rank_ms = (*rank)[0];
      model.exchange_ms = (*rank)[1];
    }
  }
  return model;
}

std::string describe(const CostModel& model) {
  std::string out;
  for (int k = 0; k < CostModel::kTerms; ++k) {
    out += fmt::format("{} {:.4g} ms, ", CostModel::kTermNames[k], model.piece[k]);
  }
  return out + fmt::format("rank {:.3f} ms a frame, exchange {:.3f} ms a round with peers, "
                           "wall/CPU {:.3f}",
                           model.rank_ms, model.exchange_ms, model.wall_per_cpu);
}

std::optional<NetworkModel> network_preset(const std::string& name) {
  // Typical small-message figures of MPI over each (OSU latency benchmarks as vendors and
  // papers publish them), not measured here: this machine has no network between hosts.
  if (name == "25gbe") return NetworkModel{"25gbe", 25.0, 2.0, 25.0};    // TCP, kernel stack
  if (name == "ib100") return NetworkModel{"ib100", 1.5, 0.3, 100.0};    // EDR InfiniBand, RDMA
  return std::nullopt;
}

FramePrediction predict(const FrameFlow& flow, const CostModel& model, const NetworkModel& network,
                        double routing_ms, const MasterCost& master) {
  FramePrediction out;
  out.workers = flow.workers;
  out.rank_cpu_ms.assign(flow.workers,
                         model.overhead_ms(flow.workers, flow.rounds.size(), routing_ms));
  for (const PieceFlow& p : flow.pieces) out.rank_cpu_ms[p.worker] += model.piece_ms(p);
  // The compute path is taken as the hottest rank's work: a worker casts its rounds one after
  // another and every exchange waits for the slowest, so the frame takes at least that (more
  // where different workers are the slowest in different rounds: a lower bound).
  const auto hottest = std::max_element(out.rank_cpu_ms.begin(), out.rank_cpu_ms.end());
  out.hottest = static_cast<std::uint32_t>(hottest - out.rank_cpu_ms.begin());
  out.max_rank_cpu_ms = *hottest;
  out.compute_ms = model.wall_per_cpu * out.max_rank_cpu_ms;
  const double per_round_us =
      network.latency_us + network.message_us * static_cast<double>(flow.workers - 1);
  // Rounds' exchanges, plus the camera's broadcast and the finished pixels' gather.
  out.latency_ms = (static_cast<double>(flow.workers > 1 ? flow.rounds.size() : 0) * per_round_us +
                    2.0 * (network.latency_us +
                           network.message_us * static_cast<double>(flow.workers))) *
                   1e-3;
  out.bytes_ms = network.transfer_ms(master.gather_bytes);
  for (const RoundFlow& r : flow.rounds) out.bytes_ms += network.transfer_ms(r.max_worker_bytes);
  out.composite_ms = master.composite_ms;
  out.encode_ms = master.encode_ms;
  out.frame_ms =
      out.compute_ms + out.latency_ms + out.bytes_ms + out.composite_ms + out.encode_ms;
  return out;
}

}  // namespace shardcast::bench
