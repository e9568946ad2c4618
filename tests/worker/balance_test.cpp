// The balance's planning (worker/balance.h) on the CPU: where replicas go within the room the
// budget leaves, how a split names each ray's holder, that the shares even the workers' loads
// as far as the placement allows, and that the planner's split gives every holder its share of
// a cell's rays. That the frames stay exact under any split is tests/worker/cell_frame_test's.

#include "worker/balance.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <limits>
#include <numeric>
#include <random>

#include "gpu/upload_plan.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/generators.h"
#include "worker/messages.h"

namespace shardcast::worker {
namespace {

// Replicas beside one cell a worker, cell w on worker w.
Placement chained(std::span<const std::uint64_t> bytes, std::span<const std::uint64_t> room) {
  return plan_replicas(Placement::primaries(static_cast<std::uint32_t>(bytes.size())), bytes, room);
}

TEST(Replicas, ChainedWhereOneCellFits) {
  const std::vector<std::uint64_t> bytes(4, 10);
  const Placement placement = chained(bytes, std::vector<std::uint64_t>(4, 15));
  // Cell c on its worker and on the next one.
  for (std::uint32_t c = 0; c < 4; ++c) {
    EXPECT_EQ(placement.holders[c], (std::vector<std::uint32_t>{c, (c + 1) % 4})) << c;
  }
  EXPECT_EQ(placement.replica_count(), 4u);
  EXPECT_EQ(placement.cells_of(2), (std::vector<std::uint32_t>{2, 1}));
  EXPECT_EQ(placement.replicas_of(2), (std::vector<std::uint32_t>{1}));
}

TEST(Replicas, NoneWhereNothingFitsEveryCellWithoutABudget) {
  const std::vector<std::uint64_t> bytes(5, 10);
  EXPECT_EQ(chained(bytes, std::vector<std::uint64_t>(5, 9)).replica_count(), 0u);
  const Placement full = chained(
      bytes, std::vector<std::uint64_t>(5, std::numeric_limits<std::uint64_t>::max()));
  EXPECT_EQ(full.replica_count(), 20u);
  for (std::uint32_t w = 0; w < 5; ++w) EXPECT_EQ(full.cells_of(w).size(), 5u);
}

// The replicas a worker takes never exceed its room, and one that does not fit is skipped for
// a smaller one further along the chain.
TEST(Replicas, NeverOverTheRoom) {
  const std::vector<std::uint64_t> bytes = {30, 5, 40, 8, 12, 25};
  const std::vector<std::uint64_t> room = {20, 50, 7, 33, 0, 64};
  const Placement placement = chained(bytes, room);
  for (std::uint32_t w = 0; w < bytes.size(); ++w) {
    std::uint64_t used = 0;
    const std::vector<std::uint32_t> cells = placement.cells_of(w);
    ASSERT_EQ(cells.front(), w);
    for (std::size_t k = 1; k < cells.size(); ++k) used += bytes[cells[k]];
    EXPECT_LE(used, room[w]) << "worker " << w;
  }
  // Worker 0's room of 20 does not take cell 5 (25) but does take cell 4 (12) and cell 3 (8).
  EXPECT_EQ(placement.cells_of(0), (std::vector<std::uint32_t>{0, 3, 4}));
  EXPECT_EQ(placement.cells_of(4), (std::vector<std::uint32_t>{4}));
}

// Leaves finer than workers: worker w the primary of its cell's K consecutive leaves, and a
// split without pieces gives each leaf's rays to its primary.
TEST(Replicas, LeavesNestedInCellsHaveTheirCellsWorkerAsPrimary) {
  const Placement leaves = Placement::primaries(8, 2);
  EXPECT_EQ(leaves.worker_count(), 4u);
  EXPECT_EQ(leaves.own_cells(2), (std::vector<std::uint32_t>{4, 5}));
  EXPECT_EQ(leaves.primary_of(7), 3u);
  EXPECT_TRUE(leaves.replicas_of(1).empty());
  const RaySplit split = RaySplit::primaries(leaves);
  EXPECT_EQ(split.worker_of(5, 123), 2u);
  EXPECT_TRUE(split.casts(2, 5));
  EXPECT_FALSE(split.casts(5, 5));
  // Any ownership map.
  const std::vector<std::uint32_t> owner = {2, 0, 0, 1, 2};
  const Placement any = Placement::owned(owner);
  EXPECT_EQ(any.worker_count(), 3u);
  EXPECT_EQ(any.cells_of(0), (std::vector<std::uint32_t>{1, 2}));
  EXPECT_EQ(any.owners(), owner);
}

// Replicas of single leaves: a worker takes one leaf of each other worker (the nearest first)
// before a second of any, the workers at different distances from one owner take different
// leaves of it, and none takes more than its room.
TEST(Replicas, SingleLeavesFromSeveralWorkers) {
  constexpr std::uint32_t kWorkers = 4, kLeaves = 4;
  const Placement primaries = Placement::primaries(kWorkers * kLeaves, kLeaves);
  const std::vector<std::uint64_t> bytes(kWorkers * kLeaves, 10);
  const Placement two = plan_replicas(primaries, bytes, std::vector<std::uint64_t>(kWorkers, 25));
  EXPECT_EQ(two.replica_count(), 2u * kWorkers);
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    const std::vector<std::uint32_t> replicas = two.replicas_of(w);
    ASSERT_EQ(replicas.size(), 2u) << w;
    std::vector<std::uint32_t> from;
    for (std::uint32_t c : replicas) from.push_back(two.primary_of(c));
    std::sort(from.begin(), from.end());
    std::vector<std::uint32_t> nearest = {(w + kWorkers - 1) % kWorkers,
                                          (w + kWorkers - 2) % kWorkers};
    std::sort(nearest.begin(), nearest.end());
    EXPECT_EQ(from, nearest) << "worker " << w;
  }
  // Worker 0's leaves are copied by workers 1 (distance 1) and 2 (distance 2): different ones.
  std::vector<std::uint32_t> copied;
  for (std::uint32_t c : primaries.own_cells(0)) {
    if (two.holders[c].size() > 1) copied.push_back(c);
  }
  EXPECT_EQ(copied.size(), 2u);
  // Uneven leaves and rooms: never over the room, every leaf's primary first.
  const std::vector<std::uint64_t> uneven = {5,  30, 12, 8, 40, 3,  9, 14,
                                             22, 6,  1,  17, 11, 2, 35, 7};
  const std::vector<std::uint64_t> room = {20, 0, 64, 33};
  const Placement packed = plan_replicas(primaries, uneven, room);
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    std::uint64_t used = 0;
    for (std::uint32_t c : packed.replicas_of(w)) used += uneven[c];
    EXPECT_LE(used, room[w]) << "worker " << w;
  }
  EXPECT_TRUE(packed.replicas_of(1).empty());
  for (std::uint32_t c = 0; c < packed.cell_count(); ++c) {
    EXPECT_EQ(packed.primary_of(c), c / kLeaves);
  }
  // At one leaf a cell, exactly the chain.
  const std::vector<std::uint64_t> four(4, 10);
  const std::vector<std::uint64_t> room15(4, 15);
  EXPECT_EQ(plan_replicas(Placement::primaries(4, 1), four, room15).holders,
            chained(four, room15).holders);
}

