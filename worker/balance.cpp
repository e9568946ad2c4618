#include "worker/balance.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <optional>


namespace shardcast::worker {

Placement Placement::primaries(std::uint32_t cells, std::uint32_t leaves_per_worker) {
  std::vector<std::uint32_t> owner(cells);
  for (std::uint32_t c = 0; c < cells; ++c) owner[c] = c / std::max(leaves_per_worker, 1u);
  return owned(owner);
}

Placement Placement::owned(std::span<const std::uint32_t> owner) {
  Placement placement;
  placement.holders.reserve(owner.size());
  for (std::uint32_t w : owner) placement.holders.push_back({w});
  return placement;
}

std::uint32_t Placement::worker_count() const {
  std::uint32_t workers = 0;
  for (const auto& h : holders) {
    for (std::uint32_t w : h) workers = std::max(workers, w + 1);
  }
  return workers;
}

std::vector<std::uint32_t> Placement::owners() const {
  std::vector<std::uint32_t> out;
  out.reserve(holders.size());
  for (const auto& h : holders) out.push_back(h.empty() ? 0 : h[0]);
  return out;
}

std::vector<std::uint32_t> Placement::own_cells(std::uint32_t worker) const {
  std::vector<std::uint32_t> cells;
  for (std::uint32_t c = 0; c < holders.size(); ++c) {
    if (!holders[c].empty() && holders[c][0] == worker) cells.push_back(c);
  }
  return cells;
}

std::vector<std::uint32_t> Placement::cells_of(std::uint32_t worker) const {
  std::vector<std::uint32_t> cells = own_cells(worker);
  const std::vector<std::uint32_t> replicas = replicas_of(worker);
  cells.insert(cells.end(), replicas.begin(), replicas.end());
  return cells;
}

std::vector<std::uint32_t> Placement::replicas_of(std::uint32_t worker) const {
  std::vector<std::uint32_t> cells;
  for (std::uint32_t c = 0; c < holders.size(); ++c) {
    if (!holders[c].empty() && holders[c][0] != worker && holds(worker, c)) cells.push_back(c);
  }
  return cells;
}

bool Placement::holds(std::uint32_t worker, std::uint32_t cell) const {
  if (cell >= holders.size()) return false;
  const std::vector<std::uint32_t>& h = holders[cell];
  return std::find(h.begin(), h.end(), worker) != h.end();
}

std::size_t Placement::replica_count() const {
  std::size_t count = 0;
  for (const auto& h : holders) count += h.empty() ? 0 : h.size() - 1;
  return count;
}

Placement plan_replicas(const Placement& primaries, std::span<const std::uint64_t> cell_bytes,
                        std::span<const std::uint64_t> room) {
  const auto n = static_cast<std::uint32_t>(room.size());
  Placement placement = primaries;
  std::vector<std::vector<std::uint32_t>> own(n);
  std::size_t most_own = 0;
  for (std::uint32_t w = 0; w < n; ++w) {
    own[w] = primaries.own_cells(w);
    most_own = std::max(most_own, own[w].size());
  }
  std::vector<std::uint64_t> left(room.begin(), room.end());
  // Pick j of distance d from worker o is o's cell (j + d) mod (its cells): at one cell a
  // worker, the distances alone, as chained replication takes them.
  for (std::size_t pick = 0; pick < most_own; ++pick) {
    for (std::uint32_t distance = 1; distance < n; ++distance) {
      for (std::uint32_t w = 0; w < n; ++w) {
        const std::vector<std::uint32_t>& cells = own[(w + n - distance) % n];
        if (pick >= cells.size()) continue;
        const std::uint32_t cell = cells[(pick + distance) % cells.size()];
        if (cell >= cell_bytes.size() || cell_bytes[cell] > left[w] || placement.holds(w, cell)) {
          continue;
        }
        left[w] -= cell_bytes[cell];
        placement.holders[cell].push_back(w);
      }
    }
  }
  for (auto& h : placement.holders) std::sort(h.begin() + 1, h.end());
  return placement;
}

namespace {

// Each worker's load: the shares it has of the cells it holds.
std::vector<double> worker_loads(const Placement& placement,
                                 const std::vector<std::vector<double>>& shares,
                                 std::uint32_t workers) {
  std::vector<double> load(workers, 0.0);
  for (std::uint32_t c = 0; c < placement.cell_count(); ++c) {
    for (std::size_t k = 0; k < shares[c].size(); ++k) {
      load[placement.holders[c][k]] += shares[c][k];
    }
  }
  return load;
}

}  // namespace

double balanced_max_load(const Placement& placement, std::span<const double> loads,
                         std::uint32_t workers) {
  const std::vector<double> load =
      worker_loads(placement, balanced_shares(placement, loads, workers), workers);
  return load.empty() ? 0.0 : *std::max_element(load.begin(), load.end());
}

Placement plan_replicas_by_load(const Placement& primaries,
                                std::span<const std::uint64_t> cell_bytes,
                                std::span<const std::uint64_t> room,
                                std::span<const double> cell_load) {
  const auto workers = static_cast<std::uint32_t>(room.size());
  const std::uint32_t cells = primaries.cell_count();
  Placement placement = primaries;
  if (workers < 2 || cell_bytes.size() != cells || cell_load.size() != cells) return placement;
  std::vector<std::uint64_t> left(room.begin(), room.end());
  const double mean = std::accumulate(cell_load.begin(), cell_load.end(), 0.0) / workers;
  for (;;) {
    // The busiest worker's cells, by the shares.
    const std::vector<std::vector<double>> shares =
        balanced_shares(placement, cell_load, workers);
    const std::vector<double> load = worker_loads(placement, shares, workers);
    const auto b = static_cast<std::uint32_t>(
        std::max_element(load.begin(), load.end()) - load.begin());
    const double busiest = load[b];
    double best = busiest;
    std::uint32_t best_cell = cells, best_worker = workers;
    for (std::uint32_t c = 0; c < cells; ++c) {
      const std::vector<std::uint32_t>& h = placement.holders[c];
      const auto at = std::find(h.begin(), h.end(), b);
      if (at == h.end() || shares[c][static_cast<std::size_t>(at - h.begin())] <= 0.0) continue;
      for (std::uint32_t w = 0; w < workers; ++w) {
        if (placement.holds(w, c) || cell_bytes[c] > left[w]) continue;
        Placement tried = placement;
        tried.holders[c].push_back(w);
        std::sort(tried.holders[c].begin() + 1, tried.holders[c].end());
        const double max = balanced_max_load(tried, cell_load, workers);
        // Ties go to the smaller copy.
        if (max < best - 1e-12 ||
            (best_cell < cells && max <= best + 1e-12 && cell_bytes[c] < cell_bytes[best_cell])) {
          best = max;
          best_cell = c;
          best_worker = w;
        }
      }
    }
    if (best_cell == cells || busiest - best < kLeastReplicaGain * mean) break;
    left[best_worker] -= cell_bytes[best_cell];
    placement.holders[best_cell].push_back(best_worker);
    std::sort(placement.holders[best_cell].begin() + 1, placement.holders[best_cell].end());
  }
  // The room left takes the chain's copies, so that a view the window did not see finds a
  // placement as spread as the chain's.
  return plan_replicas(placement, cell_bytes, left);
}

std::vector<std::uint32_t> plan_owners_by_load(const Placement& current,
                                               std::span<const std::uint64_t> cell_bytes,
                                               std::span<const std::uint64_t> capacity,
                                               std::span<const double> cell_load) {
  const auto workers = static_cast<std::uint32_t>(capacity.size());
  const std::uint32_t cells = current.cell_count();
  std::vector<std::uint32_t> owner = current.owners();
  if (workers < 2 || cell_bytes.size() != cells || cell_load.size() != cells) return owner;
  std::vector<double> load(workers, 0.0);
  std::vector<std::uint64_t> own_bytes(workers, 0);
  for (std::uint32_t c = 0; c < cells; ++c) {
    if (owner[c] >= workers) return current.owners();
    load[owner[c]] += cell_load[c];
    own_bytes[owner[c]] += cell_bytes[c];
  }
  const double mean = std::accumulate(load.begin(), load.end(), 0.0) / workers;
  if (!(mean > 0.0)) return owner;
  std::uint64_t leaf_bytes = 0;
  for (std::uint64_t b : cell_bytes) leaf_bytes += b;
  const double mean_leaf_bytes = std::max(1.0, static_cast<double>(leaf_bytes) / cells);
  const auto fits = [&](std::uint32_t w, std::uint64_t in, std::uint64_t out) {
    return own_bytes[w] + in - out <= capacity[w];
  };
  std::vector<bool> moved(cells, false);
  // The owners after each move.
  std::vector<std::vector<std::uint32_t>> after;
  for (;;) {
    const auto b = static_cast<std::uint32_t>(
        std::max_element(load.begin(), load.end()) - load.begin());
    constexpr std::uint32_t kNone = std::numeric_limits<std::uint32_t>::max();
    double best = load[b] - kLeastReplicaGain * mean;
    std::uint32_t best_cell = kNone, best_worker = kNone, best_back = kNone;
    const auto consider = [&](std::uint32_t c, std::uint32_t w, std::uint32_t d) {
      const double back = d == kNone ? 0.0 : cell_load[d];
      const std::uint64_t back_bytes = d == kNone ? 0 : cell_bytes[d];
      if (!fits(w, cell_bytes[c], back_bytes) || !fits(b, back_bytes, cell_bytes[c])) return;
      // A move's cost: the pair's larger load, and the bytes it makes a worker read.
      double loaded = current.holds(w, c) ? 0.0 : static_cast<double>(cell_bytes[c]);
      if (d != kNone && !current.holds(b, d)) loaded += static_cast<double>(cell_bytes[d]);
      const double score = std::max(load[b] - cell_load[c] + back, load[w] + cell_load[c] - back) +
                           kMigrationPenalty * mean * loaded / mean_leaf_bytes;
      if (score < best) {
        best = score;
        best_cell = c;
        best_worker = w;
        best_back = d;
      }
    };
    for (std::uint32_t c = 0; c < cells; ++c) {
      if (owner[c] != b || moved[c] || !(cell_load[c] > 0.0)) continue;
      for (std::uint32_t w = 0; w < workers; ++w) {
        if (w == b) continue;
        consider(c, w, kNone);
        for (std::uint32_t d = 0; d < cells; ++d) {
          if (owner[d] == w && !moved[d] && cell_load[d] < cell_load[c]) consider(c, w, d);
        }
      }
    }
    if (best_cell == kNone) break;
    const auto move = [&](std::uint32_t c, std::uint32_t from, std::uint32_t to) {
      owner[c] = to;
      moved[c] = true;
      load[from] -= cell_load[c];
      load[to] += cell_load[c];
      own_bytes[from] -= cell_bytes[c];
      own_bytes[to] += cell_bytes[c];
    };
    move(best_cell, b, best_worker);
    if (best_back != kNone) move(best_back, best_worker, b);
    after.push_back(owner);
  }
  // The longest run of the moves the budget has a way to (two full workers cannot swap).
  for (auto owners = after.rbegin(); owners != after.rend(); ++owners) {
    if (!migration_steps(current, Placement::owned(*owners), cell_bytes, capacity,
                         kMostMigrationSteps - 1)
             .empty()) {
      return *owners;
    }
  }
  return current.owners();
}

Placement next_migration_step(const Placement& current, const Placement& full_target,
                              std::span<const std::uint64_t> cell_bytes,
                              std::span<const std::uint64_t> capacity) {
  const auto workers = static_cast<std::uint32_t>(capacity.size());
  const std::uint32_t cells = current.cell_count();
  if (full_target.cell_count() != cells || cell_bytes.size() != cells) return current;
  // Until every leaf is on its new primary the steps go to the primaries alone: a replica kept
  // or loaded meanwhile would take the room a move passes through.
  bool primaries_placed = true;
  for (std::uint32_t c = 0; c < cells; ++c) {
    primaries_placed = primaries_placed && current.holds(full_target.primary_of(c), c);
  }
  const Placement owners_only = Placement::owned(full_target.owners());
  const Placement& target = primaries_placed ? full_target : owners_only;
  std::vector<std::vector<std::uint32_t>> holders(cells);
  std::vector<std::uint64_t> used(workers, 0);
  // Worker w holds leaf c after the step, where it is not already and its room allows.
  const auto take = [&](std::uint32_t c, std::uint32_t w) {
    const std::vector<std::uint32_t>& h = holders[c];
    if (w >= workers || std::find(h.begin(), h.end(), w) != h.end() ||
        used[w] + cell_bytes[c] > capacity[w]) {
      return;
    }
    holders[c].push_back(w);
    used[w] += cell_bytes[c];
  };
  // A copy the target does not want goes once one of the leaf's holders in the target holds it
  // (that one keeps it through the step); any other stays for now.
  for (std::uint32_t c = 0; c < cells; ++c) {
    const std::vector<std::uint32_t>& in_target = target.holders[c];
    const bool settled = std::any_of(in_target.begin(), in_target.end(),
                                     [&](std::uint32_t w) { return current.holds(w, c); });
    for (std::uint32_t w : current.holders[c]) {
      if (w >= workers || (!target.holds(w, c) && settled)) continue;
      holders[c].push_back(w);
      used[w] += cell_bytes[c];
    }
  }
  // Then each worker loads what it lacks of the target, as its room allows: the leaves it is
  // to be the primary of first (their old copies can go at the next step), then the replicas.
  for (const bool primaries : {true, false}) {
    for (std::uint32_t c = 0; c < cells; ++c) {
      const std::vector<std::uint32_t>& in_target = target.holders[c];
      for (std::size_t k = primaries ? 0 : 1; k < (primaries ? 1 : in_target.size()); ++k) {
        take(c, in_target[k]);
      }
    }
  }
  // Room the moves leave keeps the copies held now that would go (those the full target wants
  // first): they balance the frames between the steps, and are the first to go at the next.
  if (!primaries_placed) {
    for (const bool wanted : {true, false}) {
      for (std::uint32_t c = 0; c < cells; ++c) {
        for (std::uint32_t w : current.holders[c]) {
          if (full_target.holds(w, c) == wanted) take(c, w);
        }
      }
    }
  }
  // Its primary: the target's where that holds it, else the one it had, else any holder.
  Placement step;
  step.holders = std::move(holders);
  for (std::uint32_t c = 0; c < cells; ++c) {
    std::vector<std::uint32_t>& h = step.holders[c];
    for (const std::uint32_t primary : {target.primary_of(c), current.primary_of(c)}) {
      const auto at = std::find(h.begin(), h.end(), primary);
      if (at == h.end()) continue;
      std::rotate(h.begin(), at, at + 1);
      break;
    }
    if (!h.empty()) std::sort(h.begin() + 1, h.end());
  }
  return step;
}

std::vector<Placement> migration_steps(const Placement& current, const Placement& target,
                                       std::span<const std::uint64_t> cell_bytes,
                                       std::span<const std::uint64_t> capacity,
                                       std::size_t most_steps) {
  std::vector<Placement> steps;
  Placement at = current;
  while (at.holders != target.holders && steps.size() < most_steps) {
    Placement next = next_migration_step(at, target, cell_bytes, capacity);
    if (next.holders == at.holders) return {};
    steps.push_back(next);
    at = std::move(next);
  }
  if (at.holders != target.holders) return {};
  return steps;
}

RaySplit RaySplit::primaries(const Placement& placement) {
  RaySplit split;
  split.owners = placement.owners();
  return split;
}

std::uint32_t RaySplit::worker_of(std::uint32_t cell, std::uint32_t pixel) const {
  if (cell >= cells.size() || cells[cell].ends.empty()) return owner_of(cell);
  const CellSplit& split = cells[cell];
  const auto k = static_cast<std::size_t>(
      std::upper_bound(split.ends.begin(), split.ends.end(), pixel) - split.ends.begin());
  return split.workers[std::min(k, split.workers.size() - 1)];
}

bool RaySplit::casts(std::uint32_t worker, std::uint32_t cell) const {
  if (cell >= cells.size() || cells[cell].ends.empty()) return worker == owner_of(cell);
  const std::vector<std::uint32_t>& w = cells[cell].workers;
  return std::find(w.begin(), w.end(), worker) != w.end();
}

std::vector<std::vector<double>> balanced_shares(
    const Placement& placement, std::span<const double> loads, std::uint32_t workers,
    std::span<const double> base, double piece_cost, std::span<const std::vector<double>> start) {
  const std::uint32_t cells = placement.cell_count();
  // Every cell starts where the last frame had it (or on its own worker); then, while some
  // worker is busier than another it can reach, work moves along the shortest chain of holders
  // between them (the busiest worker gives part of a cell to another holder of it, which may
  // give part of another cell on, and so on), by as much as evens the two ends. Each step
  // lowers the busiest load or the number of workers at it, so the loads end as even as the
  // placement allows; and the shortest chains move the fewest rays, so a cell stays on as few
  // holders as its load needs. A holder's piece of a cell costs `piece_cost` beside its share
  // (the fixed cost of its casts), so a move that gives a worker a new piece must be worth it.
  const double total = std::accumulate(loads.begin(), loads.end(), 0.0);
  const double mean = total / std::max<std::uint32_t>(workers, 1);
  const double enough = 1e-3 * mean;
  constexpr double kLeastNewPiece = 0.03;  // of the mean load: no slivers
  std::vector<std::vector<double>> shares(cells);
  std::vector<double> load(workers, 0.0);
  for (std::uint32_t w = 0; w < workers && w < base.size(); ++w) load[w] = base[w];
  for (std::uint32_t c = 0; c < cells; ++c) {
    const std::size_t holders = placement.holders[c].size();
    shares[c].assign(holders, 0.0);
    if (c < start.size() && start[c].size() == holders) {
      // A start share that has become a sliver goes to the cell's largest, so that pieces do
      // not pile up over a path.
      std::size_t largest = 0;
      for (std::size_t k = 0; k < holders; ++k) {
        shares[c][k] = start[c][k] * loads[c];
        if (shares[c][k] > shares[c][largest]) largest = k;
      }
      for (std::size_t k = 0; k < holders; ++k) {
        if (k == largest || shares[c][k] >= kLeastNewPiece * mean) continue;
        shares[c][largest] += shares[c][k];
        shares[c][k] = 0.0;
      }
      if (shares[c][largest] <= 0.0) shares[c][0] = loads[c];  // a start with nothing
    } else {
      shares[c][0] = loads[c];
    }
    for (std::size_t k = 0; k < holders; ++k) {
      if (shares[c][k] > 0.0) load[placement.holders[c][k]] += shares[c][k] + piece_cost;
    }
  }
  // from[v]: how v was reached: the worker before it and the cell passed along.
  struct Step {
    std::uint32_t worker = 0;
    std::uint32_t cell = 0;
    std::uint32_t giver_slot = 0;     // the giver's index in holders[cell]
    std::uint32_t receiver_slot = 0;  // the receiver's
  };
  constexpr int kMostMoves = 1000;
  for (int move = 0; move < kMostMoves && total > 0.0; ++move) {
    std::vector<std::uint32_t> order(workers);
    std::iota(order.begin(), order.end(), 0u);
    std::sort(order.begin(), order.end(), [&](std::uint32_t a, std::uint32_t b) {
      return load[a] > load[b] || (load[a] == load[b] && a < b);
    });
    bool moved = false;
    for (std::uint32_t busiest : order) {
      std::vector<int> seen(workers, 0);
      std::vector<Step> from(workers);
      std::vector<std::uint32_t> queue = {busiest};
      seen[busiest] = 1;
      std::uint32_t target = busiest;
      const auto is_new = [&](const Step& step) {
        return shares[step.cell][step.receiver_slot] <= 0.0;
      };
      for (std::size_t q = 0; q < queue.size() && target == busiest; ++q) {
        const std::uint32_t u = queue[q];
        for (std::uint32_t c = 0; c < cells && target == busiest; ++c) {
          const std::vector<std::uint32_t>& h = placement.holders[c];
          const auto giver = std::find(h.begin(), h.end(), u);
          if (giver == h.end() || shares[c][giver - h.begin()] <= 0.0) continue;
          for (std::uint32_t k = 0; k < h.size(); ++k) {
            const std::uint32_t v = h[k];
            if (seen[v]) continue;
            seen[v] = 1;
            from[v] = {u, c, static_cast<std::uint32_t>(giver - h.begin()), k};
            queue.push_back(v);
            const double entry = is_new(from[v]) ? piece_cost : 0.0;
            if (load[v] + entry < load[busiest] - enough) {
              target = v;
              break;
            }
          }
        }
      }
      if (target == busiest) continue;
      // The amount: half the difference of the ends (the target's new piece counted), and no
      // more than any giver has.
      double amount =
          0.5 * (load[busiest] - load[target] - (is_new(from[target]) ? piece_cost : 0.0));
      bool new_piece = false;
      bool worth_it = true;
      for (std::uint32_t v = target; v != busiest; v = from[v].worker) {
        amount = std::min(amount, shares[from[v].cell][from[v].giver_slot]);
        if (is_new(from[v])) {
          new_piece = true;
          // A worker between the ends gains a piece's cost: it must stay below the busiest.
          if (v != target && load[v] + piece_cost >= load[busiest] - enough) worth_it = false;
        }
      }
      // A holder's first piece of a cell costs a cast of its own: not worth it for a sliver.
      if (!worth_it || amount <= 0.0 || (new_piece && amount < kLeastNewPiece * mean)) continue;
      for (std::uint32_t v = target; v != busiest; v = from[v].worker) {
        const Step& step = from[v];
        if (is_new(step)) load[v] += piece_cost;
        shares[step.cell][step.giver_slot] -= amount;
        shares[step.cell][step.receiver_slot] += amount;
        if (shares[step.cell][step.giver_slot] <= 0.0) load[step.worker] -= piece_cost;
      }
      load[busiest] -= amount;
      load[target] += amount;
      moved = true;
      break;
    }
    if (!moved) break;
  }
  return shares;
}

BalancePlanner::BalancePlanner(std::uint32_t cells, std::uint32_t workers)
    : cost_per_ray_(cells, 1.0), pass_on_(cells, 1.0), overhead_(workers, 0.0) {}

void BalancePlanner::forget() {
  std::fill(cost_per_ray_.begin(), cost_per_ray_.end(), 1.0);
  std::fill(pass_on_.begin(), pass_on_.end(), 1.0);
  std::fill(overhead_.begin(), overhead_.end(), 0.0);
  predicted_.clear();
  fractions_.clear();
  fractions_holders_.clear();
  piece_cost_ = 0.0;
  has_history_ = false;
  has_overhead_ = false;
  has_piece_cost_ = false;
}

namespace {

// The fixed CPU cost of a holder's piece of a cell, fitted over a frame's work: each entry's
// CPU time is the piece's cost plus its cell's cost per ray times its rays, least squares over
// every cell cast by more than one holder (a cell with one holder says nothing of the split);
// nullopt where no cell was.
std::optional<double> fit_piece_cost(std::span<const CellWork> work, std::size_t cells) {
  std::vector<double> a(cells, 0.0), b(cells, 0.0), d(cells, 0.0);
  for (const CellWork& w : work) {
    if (w.cell >= cells || w.rays_in == 0) continue;
    const auto r = static_cast<double>(w.rays_in);
    a[w.cell] += w.cpu_ms * r;
    b[w.cell] += r;
    d[w.cell] += r * r;
  }
  // For a given piece cost F, a cell's best cost per ray is (a - F b) / d; an entry's error is
  // then u - F v with u = cpu - r a / d and v = 1 - r b / d, so the best F is sum(u v) / sum(v^2).
  double uv = 0.0, vv = 0.0;
  for (const CellWork& w : work) {
    if (w.cell >= cells || w.rays_in == 0 || d[w.cell] <= 0.0) continue;
    const auto r = static_cast<double>(w.rays_in);
    const double u = w.cpu_ms - r * a[w.cell] / d[w.cell];
    const double v = 1.0 - r * b[w.cell] / d[w.cell];
    uv += u * v;
    vv += v * v;
  }
  if (vv < 1e-6) return std::nullopt;
  return std::max(0.0, uv / vv);
}

}  // namespace

void BalancePlanner::record(std::span<const CellWork> work,
                            std::span<const double> worker_cpu_ms) {
  // The workers' overheads, against the prediction the last plan made in CPU ms.
  if (!predicted_.empty() && worker_cpu_ms.size() == predicted_.size()) {
    const double keep = has_overhead_ ? 1.0 - kDamping : 0.0;
    for (std::size_t w = 0; w < predicted_.size(); ++w) {
      overhead_[w] = keep * overhead_[w] + (1.0 - keep) * (worker_cpu_ms[w] - predicted_[w]);
    }
    has_overhead_ = true;
  }
  predicted_.clear();
  const std::size_t cells = cost_per_ray_.size();
  if (const std::optional<double> fitted = fit_piece_cost(work, cells)) {
    const double keep = has_piece_cost_ ? 1.0 - kDamping : 0.0;
    piece_cost_ = keep * piece_cost_ + (1.0 - keep) * *fitted;
    has_piece_cost_ = true;
  }
  std::vector<double> rays(cells, 0.0), passed(cells, 0.0), cpu(cells, 0.0);
  for (const CellWork& w : work) {
    if (w.cell >= cells) continue;
    rays[w.cell] += static_cast<double>(w.rays_in);
    passed[w.cell] += static_cast<double>(w.rays_passed);
    // The cost per ray beside the pieces' fixed costs.
    cpu[w.cell] += w.rays_in > 0 ? std::max(0.0, w.cpu_ms - piece_cost_) : 0.0;
  }
  // A cell no ray reached keeps what it had, and so does one that few rays reached: over a
  // handful of rays its casts' fixed cost (beyond the fitted piece cost) reads as a cost per
  // ray thousands of times the others' (at 8 workers, 5.5 ms over 2 rays), which the next
  // frames' loads follow until the damping wears it off: one worker was given nearly every
  // cell's rays for six views. On the first frame such a cell takes the mean of the cells
  // measured, so that the costs are in one unit.
  const double frame_rays = std::accumulate(rays.begin(), rays.end(), 0.0);
  const auto learns = [&](std::size_t c) {
    return rays[c] > 0.0 && rays[c] >= kLeastRaysToLearn * frame_rays;
  };
  double measured_cost = 0.0;
  int measured = 0;
  for (std::size_t c = 0; c < cells; ++c) {
    if (!learns(c)) continue;
    const double cost = std::max(cpu[c], 1e-6) / rays[c];
    const double on = passed[c] / rays[c];
    const double keep = has_history_ ? 1.0 - kDamping : 0.0;
    cost_per_ray_[c] = keep * cost_per_ray_[c] + (1.0 - keep) * cost;
    pass_on_[c] = keep * pass_on_[c] + (1.0 - keep) * on;
    measured_cost += cost;
    ++measured;
  }
  if (measured == 0) return;
  if (!has_history_) {
    for (std::size_t c = 0; c < cells; ++c) {
      if (!learns(c)) cost_per_ray_[c] = measured_cost / measured;
    }
  }
  has_history_ = true;
}

namespace {

// The predicted work of every cell over a sampled frame: sample (sx, sy) stands for the
// stride x stride block of pixels from (sx * stride, sy * stride).
struct SampledWork {
  std::uint32_t width = 0, height = 0, stride = 1, columns = 0, rows = 0;
  std::vector<std::vector<double>> per_ray;  // [cell][sy * columns + sx]: work per pixel