// Replicas by cost: the hot leaf is copied first, onto the worker with the least load, and the
// room left is chained; no worker over its room, and the busiest load no higher than the
// chain's over the same loads.
TEST(Replicas, ByLoadCopiesTheHotLeafFirst) {
  constexpr std::uint32_t kWorkers = 4, kLeaves = 4;
  const Placement primaries = Placement::primaries(kWorkers * kLeaves, kLeaves);
  const std::vector<std::uint64_t> bytes(kWorkers * kLeaves, 10);
  std::vector<double> loads(kWorkers * kLeaves, 1.0);
  loads[5] = 12.0;  // worker 1's second leaf
  const std::vector<std::uint64_t> room = {10, 10, 10, 25};
  const Placement by_load = plan_replicas_by_load(primaries, bytes, room, loads);
  const Placement chain = plan_replicas(primaries, bytes, room);
  EXPECT_GT(by_load.holders[5].size(), 1u) << "the hot leaf is copied";
  EXPECT_LT(balanced_max_load(by_load, loads, kWorkers), balanced_max_load(chain, loads, kWorkers));
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    std::uint64_t used = 0;
    for (std::uint32_t c : by_load.replicas_of(w)) used += bytes[c];
    EXPECT_LE(used, room[w]) << "worker " << w;
  }
  // Worker 3's room takes two copies: the hot leaf's and one more, chained.
  EXPECT_EQ(by_load.replicas_of(3).size(), 2u);
  for (std::uint32_t c = 0; c < by_load.cell_count(); ++c) {
    EXPECT_EQ(by_load.primary_of(c), c / kLeaves);
  }
  // Even loads leave nothing to gain: the chain alone.
  EXPECT_EQ(plan_replicas_by_load(primaries, bytes, room,
                                  std::vector<double>(kWorkers * kLeaves, 1.0))
                .holders,
            chain.holders);
}

// Each worker's bytes in `placement`, by worker.
std::vector<std::uint64_t> held_bytes(const Placement& placement,
                                      std::span<const std::uint64_t> bytes,
                                      std::uint32_t workers) {
  std::vector<std::uint64_t> held(workers, 0);
  for (std::uint32_t c = 0; c < placement.cell_count(); ++c) {
    for (std::uint32_t w : placement.holders[c]) held[w] += bytes[c];
  }
  return held;
}

TEST(Migration, HotLeavesOfOneWorkerSpreadWithinTheCapacity) {
  constexpr std::uint32_t kWorkers = 4, kLeaves = 8;
  const Placement primaries = Placement::primaries(kWorkers * kLeaves, kLeaves);
  std::vector<std::uint64_t> bytes(kWorkers * kLeaves, 10);
  bytes[3] = 12;  // leaves of different sizes
  bytes[12] = 8;
  std::vector<double> loads(kWorkers * kLeaves, 1.0);
  for (std::uint32_t c = 0; c < kLeaves; ++c) loads[c] = 10.0 + 0.1 * c;  // worker 0's, all hot
  // 1.15 cells a worker: a leaf of room beside the own ones, where three replicas cannot take
  // eight hot leaves' load.
  const std::vector<std::uint64_t> capacity(kWorkers, 92);
  std::vector<std::uint64_t> room(kWorkers);
  const std::vector<std::uint64_t> own_before = held_bytes(primaries, bytes, kWorkers);
  for (std::uint32_t w = 0; w < kWorkers; ++w) room[w] = capacity[w] - own_before[w];
  const Placement current = plan_replicas_by_load(primaries, bytes, room, loads);
  const Placement replicas_only = current;

  const std::vector<std::uint32_t> owners = plan_owners_by_load(current, bytes, capacity, loads);
  ASSERT_EQ(owners.size(), primaries.cell_count());
  EXPECT_NE(owners, primaries.owners()) << "hot leaves migrate";
  const Placement own_after = Placement::owned(owners);
  const std::vector<std::uint64_t> own_bytes = held_bytes(own_after, bytes, kWorkers);
  std::vector<std::uint64_t> room_after(kWorkers);
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    EXPECT_LE(own_bytes[w], capacity[w]) << "worker " << w;
    room_after[w] = capacity[w] - own_bytes[w];
  }
  const Placement migrated = plan_replicas_by_load(own_after, bytes, room_after, loads);
  EXPECT_LT(balanced_max_load(migrated, loads, kWorkers),
            0.6 * balanced_max_load(replicas_only, loads, kWorkers))
      << "migration evens out what two leaves of replica room cannot";
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    EXPECT_LE(held_bytes(migrated, bytes, kWorkers)[w], capacity[w]) << "worker " << w;
  }

  // The steps there: every leaf held at each, by its old primary until its new one holds it,
  // and no worker over its capacity.
  const std::vector<Placement> steps = migration_steps(current, migrated, bytes, capacity);
  ASSERT_FALSE(steps.empty());
  ASSERT_LE(steps.size(), kMostMigrationSteps);
  EXPECT_EQ(steps.back().holders, migrated.holders);
  for (std::size_t k = 0; k < steps.size(); ++k) {
    const Placement& step = steps[k];
    const Placement& before = k == 0 ? current : steps[k - 1];
    const std::vector<std::uint64_t> held = held_bytes(step, bytes, kWorkers);
    for (std::uint32_t w = 0; w < kWorkers; ++w) {
      EXPECT_LE(held[w], capacity[w]) << "step " << k << ", worker " << w;
    }
    for (std::uint32_t c = 0; c < step.cell_count(); ++c) {
      ASSERT_FALSE(step.holders[c].empty()) << "step " << k << ", leaf " << c;
      EXPECT_TRUE(step.holds(current.primary_of(c), c) || step.holds(migrated.primary_of(c), c))
          << "step " << k << ", leaf " << c;
      // A copy that goes was held after the step by a holder that keeps it.
      for (std::uint32_t w : before.holders[c]) {
        if (step.holds(w, c)) continue;
        EXPECT_TRUE(std::any_of(step.holders[c].begin(), step.holders[c].end(),
                                [&](std::uint32_t x) { return before.holds(x, c); }))
            << "step " << k << ", leaf " << c;
      }
    }
  }
}

TEST(Migration, NoLeafMovesWhereTheLoadIsEvenOrNoWorkerHasRoom) {
  constexpr std::uint32_t kWorkers = 4, kLeaves = 4;
  const Placement primaries = Placement::primaries(kWorkers * kLeaves, kLeaves);
  const std::vector<std::uint64_t> bytes(kWorkers * kLeaves, 10);
  std::vector<double> loads(kWorkers * kLeaves, 1.0);
  const std::vector<std::uint64_t> roomy(kWorkers, 60);
  EXPECT_EQ(plan_owners_by_load(primaries, bytes, roomy, loads), primaries.owners());
  // Hot, but every worker's capacity is its own leaves: no leaf can be loaded beside them, so
  // no swap has a way there.
  for (std::uint32_t c = 0; c < kLeaves; ++c) loads[c] = 20.0;
  const std::vector<std::uint64_t> full(kWorkers, 40);
  EXPECT_EQ(plan_owners_by_load(primaries, bytes, full, loads), primaries.owners());
  // One leaf of room each: hot leaves go, and the way there keeps every worker in its
  // capacity.
  const std::vector<std::uint64_t> one(kWorkers, 50);
  const std::vector<std::uint32_t> owners = plan_owners_by_load(primaries, bytes, one, loads);
  std::uint32_t moved = 0;
  for (std::uint32_t c = 0; c < kLeaves; ++c) moved += owners[c] != 0;
  EXPECT_GE(moved, 2u);
  const std::vector<std::uint64_t> own = held_bytes(Placement::owned(owners), bytes, kWorkers);
  for (std::uint32_t w = 0; w < kWorkers; ++w) EXPECT_LE(own[w], one[w]);
  EXPECT_FALSE(migration_steps(primaries, Placement::owned(owners), bytes, one).empty());
}