  std::uint32_t block_width(std::uint32_t sx) const {
    return std::min(stride, width - sx * stride);
  }
  // Cell c's work over one pixel row of sample row sy.
  double row_total(std::uint32_t c, std::uint32_t sy) const {
    double sum = 0.0;
    for (std::uint32_t sx = 0; sx < columns; ++sx) {
      sum += per_ray[c][sy * columns + sx] * block_width(sx);
    }
    return sum;
  }
};

// The pixel ids where the cell's cumulative work (in pixel-id order) reaches each of `targets`
// (increasing); the frame's pixel count for a target beyond the total.
std::vector<std::uint32_t> pixels_at(const SampledWork& s, std::uint32_t c,
                                     std::span<const double> targets) {
  std::vector<std::uint32_t> pixels;
  std::size_t next = 0;
  double before = 0.0;  // the work of the pixels before row y
  for (std::uint32_t y = 0; y < s.height && next < targets.size(); ++y) {
    const std::uint32_t sy = y / s.stride;
    const double row = s.row_total(c, sy);
    while (next < targets.size() && targets[next] <= before + row) {
      double at = before;
      std::uint32_t x = 0;
      for (std::uint32_t sx = 0; sx < s.columns; ++sx) {
        const double density = s.per_ray[c][sy * s.columns + sx];
        const double segment = density * s.block_width(sx);
        if (density > 0.0 && at + segment >= targets[next]) {
          x = sx * s.stride + static_cast<std::uint32_t>((targets[next] - at) / density);
          x = std::min(x, sx * s.stride + s.block_width(sx) - 1);
          break;
        }
        at += segment;
        x = std::min(s.width - 1, (sx + 1) * s.stride);
      }
      pixels.push_back(y * s.width + x);
      ++next;
    }
    before += row;
  }
  while (pixels.size() < targets.size()) pixels.push_back(s.width * s.height);
  return pixels;
}


// The work each leaf's rays make on a sample of the pixels: each ray's cells by the router's
// walk, each at its cost per ray, times the chance the ray is still going there.
SampledWork sample_work(const scene::RayRouter& router, Strategy strategy,
                        std::span<const float> last_depth, std::span<const double> cost_per_ray,
                        std::span<const double> pass_on) {
  const auto cells = static_cast<std::uint32_t>(cost_per_ray.size());
  SampledWork s;
  s.width = router.camera().width;
  s.height = router.camera().height;
  const double pixels = static_cast<double>(s.width) * s.height;
  s.stride = std::max<std::uint32_t>(
      1, static_cast<std::uint32_t>(std::ceil(std::sqrt(pixels / BalancePlanner::kSamples))));
  s.columns = (s.width + s.stride - 1) / s.stride;
  s.rows = (s.height + s.stride - 1) / s.stride;
  s.per_ray.assign(cells, std::vector<double>(std::size_t{s.columns} * s.rows, 0.0));
  const bool depth_known = last_depth.size() == router.pixel_count();
  for (std::uint32_t sy = 0; sy < s.rows; ++sy) {
    const std::uint32_t y = std::min(s.height - 1, sy * s.stride + s.stride / 2);
    for (std::uint32_t sx = 0; sx < s.columns; ++sx) {
      const std::uint32_t x = std::min(s.width - 1, sx * s.stride + s.stride / 2);
      const std::size_t sample = std::size_t{sy} * s.columns + sx;
      if (strategy == Strategy::kSortLast) {
        for (std::uint32_t c = 0; c < cells; ++c) {
          if (router.crosses_cell(x, y, c)) s.per_ray[c][sample] += cost_per_ray[c];
        }
        continue;
      }
      std::optional<std::uint32_t> cell = router.first_cell(x, y);
      const double went = depth_known ? last_depth[std::size_t{y} * s.width + x] : 0.0;
      double reach = 1.0;
      for (std::uint32_t step = 0; cell && step <= cells; ++step) {
        // Last frame's ray hit before this cell (the first casts it whatever the depth).
        if (depth_known && step > 0 && router.entry_distance(x, y, *cell) > went) break;
        s.per_ray[*cell][sample] += reach * cost_per_ray[*cell];
        if (!depth_known) reach *= pass_on[*cell];
        cell = router.next_cell(x, y, *cell);
      }
    }
  }
  return s;
}

// Each leaf's sampled work over the whole frame.
std::vector<double> loads_of(const SampledWork& s) {
  const auto cells = static_cast<std::uint32_t>(s.per_ray.size());
  std::vector<double> loads(cells, 0.0);
  for (std::uint32_t c = 0; c < cells; ++c) {
    for (std::uint32_t sy = 0; sy < s.rows; ++sy) {
      const std::uint32_t block_height = std::min(s.stride, s.height - sy * s.stride);
      loads[c] += s.row_total(c, sy) * block_height;
    }
  }
  return loads;
}

}  // namespace

std::vector<double> BalancePlanner::predicted_loads(const scene::RayRouter& router,
                                                    const Placement& placement, Strategy strategy,
                                                    std::span<const float> last_depth) const {
  if (placement.cell_count() != router.tree().cell_count() ||
      placement.cell_count() != cost_per_ray_.size()) {
    return {};
  }
  return loads_of(sample_work(router, strategy, last_depth, cost_per_ray_, pass_on_));
}

RaySplit BalancePlanner::plan(const scene::RayRouter& router, const Placement& placement,
                              Strategy strategy, std::span<const float> last_depth) {
  const std::uint32_t cells = placement.cell_count();
  const auto workers = static_cast<std::uint32_t>(overhead_.size());
  RaySplit split = RaySplit::primaries(placement);
  predicted_.clear();
  if (placement.replica_count() == 0 || cells != router.tree().cell_count() ||
      cells != cost_per_ray_.size() || placement.worker_count() > workers) {
    return split;
  }

  const SampledWork s = sample_work(router, strategy, last_depth, cost_per_ray_, pass_on_);
  const std::vector<double> loads = loads_of(s);
  // Without history the loads are ray counts, and a piece's cost is in another unit: none.
  const double piece_cost = has_history_ ? piece_cost_ : 0.0;
  if (fractions_holders_ != placement.holders) fractions_.clear();  // a new placement
  const std::vector<std::vector<double>> shares = balanced_shares(
      placement, loads, workers,
      has_overhead_ ? std::span<const double>(overhead_) : std::span<const double>(),
      piece_cost, fractions_);
  fractions_holders_ = placement.holders;
  fractions_.assign(cells, {});
  // A split by the counts alone is no start for one by cost: the next plans afresh.
  for (std::uint32_t c = 0; c < cells && has_history_; ++c) {
    if (loads[c] <= 0.0) continue;  // nothing to learn from: the next starts on the primary
    fractions_[c].resize(shares[c].size());
    for (std::size_t k = 0; k < shares[c].size(); ++k) fractions_[c][k] = shares[c][k] / loads[c];
  }
  if (has_history_) {  // a prediction in CPU ms, for the overheads
    predicted_.assign(workers, 0.0);
    for (std::uint32_t c = 0; c < cells; ++c) {
      for (std::size_t k = 0; k < shares[c].size(); ++k) {
        if (shares[c][k] <= 0.0) continue;
        predicted_[placement.holders[c][k]] += shares[c][k] + piece_cost;
      }
    }
  }

  split.cells.resize(cells);
  const auto frame_pixels = static_cast<std::uint32_t>(std::uint64_t{s.width} * s.height);
  for (std::uint32_t c = 0; c < cells; ++c) {
    const std::vector<std::uint32_t>& holders = placement.holders[c];
    if (holders.size() < 2 || loads[c] <= 0.0) continue;
    // Holder k's run ends where the cell's cumulative work reaches its own and its
    // predecessors' shares.
    std::vector<double> targets;
    std::vector<std::uint32_t> owners;
    double cumulative = 0.0;
    for (std::size_t k = 0; k < holders.size(); ++k) {
      cumulative += shares[c][k];
      targets.push_back(std::min(cumulative, loads[c]));
      owners.push_back(holders[k]);
    }
    const std::vector<std::uint32_t> ends = pixels_at(s, c, targets);
    CellSplit& cell = split.cells[c];
    std::uint32_t previous = 0;
    for (std::size_t k = 0; k < ends.size(); ++k) {
      const std::uint32_t end = k + 1 == ends.size() ? frame_pixels : std::max(ends[k], previous);
      if (end == previous) continue;  // an empty piece
      if (!cell.workers.empty() && cell.workers.back() == owners[k]) {
        cell.ends.back() = end;
      } else {
        cell.ends.push_back(end);
        cell.workers.push_back(owners[k]);
      }
      previous = end;
    }
    if (cell.workers.size() == 1 && cell.workers[0] == holders[0]) cell = {};  // all on its own
  }
  return split;
}

}  // namespace shardcast::worker