TEST(Migration, AnyPlannedMigrationHasAWayThereWithItsReplicas) {
  std::mt19937 engine(32);
  const auto random = [&engine] { return static_cast<std::uint32_t>(engine()); };
  int migrated = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const std::uint32_t workers = 2 + random() % 7, leaves = 1u << (random() % 4);
    const std::uint32_t cells = workers * leaves;
    const Placement primaries = Placement::primaries(cells, leaves);
    std::vector<std::uint64_t> bytes(cells);
    std::vector<double> loads(cells);
    for (std::uint32_t c = 0; c < cells; ++c) {
      bytes[c] = 5 + random() % 10;
      const double hot = random() % 4 == 0 ? 20.0 : 1.0;
      loads[c] = hot * (1.0 + static_cast<double>(random() % 100) / 100.0);
    }
    const std::vector<std::uint64_t> own = held_bytes(primaries, bytes, workers);
    std::vector<std::uint64_t> capacity(workers), room(workers);
    for (std::uint32_t w = 0; w < workers; ++w) {
      capacity[w] = *std::max_element(own.begin(), own.end()) + random() % 30;
      room[w] = capacity[w] - own[w];
    }
    const Placement current = plan_replicas_by_load(primaries, bytes, room, loads);
    const std::vector<std::uint32_t> owners = plan_owners_by_load(current, bytes, capacity, loads);
    if (owners == current.owners()) continue;
    ++migrated;
    const std::vector<std::uint64_t> after = held_bytes(Placement::owned(owners), bytes, workers);
    for (std::uint32_t w = 0; w < workers; ++w) {
      ASSERT_LE(after[w], capacity[w]) << "trial " << trial;
      room[w] = capacity[w] - after[w];
    }
    const Placement planned = plan_replicas_by_load(Placement::owned(owners), bytes, room, loads);
    const std::vector<Placement> steps = migration_steps(current, planned, bytes, capacity);
    ASSERT_FALSE(steps.empty()) << "trial " << trial;
    for (const Placement& step : steps) {
      const std::vector<std::uint64_t> held = held_bytes(step, bytes, workers);
      for (std::uint32_t w = 0; w < workers; ++w) ASSERT_LE(held[w], capacity[w]);
      for (const auto& h : step.holders) ASSERT_FALSE(h.empty());
    }
  }
  EXPECT_GT(migrated, 20);
}

TEST(Migration, TwoFullWorkersCannotSwap) {
  Placement current = Placement::primaries(2, 1);
  const std::vector<std::uint64_t> bytes = {10, 10};
  const std::vector<std::uint64_t> capacity = {10, 10};
  const Placement swapped = Placement::owned(std::vector<std::uint32_t>{1, 0});
  EXPECT_EQ(next_migration_step(current, swapped, bytes, capacity).holders, current.holders);
  EXPECT_TRUE(migration_steps(current, swapped, bytes, capacity).empty());
  // With room for one more on either, it takes three steps: in, out and in, out.
  const std::vector<std::uint64_t> roomy = {20, 10};
  const std::vector<Placement> steps = migration_steps(current, swapped, bytes, roomy);
  ASSERT_EQ(steps.size(), 3u);
  EXPECT_EQ(steps.back().holders, swapped.holders);
}

TEST(Migration, ALeafHeldAsAReplicaMovesBeforeOneThatMustBeRead) {
  constexpr std::uint32_t kWorkers = 2, kLeaves = 4;
  Placement current = Placement::primaries(kWorkers * kLeaves, kLeaves);
  const std::vector<std::uint64_t> bytes(kWorkers * kLeaves, 10);
  std::vector<double> loads(kWorkers * kLeaves, 1.0);
  loads[1] = loads[2] = 8.0;  // worker 0's, equally hot
  current.holders[2].push_back(1);  // worker 1 holds a replica of leaf 2
  const std::vector<std::uint64_t> capacity(kWorkers, 60);
  const std::vector<std::uint32_t> owners = plan_owners_by_load(current, bytes, capacity, loads);
  EXPECT_EQ(owners[2], 1u) << "the copy already held migrates";
  EXPECT_EQ(owners[1], 0u);
}

TEST(RaySplit, PiecesNameTheirWorkersAndNoPiecesThePrimary) {
  RaySplit split;
  EXPECT_EQ(split.worker_of(3, 17), 3u);
  EXPECT_TRUE(split.casts(3, 3));
  EXPECT_FALSE(split.casts(2, 3));
  split.cells.resize(2);
  split.cells[0] = {{10, 20, 100}, {1, 0, 1}};
  EXPECT_EQ(split.worker_of(0, 0), 1u);
  EXPECT_EQ(split.worker_of(0, 9), 1u);
  EXPECT_EQ(split.worker_of(0, 10), 0u);
  EXPECT_EQ(split.worker_of(0, 19), 0u);
  EXPECT_EQ(split.worker_of(0, 20), 1u);
  EXPECT_EQ(split.worker_of(0, 99), 1u);
  EXPECT_EQ(split.worker_of(1, 50), 1u);  // no pieces: its primary
  EXPECT_TRUE(split.casts(1, 0));
  EXPECT_TRUE(split.casts(0, 0));
  EXPECT_FALSE(split.casts(0, 1));
}

// Every cell on every one of `workers` workers.
Placement full_replication(std::uint32_t workers) {
  return chained(std::vector<std::uint64_t>(workers, 1),
                       std::vector<std::uint64_t>(workers, 100));
}

double max_load(const Placement& placement, const std::vector<std::vector<double>>& shares,
                std::uint32_t workers) {
  std::vector<double> load(workers, 0.0);
  for (std::uint32_t c = 0; c < placement.cell_count(); ++c) {
    for (std::size_t k = 0; k < shares[c].size(); ++k) load[placement.holders[c][k]] += shares[c][k];
  }
  return *std::max_element(load.begin(), load.end());
}

TEST(Shares, EvenWhereEveryWorkerHoldsEveryCell) {
  const Placement full = full_replication(4);
  const std::vector<double> loads = {10.0, 1.0, 0.5, 2.5};
  const auto shares = balanced_shares(full, loads, 4);
  EXPECT_NEAR(max_load(full, shares, 4), 14.0 / 4, 1e-6);
  for (std::uint32_t c = 0; c < 4; ++c) {
    EXPECT_NEAR(std::accumulate(shares[c].begin(), shares[c].end(), 0.0), loads[c], 1e-9);
  }
}

// Work moves only where it evens the loads, so even cells stay whole on their own workers
// (every holder of a cell casts it with casts of its own).
TEST(Shares, EvenCellsStayOnTheirOwnWorkers) {
  const Placement full = full_replication(4);
  const auto shares = balanced_shares(full, std::vector<double>{3.0, 3.0, 3.0, 3.0}, 4);
  for (std::uint32_t c = 0; c < 4; ++c) {
    EXPECT_DOUBLE_EQ(shares[c][0], 3.0) << c;
    for (std::size_t k = 1; k < shares[c].size(); ++k) EXPECT_DOUBLE_EQ(shares[c][k], 0.0);
  }
  // A worker's own load beside its cells (what the planner learns it takes) moves work away:
  // worker 0 (4 of its own) gives its cell to the others, to within the sliver a new piece
  // must be worth (3 % of the mean).
  const auto based = balanced_shares(full, std::vector<double>{3.0, 3.0, 3.0, 3.0}, 4,
                                     std::vector<double>{4.0, 0.0, 0.0, 0.0});
  EXPECT_NEAR(max_load(full, based, 4), 16.0 / 4, 0.03 * 4 + 1e-9);
  EXPECT_LT(based[0][0], 1.0);
}

// A hot cell held by two workers of a chain: the best is half of it on each, and the others
// take the cold cells.
TEST(Shares, AsEvenAsAChainAllows) {
  const Placement chain = chained(std::vector<std::uint64_t>(4, 10),
                                        std::vector<std::uint64_t>(4, 10));
  const std::vector<double> loads = {10.0, 1.0, 1.0, 1.0};
  EXPECT_NEAR(max_load(chain, balanced_shares(chain, loads, 4), 4), 5.0, 0.05);
  // Without replicas the hot cell's worker has all of it.
  const Placement alone = Placement::primaries(4);
  EXPECT_DOUBLE_EQ(max_load(alone, balanced_shares(alone, loads, 4), 4), 10.0);
}

// A start that is already even is kept: the moves begin where the last frame's shares were,
// not from every cell on its own worker (which would split these loads another way).
TEST(Shares, StartWhereTheLastFrameWas) {
  // Every cell on three of the four workers.
  Placement three;
  three.holders = {{0, 1, 2}, {1, 0, 3}, {2, 0, 3}, {3, 1, 2}};
  const std::vector<double> loads = {6.0, 2.0, 2.0, 6.0};
  // The last frame gave a third of cell 0 to worker 2 and of cell 3 to worker 1.
  const std::vector<std::vector<double>> start = {
      {2.0 / 3, 0.0, 1.0 / 3}, {1.0, 0.0, 0.0}, {1.0, 0.0, 0.0}, {2.0 / 3, 1.0 / 3, 0.0}};
  const auto kept = balanced_shares(three, loads, 4, {}, 0.0, start);
  EXPECT_NEAR(max_load(three, kept, 4), 4.0, 1e-9);
  EXPECT_DOUBLE_EQ(kept[0][1], 0.0);
  EXPECT_NEAR(kept[0][2], 2.0, 1e-9);
  EXPECT_NEAR(kept[3][1], 2.0, 1e-9);
  // From scratch the same loads are evened another way: worker 1, the first holder after cell
  // 0's own, takes part of it.
  const auto fresh = balanced_shares(three, loads, 4);
  EXPECT_NEAR(max_load(three, fresh, 4), 4.0, 0.01);  // to within the moves' grain
  EXPECT_GT(fresh[0][1], 0.0);
  // A start share that has become a sliver (under 3 % of the mean) goes to the cell's largest.
  const std::vector<std::vector<double>> sliver = {
      {0.98, 0.02, 0.0}, {1.0, 0.0, 0.0}, {1.0, 0.0, 0.0}, {1.0, 0.0, 0.0}};
  const auto merged =
      balanced_shares(three, std::vector<double>{4.0, 4.0, 4.0, 4.0}, 4, {}, 0.0, sliver);
  EXPECT_DOUBLE_EQ(merged[0][0], 4.0);
  EXPECT_DOUBLE_EQ(merged[0][1], 0.0);
}

struct Scene {
  scene::Mesh mesh = scene::make_lattice(6);
  scene::BspTree tree;
  glm::dvec3 origin{0.0};
};

Scene lattice(std::uint32_t cells) {
  Scene s;
  absl::StatusOr<scene::BspTree> tree =
      scene::build_bsp(scene::representative_points(s.mesh), s.mesh.bounds(), cells);
  EXPECT_TRUE(tree.ok()) << tree.status();
  if (tree.ok()) s.tree = *std::move(tree);
  s.origin = gpu::rebasing_origin(s.tree.root_box);
  return s;
}

// The router of orbit view `view` of the scene at size x size pixels.
absl::StatusOr<scene::RayRouter> orbit_router(const Scene& s, int view, std::uint32_t size) {
  return scene::RayRouter::create(s.tree, s.origin,
                                  scene::orbit_camera(s.tree.root_box, view, size, size));
}

// Each worker's first-round rays over every cell, by the split.
std::vector<double> first_round_rays(const scene::RayRouter& router, const RaySplit& split,
                                     std::uint32_t workers) {
  std::vector<double> rays(workers, 0.0);
  const std::vector<std::uint16_t> first = router.first_cells();
  for (std::uint32_t i = 0; i < first.size(); ++i) {
    if (first[i] != scene::kNoCell) rays[split.worker_of(first[i], i)] += 1.0;
  }
  return rays;
}

// Without history the planner splits by ray counts: with every cell everywhere, the workers'
// first-round rays are within a few percent of each other, where without replicas they follow
// the cells' screen areas.
TEST(Planner, ByTheCountsAloneTheWorkersGetEvenShares) {
  const Scene s = lattice(4);
  absl::StatusOr<scene::RayRouter> router = orbit_router(s, 5, 256);
  ASSERT_TRUE(router.ok()) << router.status();
  BalancePlanner planner(4, 4);
  // Sort-last predicts the crossing rays exactly; a holder's share of them is checked here on
  // the first cells' rays, which ray passing's prediction counts first.
  const Placement full = full_replication(4);
  const RaySplit split = planner.plan(*router, full, Strategy::kRayPassing);
  ASSERT_EQ(split.cells.size(), 4u);
  std::size_t split_cells = 0;
  for (const CellSplit& cell : split.cells) {
    if (cell.ends.empty()) continue;  // on its own worker
    ++split_cells;
    EXPECT_TRUE(std::is_sorted(cell.ends.begin(), cell.ends.end()));
    EXPECT_EQ(cell.ends.back(), 256u * 256u);
  }
  EXPECT_GT(split_cells, 0u) << "this view's cells are uneven: some must be split";
  const std::vector<double> rays = first_round_rays(*router, split, 4);
  const double mean = std::accumulate(rays.begin(), rays.end(), 0.0) / 4;
  // The prediction also counts the rays passed on (every cell a ray crosses); the first-round
  // rays alone are even to within the sample's grain.
  EXPECT_LT(*std::max_element(rays.begin(), rays.end()) / mean, 1.5);
  // Without replicas the split is empty: every cell's own worker.
  EXPECT_TRUE(planner.plan(*router, Placement::primaries(4), Strategy::kRayPassing).cells.empty());
}

// Sort-last's prediction is exact in count (every ray crossing a cell is cast there), so the
// split evens the crossing rays per worker closely.
TEST(Planner, SortLastSharesTheCrossingRaysEvenly) {
  const Scene s = lattice(4);
  absl::StatusOr<scene::RayRouter> router = orbit_router(s, 11, 256);
  ASSERT_TRUE(router.ok()) << router.status();
  const Placement full = full_replication(4);
  const RaySplit split = BalancePlanner(4, 4).plan(*router, full, Strategy::kSortLast);
  std::vector<double> rays(4, 0.0), alone(4, 0.0);
  for (std::uint32_t y = 0; y < 256; ++y) {
    for (std::uint32_t x = 0; x < 256; ++x) {
      for (std::uint32_t c = 0; c < 4; ++c) {
        if (!router->crosses_cell(x, y, c)) continue;
        rays[split.worker_of(c, y * 256 + x)] += 1.0;
        alone[c] += 1.0;
      }
    }
  }
  const auto imbalance = [](const std::vector<double>& v) {
    return *std::max_element(v.begin(), v.end()) /
           (std::accumulate(v.begin(), v.end(), 0.0) / static_cast<double>(v.size()));
  };
  EXPECT_LT(imbalance(rays), 1.03);
  EXPECT_GT(imbalance(alone), imbalance(rays));
}

// The model learns a cell's cost per ray and pass-on fraction, damped; a cell no ray reached
// on the first frame takes the measured cells' mean, so the costs share a unit.
TEST(Planner, LearnsCostsDamped) {
  BalancePlanner planner(3, 3);
  EXPECT_FALSE(planner.has_history());
  planner.record(std::vector<CellWork>{{0, 100, 50, 10.0}, {1, 200, 0, 10.0}}, {});
  EXPECT_TRUE(planner.has_history());
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(0), 0.1);
  EXPECT_DOUBLE_EQ(planner.pass_on(0), 0.5);
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(1), 0.05);
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(2), 0.075);
  // Two holders' work for cell 0 adds up; the new figure is averaged with the old.
  planner.record(std::vector<CellWork>{{0, 100, 0, 15.0}, {0, 100, 0, 15.0}}, {});
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(0), (1.0 - BalancePlanner::kDamping) * 0.1 +
                                                BalancePlanner::kDamping * 0.15);
  EXPECT_DOUBLE_EQ(planner.pass_on(0), (1.0 - BalancePlanner::kDamping) * 0.5);
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(1), 0.05);  // not reached: kept
  planner.forget();
  EXPECT_FALSE(planner.has_history());
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(0), 1.0);
}

// A cell that few of a frame's rays reached keeps its cost: over 2 rays its casts' fixed cost
// would read as 2.5 ms a ray, against 0.001 for the others.
TEST(Planner, AFewRaysTeachNoCost) {
  BalancePlanner planner(3, 3);
  planner.record(std::vector<CellWork>{{0, 10000, 0, 10.0}, {1, 10000, 0, 10.0},
                                       {2, 5000, 0, 5.0}},
                 {});
  planner.record(std::vector<CellWork>{{0, 10000, 0, 10.0}, {1, 10000, 0, 10.0},
                                       {2, 2, 0, 5.0}},
                 {});
  EXPECT_DOUBLE_EQ(planner.cost_per_ray(2), 0.001);
  // On the first frame it takes the mean of the cells measured.
  BalancePlanner first(3, 3);
  first.record(std::vector<CellWork>{{0, 10000, 0, 10.0}, {1, 10000, 0, 30.0}, {2, 2, 0, 5.0}},
               {});
  EXPECT_DOUBLE_EQ(first.cost_per_ray(2), 0.002);
}

// A piece's fixed cost is the intercept of CPU time against rays over the holders of a cell:
// here 2 ms, with 0.01 ms a ray, from two holders of cell 0; cell 1's one holder says nothing.
// The cost per ray is then what is left beside it.
TEST(Planner, FitsTheFixedCostOfAPiece) {
  BalancePlanner planner(2, 2);
  planner.record(std::vector<CellWork>{{0, 1000, 0, 12.0}, {0, 200, 0, 4.0}, {1, 500, 0, 9.0}},
                 {});
  EXPECT_NEAR(planner.piece_cost(), 2.0, 1e-9);
  EXPECT_NEAR(planner.cost_per_ray(0), (10.0 + 2.0) / 1200.0, 1e-12);
  EXPECT_NEAR(planner.cost_per_ray(1), 7.0 / 500.0, 1e-12);
}

// With a piece's cost in the loads, a cell is split only where evening the loads pays for it.
TEST(Shares, ASplitMustPayForItsPiece) {
  const Placement full = full_replication(4);
  const std::vector<double> loads = {5.0, 4.0, 4.0, 4.0};
  const auto pieces = [](const std::vector<std::vector<double>>& shares) {
    std::size_t n = 0;
    for (const auto& cell : shares) n += std::count_if(cell.begin(), cell.end(), [](double x) { return x > 0.0; });
    return n;
  };
  EXPECT_GT(pieces(balanced_shares(full, loads, 4)), 4u);  // free pieces: cell 0 is split
  // A piece costing 1 would leave worker 0 at 5 - x and the receiver at 4 + x + 1: no gain.
  EXPECT_EQ(pieces(balanced_shares(full, loads, 4, {}, 1.0)), 4u);
}

// Frame after frame of the same view with measurements that differ by a little (what a
// time-shared machine gives), the split stays where it was: few rays change holder. Planned
// from scratch, every cell on every worker leaves many equally even splits to flip between.
TEST(Planner, TheSplitStaysPutUnderSmallChanges) {
  const Scene s = lattice(4);
  absl::StatusOr<scene::RayRouter> router = orbit_router(s, 5, 256);
  ASSERT_TRUE(router.ok()) << router.status();
  const Placement full = full_replication(4);
  BalancePlanner planner(4, 4);
  std::vector<std::uint32_t> last;
  double moved_most = 0.0;
  for (int frame = 0; frame < 8; ++frame) {
    const RaySplit split = planner.plan(*router, full, Strategy::kRayPassing);
    // Which worker casts each pixel's first-round ray, and what each worker was given.
    std::vector<std::uint32_t> holder;
    std::vector<CellWork> work;
    std::vector<double> cpu(4, 0.0);
    const std::vector<std::uint16_t> first = router->first_cells();
    std::vector<std::vector<std::uint64_t>> rays(4, std::vector<std::uint64_t>(4, 0));
    for (std::uint32_t i = 0; i < first.size(); ++i) {
      if (first[i] == scene::kNoCell) continue;
      const std::uint32_t w = split.worker_of(first[i], i);
      holder.push_back(w);
      ++rays[w][first[i]];
    }
    // Every cell costs 0.01 ms a ray; each worker's frame is 2 % off, alternating.
    for (std::uint32_t w = 0; w < 4; ++w) {
      for (std::uint32_t c = 0; c < 4; ++c) {
        if (rays[w][c] == 0) continue;
        const double ms = 0.01 * static_cast<double>(rays[w][c]);
        work.push_back({c, rays[w][c], 0, ms});
        cpu[w] += ms;
      }
      cpu[w] *= 1.0 + 0.02 * (((w + frame) % 2) == 0 ? 1.0 : -1.0);
    }
    planner.record(work, cpu);
    if (frame >= 2) {  // after the history has settled
      std::size_t changed = 0;
      for (std::size_t i = 0; i < holder.size(); ++i) changed += holder[i] != last[i];
      moved_most = std::max(moved_most,
                            static_cast<double>(changed) / static_cast<double>(holder.size()));
    }
    last = holder;
  }
  EXPECT_LT(moved_most, 0.05) << "the share of rays that changed holder between frames";
}

// With the last frame's depth the walk stops where the same pixel's ray hit: at depth 0 every
// ray counts in its first cell alone (as if no cell passed anything on), at +inf in every cell
// it crosses (as if every cell passed all on), whatever the learnt pass-on fractions say.
TEST(Planner, TheLastDepthSaysHowFarEachRayGoes) {
  const Scene s = lattice(4);
  absl::StatusOr<scene::RayRouter> router = orbit_router(s, 3, 128);
  ASSERT_TRUE(router.ok()) << router.status();
  const Placement full = full_replication(4);
  // Each cell 1000 rays at 0.01 ms; `passed` of them passed on.
  const auto learnt = [](std::uint64_t passed) {
    BalancePlanner planner(4, 4);
    std::vector<CellWork> work;
    for (std::uint32_t c = 0; c < 4; ++c) work.push_back({c, 1000, passed, 10.0 + c});
    planner.record(work, {});
    return planner;
  };
  const auto same = [](const RaySplit& a, const RaySplit& b) {
    if (a.cells.size() != b.cells.size()) return false;
    for (std::size_t c = 0; c < a.cells.size(); ++c) {
      if (a.cells[c].ends != b.cells[c].ends || a.cells[c].workers != b.cells[c].workers) {
        return false;
      }
    }
    return true;
  };
  const std::vector<float> hit_at_once(128 * 128, 0.0f);
  const std::vector<float> missed(128 * 128, std::numeric_limits<float>::infinity());
  BalancePlanner passes_all = learnt(1000), passes_none = learnt(0);
  const RaySplit first_cells_only = passes_none.plan(*router, full, Strategy::kRayPassing);
  const RaySplit every_cell = passes_all.plan(*router, full, Strategy::kRayPassing);
  ASSERT_FALSE(same(first_cells_only, every_cell)) << "the view must pass rays between cells";
  BalancePlanner a = learnt(1000), b = learnt(0);
  EXPECT_TRUE(same(a.plan(*router, full, Strategy::kRayPassing, hit_at_once), first_cells_only));
  EXPECT_TRUE(same(b.plan(*router, full, Strategy::kRayPassing, missed), every_cell));
  // A depth of another frame size is not this frame's: ignored.
  BalancePlanner c = learnt(1000);
  EXPECT_TRUE(same(c.plan(*router, full, Strategy::kRayPassing,
                          std::vector<float>(64 * 64, 0.0f)),
                   every_cell));
}

// A dear cell gets a larger share of the workers' pieces: with cell 0 costing ten times the
// others per ray, the workers' predicted loads stay even while their ray counts do not.
TEST(Planner, ADearCellIsSpreadByCostNotCount) {
  const Scene s = lattice(2);
  absl::StatusOr<scene::RayRouter> router = orbit_router(s, 5, 128);
  ASSERT_TRUE(router.ok()) << router.status();
  // Worker 1 holds both cells, worker 0 only its own: worker 0 should get most of cell 0
  // (dear) and worker 1 all of cell 1 and a little of cell 0.
  Placement placement = Placement::primaries(2);
  placement.holders[0] = {0, 1};
  BalancePlanner planner(2, 2);
  planner.record(std::vector<CellWork>{{0, 1000, 0, 100.0}, {1, 1000, 0, 10.0}}, {});
  const RaySplit split = planner.plan(*router, placement, Strategy::kSortLast);
  ASSERT_EQ(split.cells.size(), 2u);
  EXPECT_TRUE(split.cells[1].ends.empty());  // one holder: its primary
  std::vector<double> cost(2, 0.0);
  for (std::uint32_t y = 0; y < 128; ++y) {
    for (std::uint32_t x = 0; x < 128; ++x) {
      for (std::uint32_t c = 0; c < 2; ++c) {
        if (router->crosses_cell(x, y, c)) {
          cost[split.worker_of(c, y * 128 + x)] += planner.cost_per_ray(c);
        }
      }
    }
  }
  EXPECT_LT(std::max(cost[0], cost[1]) / ((cost[0] + cost[1]) / 2), 1.05);
}

}  // namespace
}  // namespace shardcast::worker
