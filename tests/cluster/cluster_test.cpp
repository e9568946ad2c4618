// The cluster end to end: real mpiexec on localhost, one master and N workers on llvmpipe.
// Exactness over MPI: for every worker count, strategy, traversal and schedule, each frame's
// primid and Z digests equal shardcast-render's for the same camera (one worker, the whole
// scene); the hard cases' product of settings is checked in process (tests/worker), their
// transport here. Then the refusals and failures: no workers, a bad scene, the memory budget, a
// worker that fails a frame, a worker that dies; none may hang (every run has a timeout).

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "scene/camera.h"
#include "scene/generators.h"
#include "scene/ply.h"
#include "tests/cluster/single_worker.h"
#include "tests/support/mpiexec.h"
#include "tests/support/process.h"

namespace {

using shardcast::testing::Process;
using shardcast::testing::ProcessRun;
using shardcast::testing::scratch;
using shardcast::testing::single_worker;
using shardcast::testing::words;
using namespace std::chrono_literals;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

// mpiexec's command line for a master with `arguments` and `workers` workers.
std::vector<std::string> cluster_command(int workers, const std::string& arguments) {
  return shardcast::testing::mpiexec_line(words(arguments), workers);
}

ProcessRun cluster(int workers, const std::string& arguments, std::chrono::seconds timeout = 600s,
                   std::vector<std::string> env = {}) {
  return shardcast::testing::run(cluster_command(workers, arguments), timeout, std::move(env));
}

// The frames of a batch --json run (its first line says who holds which cells).
std::vector<nlohmann::json> frames(const ProcessRun& r) {
  std::vector<nlohmann::json> out;
  for (nlohmann::json& line : r.lines()) {
    if (line.contains("view")) out.push_back(std::move(line));
  }
  return out;
}
nlohmann::json placement(const ProcessRun& r) {
  for (nlohmann::json& line : r.lines()) {
    if (line.contains("placement")) return line;
  }
  ADD_FAILURE() << "no placement line in " << r.out;
  return {};
}

// A frame's counted work (--json's round_work, a round each) adds up with its other figures:
// each rank casts every ray that came into it once and finds its hits among them, passes on
// what its routing passed (to other workers, or on within the round to a cell it casts the ray
// in), and what the ranks send at a round's end the ranks receive; a rank
// routes the first cells of every pixel (ray passing) or of every pixel of each cell it casts
// (sort-last). Every rank takes part in every round.
void expect_round_work_adds_up(const nlohmann::json& line, const std::string& frame) {
  const std::uint64_t pixels =
      line["width"].get<std::uint64_t>() * line["height"].get<std::uint64_t>();
  const bool passing = line["strategy"] == "passing";
  const std::size_t rounds = line["ranks"][0]["round_work"].size();
  ASSERT_GE(rounds, 1u) << frame;
  std::vector<std::uint64_t> sent(rounds, 0), received(rounds, 0);
  for (const nlohmann::json& rank : line["ranks"]) {
    const nlohmann::json& work = rank["round_work"];
    ASSERT_EQ(work.size(), rounds) << frame << ": every rank takes part in every round";
    std::uint64_t cast = 0, hits = 0, passed = 0;
    for (std::size_t r = 0; r < rounds; ++r) {
      const nlohmann::json& w = work[r];
      cast += w["rays_cast"].get<std::uint64_t>();
      hits += w["hits"].get<std::uint64_t>();
      passed += w["rays_sent"].get<std::uint64_t>() + w["rays_continued"].get<std::uint64_t>();
      sent[r] += w["rays_sent"].get<std::uint64_t>();
      received[r] += w["rays_received"].get<std::uint64_t>();
      EXPECT_LE(w["hits"].get<std::uint64_t>(), w["rays_cast"].get<std::uint64_t>()) << frame;
      EXPECT_LE(w["rows_cast"].get<std::uint64_t>(),
                w["band_casts"].get<std::uint64_t>() * line["height"].get<std::uint64_t>())
          << frame;
      if (r > 0) {
        EXPECT_EQ(w["pixels_routed"], 0) << frame;
      }
    }
    // The CPU in the exchanges is part of the rank's, and none where there is no exchange.
    const double wait_cpu = rank["wait_cpu_ms"].get<double>();
    EXPECT_GE(wait_cpu, 0.0) << frame;
    EXPECT_LE(wait_cpu, rank["cpu_ms"].get<double>() + 1e-9) << frame;
    EXPECT_NEAR(wait_cpu + rank["work_cpu_ms"].get<double>(), rank["cpu_ms"].get<double>(), 1e-9)
        << frame;
    if (!passing) {
      EXPECT_EQ(wait_cpu, 0.0) << frame;
    }
    EXPECT_EQ(cast, rank["rays_in"].get<std::uint64_t>()) << frame << " rank " << rank["rank"];
    EXPECT_EQ(hits, rank["rays_hit"].get<std::uint64_t>()) << frame << " rank " << rank["rank"];
    EXPECT_EQ(passed, rank["rays_passed"].get<std::uint64_t>()) << frame;
    const std::uint64_t routed = work[0]["pixels_routed"].get<std::uint64_t>();
    if (passing) {
      EXPECT_EQ(routed, pixels) << frame << " rank " << rank["rank"];
    } else {
      EXPECT_EQ(routed % pixels, 0u) << frame << " rank " << rank["rank"];
      EXPECT_EQ(routed / pixels, rank["cells"].size()) << frame << " rank " << rank["rank"];
    }
  }
  EXPECT_EQ(sent, received) << frame;
}

// Every combination of traversal, schedule and strategy (`settings`: the flags that name them)
// for each worker count.
constexpr const char* kEveryCombination =
    "--traversal dda,pc,acd,eacd --schedule single,multipass --strategy passing,sort-last";
void expect_exact(const std::string& scene_and_cameras, std::initializer_list<int> worker_counts,
                  const std::string& settings = kEveryCombination, std::size_t combinations = 16) {
  const auto expected = single_worker(scene_and_cameras);
  ASSERT_FALSE(expected.empty());
  for (int workers : worker_counts) {
    const ProcessRun r =
        cluster(workers, fmt::format("--batch {} --json {}", scene_and_cameras, settings));
    ASSERT_EQ(r.exit_code, 0) << workers << " workers: " << r.err;
    const std::vector<nlohmann::json> lines = frames(r);
    EXPECT_EQ(lines.size(), expected.size() * combinations) << workers << " workers";
    for (const nlohmann::json& line : lines) {
      const std::string what = fmt::format(
          "{} {} {} {} {} with {} workers", scene_and_cameras, line["view"].get<std::string>(),
          line["traversal"].get<std::string>(), line["schedule"].get<std::string>(),
          line["strategy"].get<std::string>(), workers);
      const auto& want = expected.at(line["view"]);
      EXPECT_EQ(line["primid_digest"], want.first) << what;
      EXPECT_EQ(line["z_digest"], want.second) << what;
      EXPECT_EQ(line["workers"], workers) << what;
      // The per-rank figures add up: every ray into a rank leaves it once.
      std::uint64_t in = 0, out = 0;
      for (const nlohmann::json& rank : line["ranks"]) {
        in += rank["rays_in"].get<std::uint64_t>();
        out += rank["rays_hit"].get<std::uint64_t>() + rank["rays_left"].get<std::uint64_t>() +
               rank["rays_passed"].get<std::uint64_t>();
      }
      EXPECT_EQ(in, out) << what;
      if (line["strategy"] == "passing") {
        EXPECT_EQ(line["rays_started"], line["rays_ended"]) << what;
      }
      expect_round_work_adds_up(line, what);
    }
  }
}

TEST(Cluster, BunnyIsExactForEveryWorkerCount) {
  expect_exact(
      fmt::format("{} --view 11 --width 64 --height 64", (kScenesDir / "bunny.ply").string()),
      {1, 2, 3, 4, 5, 8});
}

// The hierarchy over MPI: the workers build it for their cells when the batch names bvh, and
// its frames are one DDA worker's, in both schedules and with both strategies.
TEST(Cluster, TheHierarchysFramesAreOneDdaWorkersOverMpi) {
  expect_exact(
      fmt::format("{} --view 11 --width 64 --height 64", (kScenesDir / "bunny.ply").string()), {3},
      "--traversal bvh --schedule single,multipass --strategy passing,sort-last", 4);
}

// The kernels' counts of the frame's walks (--count-work): the digests stay one worker's for
// every traversal and both strategies, the counts add up as without them, and every rank that
// cast rays into triangles counted steps, and at least a test for each of its hits. With the
// passes' kernels, which do not count, the batch is refused.
TEST(Cluster, CountedWalksLeaveTheDigestsAndAddUp) {
  const std::string views =
      fmt::format("{} --view 11 --width 64 --height 64", (kScenesDir / "bunny.ply").string());
  expect_exact(views, {1, 3},
               "--count-work --traversal bvh,dda,eacd --schedule single "
               "--strategy passing,sort-last",
               6);
  const ProcessRun r =
      cluster(3, fmt::format("--batch {} --json --count-work --traversal bvh,dda", views));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const nlohmann::json& line : frames(r)) {
    for (const nlohmann::json& rank : line["ranks"]) {
      std::uint64_t steps = 0, tests = 0, hits = 0;
      for (const nlohmann::json& w : rank["round_work"]) {
        steps += w["steps"].get<std::uint64_t>();
        tests += w["tests"].get<std::uint64_t>();
        hits += w["hits"].get<std::uint64_t>();
      }
      EXPECT_GT(hits, 0u) << line["traversal"] << " rank " << rank["rank"];
      EXPECT_GT(steps, 0u) << line["traversal"] << " rank " << rank["rank"];
      EXPECT_GE(tests, hits) << line["traversal"] << " rank " << rank["rank"];
    }
  }
  const ProcessRun refused =
      cluster(2, fmt::format("--batch {} --count-work --schedule multipass", views), 60s);
  EXPECT_EQ(refused.exit_code, 2) << refused.err;
  EXPECT_NE(refused.err.find("--count-work needs --schedule single"), std::string::npos)
      << refused.err;
}

// Costs fitted to one worker's frames (--fit-work-costs) weight a cluster's counted work
// (--work-costs): each rank's work_ms, and the frame's imbalances, the rounds form never below
// the frame form (each round waits for its busiest rank). Fitting a cluster of several workers,
// or without the kernels' counts, is refused, and so is a costs file with a negative figure.
TEST(Cluster, CostsFittedAtOneWorkerWeightTheCountedWork) {
  const std::filesystem::path dir = shardcast::testing::scratch("work_costs");
  const std::filesystem::path costs = dir / "costs.json";
  const std::string bunny = (kScenesDir / "bunny.ply").string();
  // Frames of three sizes: at one size the fixed cost and the per-pixel terms are one column.
  const std::filesystem::path cams = dir / "sizes.cams";
  {
    absl::StatusOr<shardcast::scene::Mesh> mesh = shardcast::scene::read_ply(bunny);
    ASSERT_TRUE(mesh.ok()) << mesh.status();
    std::ofstream out(cams);
    for (const std::uint32_t size : {32u, 64u, 96u}) {
      for (int view = 0; view < 36; view += 3) {
        const shardcast::scene::Camera c =
            shardcast::scene::orbit_camera(mesh->bounds(), view, size, size);
        out << fmt::format(
            "v{}_{} {:.17g},{:.17g},{:.17g} {:.17g},{:.17g},{:.17g} "
            "{:.17g},{:.17g},{:.17g} {:.17g} {}x{}\n",
            view, size, c.eye.x, c.eye.y, c.eye.z, c.target.x, c.target.y, c.target.z, c.up.x,
            c.up.y, c.up.z, c.fov_y_deg, size, size);
      }
    }
  }
  const ProcessRun one_size = cluster(
      1,
      fmt::format("--batch {} --orbit --width 48 --height 48 --count-work --fit-work-costs {}",
                  bunny, (dir / "one_size.json").string()),
      60s);
  EXPECT_EQ(one_size.exit_code, 1) << one_size.err;
  EXPECT_NE(one_size.err.find("frames of one size"), std::string::npos) << one_size.err;
  const ProcessRun fit =
      cluster(1, fmt::format("--batch {} --cameras {} --count-work --fit-work-costs {}", bunny,
                             cams.string(), costs.string()));
  ASSERT_EQ(fit.exit_code, 0) << fit.err;
  const nlohmann::json fitted = nlohmann::json::parse(shardcast::testing::read_text(costs));
  ASSERT_TRUE(fitted.contains("ms_per")) << fitted.dump();
  double sum = 0.0;
  for (const auto& [term, ms] : fitted["ms_per"].items()) {
    EXPECT_GE(ms.get<double>(), 0.0) << term;
    sum += ms.get<double>();
  }
  EXPECT_GT(sum, 0.0) << fitted.dump();
  EXPECT_GT(fitted["ms_per_frame"].get<double>(), 0.0) << fitted.dump();

  const ProcessRun weighted =
      cluster(3, fmt::format("--batch {} --orbit --width 48 --height 48 --json --count-work "
                             "--work-costs {}",
                             bunny, costs.string()));
  ASSERT_EQ(weighted.exit_code, 0) << weighted.err;
  const std::vector<nlohmann::json> lines = frames(weighted);
  ASSERT_EQ(lines.size(), 36u);
  for (const nlohmann::json& line : lines) {
    double most = 0.0, total = 0.0;
    for (const nlohmann::json& rank : line["ranks"]) {
      const double ms = rank["work_ms"].get<double>();
      EXPECT_GT(ms, 0.0) << line.dump();
      most = std::max(most, ms);
      total += ms;
    }
    const double imbalance = line["imbalance_work"].get<double>();
    EXPECT_NEAR(imbalance, most / (total / 3.0), 1e-9) << line.dump();
    EXPECT_GE(imbalance, 1.0);
    EXPECT_GE(line["imbalance_rounds"].get<double>(), imbalance - 1e-9) << line.dump();
  }

  const ProcessRun two = cluster(2,
                                 fmt::format("--batch {} --view 0 --count-work --fit-work-costs {}",
                                             bunny, (dir / "two.json").string()),
                                 60s);
  EXPECT_EQ(two.exit_code, 2) << two.err;
  EXPECT_NE(two.err.find("fits one worker's frames"), std::string::npos) << two.err;
  {
    std::ofstream bad(dir / "bad.json");
    bad << R"({"ms_per_frame": 0.5, "ms_per": {"ray": -1.0}})";
  }
  const ProcessRun negative = cluster(
      2, fmt::format("--batch {} --view 0 --work-costs {}", bunny, (dir / "bad.json").string()),
      60s);
  EXPECT_EQ(negative.exit_code, 2) << negative.err;
  EXPECT_NE(negative.err.find("\"ray\" is -1"), std::string::npos) << negative.err;
}

// Each worker's placement says how much of its cell's bytes is the hierarchy's (all of a
// bvh-only upload's but its positions and proxies, none of DDA's) and how long it took to build,
// within the upload's build.
TEST(Cluster, ThePlacementCountsTheHierarchysBytes) {
  const std::string job = fmt::format("--batch {} --view 0 --width 32 --height 32 --json",
                                      (kScenesDir / "bunny.ply").string());
  for (const char* traversal : {"bvh", "dda"}) {
    const ProcessRun r = cluster(2, fmt::format("{} --traversal {}", job, traversal));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const nlohmann::json line = placement(r);
    ASSERT_EQ(line["placement"].size(), 2u) << line.dump();
    for (const nlohmann::json& w : line["placement"]) {
      const auto bvh = w["bvh_bytes"].get<std::uint64_t>();
      const auto triangles = w["triangles"].get<std::uint64_t>();
      const auto bvh_build_ms = w["bvh_build_ms"].get<double>();
      if (std::string_view(traversal) == "dda") {
        EXPECT_EQ(bvh, 0u) << w.dump();
        EXPECT_EQ(bvh_build_ms, 0.0) << w.dump();
      } else {
        EXPECT_GT(bvh_build_ms, 0.0) << w.dump();
        EXPECT_LE(bvh_build_ms, w["build_ms"].get<double>()) << w.dump();
        // A texel a triangle and at least one position (32 bytes) a leaf of 4.
        EXPECT_GE(bvh, 16 * triangles + 8 * triangles) << w.dump();
        EXPECT_LT(bvh, w["gpu_bytes"].get<std::uint64_t>()) << w.dump();
      }
    }
  }
}

// A .cams file of shared/scenes with every camera at `size` (the files say 513x513).
std::filesystem::path cameras_at(const std::string& name, int size) {
  std::ifstream in(kScenesDir / "hard" / (name + ".cams"));
  const std::filesystem::path path = scratch("cams") / (name + ".cams");
  std::ofstream out(path);
  for (std::string line; std::getline(in, line);) {
    const std::size_t x = line.rfind(' ');
    if (!line.empty() && line[0] != '#' && x != std::string::npos) {
      line = line.substr(0, x) + fmt::format(" {}x{}", size, size);
    }
    out << line << '\n';
  }
  return path;
}

// Parts sent by the master over MPI (a worker that cannot see the file) give the same frames.
TEST(Cluster, PartsSentByTheMasterAreExactToo) {
  const std::string scene =
      fmt::format("{} --view 20 --width 64 --height 64", (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(scene);
  const ProcessRun r = cluster(3, fmt::format("--batch {} --json --send-parts --strategy "
                                              "passing,sort-last",
                                              scene));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("rank 3: sending cell 2's"), std::string::npos) << r.err;
  // Its replicas too: with the default budget every worker holds every cell.
  EXPECT_NE(r.err.find("rank 3: sending cell 0's"), std::string::npos) << r.err;
  const std::vector<nlohmann::json> lines = frames(r);
  ASSERT_EQ(lines.size(), 2u);
  for (const nlohmann::json& line : lines) {
    EXPECT_EQ(line["primid_digest"], expected.at("view_20").first) << line["strategy"];
    EXPECT_EQ(line["z_digest"], expected.at("view_20").second) << line["strategy"];
  }
}

// The largest cell's footprint in a placement line; a 32x32 frame's targets (34 bytes a pixel
// single-pass, gpu/upload_plan.cpp).
std::uint64_t largest_cell(const nlohmann::json& placement_line) {
  std::uint64_t largest = 0;
  for (const nlohmann::json& w : placement_line["placement"]) {
    largest = std::max(largest, w["gpu_bytes"].get<std::uint64_t>());
  }
  return largest;
}
constexpr std::uint64_t kTargets32 = 32 * 32 * 34;
// The bunny's orbit at 32 x 32 on DDA's grid, whose planned bytes the budget tests can count on.
const std::string kBunnyDdaOrbit32 = fmt::format(
    "{} --orbit --width 32 --height 32 --traversal dda", (kScenesDir / "bunny.ply").string());

// A frame's --json line: rays in = rays out over the ranks, every rank worked, and (ray passing)
// every ray that entered the scene ended.
void expect_rays_conserved(const nlohmann::json& line, const std::string& frame) {
  std::uint64_t in = 0, out = 0;
  for (const nlohmann::json& rank : line["ranks"]) {
    in += rank["rays_in"].get<std::uint64_t>();
    out += rank["rays_hit"].get<std::uint64_t>() + rank["rays_left"].get<std::uint64_t>() +
           rank["rays_passed"].get<std::uint64_t>();
    EXPECT_GT(rank["cpu_ms"].get<double>(), 0.0) << frame;
  }
  EXPECT_EQ(in, out) << frame;
  if (line["strategy"] == "passing") {
    EXPECT_EQ(line["rays_started"], line["rays_ended"]) << frame;
  }
  expect_round_work_adds_up(line, frame);
}

// Balance (worker/balance.h) over a path, where the planner learns from every frame: with the
// default budget (every worker holds every cell; on and off) and with a budget that leaves room
// for about one replica beside each cell (a chain; on), both strategies; every frame equals one
// worker's, the replicas stay within the budget, and frames with balance on are split.
TEST(Cluster, BalancedFramesAreExactWithinTheBudget) {
  const std::string scene =
      fmt::format("{} --orbit --width 32 --height 32", (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(scene);
  ASSERT_EQ(expected.size(), 36u);
  constexpr int kWorkers = 4;
  const auto check = [&](const ProcessRun& r, const std::string& what, std::size_t runs) {
    ASSERT_EQ(r.exit_code, 0) << what << ": " << r.err;
    const std::vector<nlohmann::json> lines = frames(r);
    EXPECT_EQ(lines.size(), 36u * runs) << what;
    int balanced = 0;
    for (const nlohmann::json& line : lines) {
      const std::string frame = fmt::format("{}: {} {} balance {}", what, line["view"].dump(),
                                            line["strategy"].dump(), line["balance"].dump());
      EXPECT_EQ(line["primid_digest"], expected.at(line["view"]).first) << frame;
      EXPECT_EQ(line["z_digest"], expected.at(line["view"]).second) << frame;
      expect_rays_conserved(line, frame);
      if (line["balance"] == false) {
        EXPECT_EQ(line["balanced"], false) << frame;
      }
      balanced += line["balanced"].get<bool>();
    }
    EXPECT_GT(balanced, 0) << what << ": no frame was split among the cells' holders";
  };
  const ProcessRun full = cluster(
      kWorkers,
      fmt::format("--batch {} --json --strategy passing,sort-last --balance on,off", scene));
  check(full, "the default budget", 4);
  const nlohmann::json everywhere = placement(full);
  EXPECT_EQ(everywhere["replicas"], kWorkers * (kWorkers - 1)) << everywhere.dump();
  // Room for 1.6 of the largest cell beside a worker's own and its frame's targets: at most one
  // replica each.
  const std::uint64_t targets = kTargets32;
  const std::uint64_t budget = targets + largest_cell(everywhere) * 26 / 10;
  const ProcessRun chain = cluster(
      kWorkers, fmt::format("--batch {} --json --strategy passing,sort-last --worker-memory {} "
                            "--leaves 1",
                            scene, budget));
  check(chain, fmt::format("a budget of {} B", budget), 2);
  const nlohmann::json chained = placement(chain);
  EXPECT_GT(chained["replicas"].get<int>(), 0) << chained.dump();
  EXPECT_LE(chained["replicas"].get<int>(), kWorkers) << chained.dump();
  for (const nlohmann::json& w : chained["placement"]) {
    EXPECT_LE(w["held_bytes"].get<std::uint64_t>() + targets, budget) << w.dump();
    EXPECT_LE(w["replicas"].size(), 1u) << w.dump();
  }
}

// Every leaf is one worker's own, whatever migrated.
void expect_one_primary_a_leaf(const nlohmann::json& placement_line) {
  const auto leaves = placement_line["leaves_per_cell"].get<std::size_t>() *
                      placement_line["placement"].size();
  std::vector<int> primaries(leaves, 0);
  for (const nlohmann::json& w : placement_line["placement"]) {
    for (const nlohmann::json& leaf : w["own"]) {
      const auto cell = leaf["cell"].get<std::size_t>();
      ASSERT_LT(cell, leaves) << placement_line.dump();
      ++primaries[cell];
    }
  }
  for (std::size_t c = 0; c < leaves; ++c) {
    EXPECT_EQ(primaries[c], 1) << "leaf " << c << ": " << placement_line.dump();
  }
}

// Leaves finer than workers where a whole cell's replica does not fit (scene/bsp.h): room for
// 0.7 of the largest cell beside each worker's own and its frame's targets (DDA's grid, whose
// estimate the master plans by stays close over its measure: PlaneMovesKeepFramesExact says
// why). At 4 leaves a cell
// the workers hold replicas of single leaves, from other workers, within the budget, and every
// frame equals one worker's, balanced or not, with local continuation on and off, before and
// after the replicas move. `--leaves auto` cuts leaves at such a budget too, and none where two
// whole cells of replica fit.
TEST(Cluster, LeavesBalanceWithinATightBudgetAndStayExact) {
  const std::string& scene = kBunnyDdaOrbit32;
  const auto expected = single_worker(scene);
  ASSERT_EQ(expected.size(), 36u);
  constexpr int kWorkers = 4;
  const ProcessRun probe = cluster(kWorkers, fmt::format("--batch {} --json --balance off", scene));
  ASSERT_EQ(probe.exit_code, 0) << probe.err;
  EXPECT_EQ(placement(probe)["leaves_per_cell"], 1) << "two whole cells of replica fit";
  const std::uint64_t budget = kTargets32 + largest_cell(placement(probe)) * 17 / 10;
  const auto check = [&](const ProcessRun& r, const std::string& what, std::size_t runs) {
    ASSERT_EQ(r.exit_code, 0) << what << ": " << r.err;
    const std::vector<nlohmann::json> lines = frames(r);
    EXPECT_EQ(lines.size(), 36u * runs) << what;
    int balanced = 0;
    std::uint64_t continued = 0;
    for (const nlohmann::json& line : lines) {
      const std::string frame = fmt::format(
          "{}: {} {} balance {} local {}", what, line["view"].dump(), line["strategy"].dump(),
          line["balance"].dump(), line["local_continuation"].dump());
      EXPECT_EQ(line["primid_digest"], expected.at(line["view"]).first) << frame;
      EXPECT_EQ(line["z_digest"], expected.at(line["view"]).second) << frame;
      expect_rays_conserved(line, frame);
      expect_round_work_adds_up(line, frame);
      balanced += line["balanced"].get<bool>();
      for (const nlohmann::json& rank : line["ranks"]) {
        for (const nlohmann::json& w : rank["round_work"]) {
          const auto n = w["rays_continued"].get<std::uint64_t>();
          if (line["local_continuation"] == false) {
            EXPECT_EQ(n, 0u) << frame;
          }
          continued += n;
        }
      }
    }
    EXPECT_GT(balanced, 0) << what << ": no frame was split among the leaves' holders";
    EXPECT_GT(continued, 0u) << what << ": no ray went on between a worker's own leaves";
    const nlohmann::json held = placement(r);
    expect_one_primary_a_leaf(held);
    EXPECT_GT(held["leaves_per_cell"].get<int>(), 1) << held.dump();
    EXPECT_GT(held["replicas"].get<int>(), 0) << held.dump();
    for (const nlohmann::json& w : held["placement"]) {
      // Memory within the budget, replicas included.
      EXPECT_LE(w["held_bytes"].get<std::uint64_t>() + kTargets32, budget) << w.dump();
      std::uint64_t own_bytes = 0;
      for (const nlohmann::json& leaf : w["own"])
        own_bytes += leaf["gpu_bytes"].get<std::uint64_t>();
      EXPECT_EQ(own_bytes, w["gpu_bytes"].get<std::uint64_t>()) << w.dump();
    }
  };
  // Windows of 2 frames for the replica moves (server/master.h), which may then re-place the
  // replicas by cost between frames: every window is judged, and the frames after a move are
  // exact like the others.
  const ProcessRun four = cluster(
      kWorkers, fmt::format("--batch {} --json --leaves 4 --worker-memory {} --strategy "
                            "passing,sort-last --balance on,off --local-continuation on,off "
                            "--plane-move-window 2 --plane-move-payback 0",
                            scene, budget));
  check(four, fmt::format("4 leaves a cell in {} B", budget), 8);
  EXPECT_TRUE(four.err.find("replicas moved before frame") != std::string::npos ||
              four.err.find("no replica move before frame") != std::string::npos)
      << four.err;
  const nlohmann::json four_held = placement(four);
  EXPECT_EQ(four_held["leaves_per_cell"], 4);
  // Some worker's replicas come from two other workers.
  bool from_two = false;
  for (const nlohmann::json& w : four_held["placement"]) {
    std::set<int> owners;
    for (const nlohmann::json& r : w["replicas"]) owners.insert(r["cell"].get<int>() / 4);
    from_two = from_two || owners.size() >= 2;
  }
  EXPECT_TRUE(from_two) << four_held.dump();
  const ProcessRun chosen =
      cluster(kWorkers, fmt::format("--batch {} --json --worker-memory {}", scene, budget));
  check(chosen, fmt::format("--leaves auto in {} B", budget), 1);
}

// Leaf migration (Master::plan_leaf_moves) mid-orbit: at the budget of the test above, with
// 4 leaves a cell, windows of 2 frames and `--leaf-migration always` (every window migrates
// what the packing moves, so that the mechanism is exercised whatever the timings). Every
// frame equals one worker's, in the middle of a migration's steps too, balanced or not, both
// strategies, continuation on and off; every worker stays within its budget at every frame,
// replicas included; each leaf has one primary at every frame; leaves migrate in the
// balanced frames, and the unbalanced ones go back to the BSP's owners.
TEST(Cluster, LeavesMigrateMidOrbitAndFramesStayExact) {
  const std::string& scene = kBunnyDdaOrbit32;
  const auto expected = single_worker(scene);
  ASSERT_EQ(expected.size(), 36u);
  constexpr int kWorkers = 4, kLeaves = 4;
  const ProcessRun probe = cluster(kWorkers, fmt::format("--batch {} --json --balance off", scene));
  ASSERT_EQ(probe.exit_code, 0) << probe.err;
  const std::uint64_t budget = kTargets32 + largest_cell(placement(probe)) * 17 / 10;
  const ProcessRun r = cluster(
      kWorkers, fmt::format("--batch {} --json --leaves {} --worker-memory {} --strategy "
                            "passing,sort-last --balance on,off --local-continuation on,off "
                            "--plane-move-window 2 --plane-move-payback 0 --leaf-migration always",
                            scene, kLeaves, budget));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<nlohmann::json> lines = frames(r);
  ASSERT_EQ(lines.size(), 36u * 8);
  std::uint64_t migrated = 0;
  int moved_owners = 0;
  for (const nlohmann::json& line : lines) {
    const std::string frame = fmt::format(
        "{} {} balance {} local {}", line["view"].dump(), line["strategy"].dump(),
        line["balance"].dump(), line["local_continuation"].dump());
    EXPECT_EQ(line["primid_digest"], expected.at(line["view"]).first) << frame;
    EXPECT_EQ(line["z_digest"], expected.at(line["view"]).second) << frame;
    expect_rays_conserved(line, frame);
    expect_round_work_adds_up(line, frame);
    const auto leaves_migrated = line["leaves_migrated"].get<std::uint64_t>();
    if (line["balance"] == false) {
      EXPECT_EQ(leaves_migrated, 0u) << frame;
    }
    migrated += leaves_migrated;
    std::vector<int> primaries(kWorkers * kLeaves, 0);
    bool nested = true;
    for (std::size_t w = 0; w < line["ranks"].size(); ++w) {
      const nlohmann::json& rank = line["ranks"][w];
      EXPECT_LE(rank["held_bytes"].get<std::uint64_t>() + kTargets32, budget) << frame;
      for (const nlohmann::json& leaf : rank["own_leaves"]) {
        const auto c = leaf.get<std::size_t>();
        ASSERT_LT(c, primaries.size()) << frame;
        ++primaries[c];
        nested = nested && c / kLeaves == w;
      }
    }
    for (std::size_t c = 0; c < primaries.size(); ++c) {
      EXPECT_EQ(primaries[c], 1) << frame << ": leaf " << c;
    }
    if (line["balance"] == false) {
      EXPECT_TRUE(nested) << frame << ": unbalanced frames are cast on the BSP's owners";
    }
    moved_owners += !nested;
  }
  EXPECT_GT(migrated, 0u) << r.err;
  EXPECT_GT(moved_owners, 0) << "no frame was cast with a worker owning other than its cell's";
  EXPECT_NE(r.err.find("leaves migrated"), std::string::npos) << r.err;
  expect_one_primary_a_leaf(placement(r));
}

// Plane moves (server/master.h) where no replica fits: a budget with room for under a third
// of a cell beside each worker's own, a window of two frames and any imbalance over 1.0 a
// reason to move. The planes move along the path and back to the cut by triangle count for the
// unbalanced frames after it; every frame equals one worker's, and each worker's part fits.
// DDA's grid: the budget is a fraction over its measured part, which the plan's estimate of a
// grid's bytes stays under (the hierarchy's estimate takes the most nodes a triangle of any
// scene, 1.0 where the bunny has 0.72, and would refuse the cluster).
TEST(Cluster, PlaneMovesKeepFramesExact) {
  const std::string& scene = kBunnyDdaOrbit32;
  const auto expected = single_worker(scene);
  ASSERT_EQ(expected.size(), 36u);
  constexpr int kWorkers = 3;
  const ProcessRun probe = cluster(
      kWorkers, fmt::format("--batch {} --view 0 --width 32 --height 32 --json --traversal dda",
                            (kScenesDir / "bunny.ply").string()));
  ASSERT_EQ(probe.exit_code, 0) << probe.err;
  const std::uint64_t budget = kTargets32 + largest_cell(placement(probe)) * 13 / 10;
  const ProcessRun r = cluster(
      kWorkers, fmt::format("--batch {} --json --worker-memory {} --balance on,off --leaves 1 "
                            "--plane-move-window 2 --plane-move-above 1.0 --plane-move-payback 0",
                            scene, budget));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(placement(r)["replicas"], 0) << placement(r).dump();
  const std::vector<nlohmann::json> lines = frames(r);
  ASSERT_EQ(lines.size(), 72u);
  int moves = 0, back = 0;
  for (std::size_t k = 0; k < lines.size(); ++k) {
    const nlohmann::json& line = lines[k];
    const std::string frame =
        fmt::format("frame {} ({} balance {})", k, line["view"].dump(), line["balance"].dump());
    EXPECT_EQ(line["primid_digest"], expected.at(line["view"]).first) << frame;
    EXPECT_EQ(line["z_digest"], expected.at(line["view"]).second) << frame;
    expect_rays_conserved(line, frame);
    if (line["planes_moved"].get<bool>()) {
      EXPECT_GT(line["plane_move_ms"].get<double>(), 0.0) << frame;
      EXPECT_LE(line["plane_move_ms"].get<double>(), line["frame_ms"].get<double>()) << frame;
      (line["balance"].get<bool>() ? moves : back) += 1;
    }
  }
  EXPECT_GT(moves, 0) << "no plane moved: " << r.err;
  EXPECT_EQ(back, 1) << "the unbalanced frames did not go back to the cut by triangle count";
  EXPECT_EQ(lines[36]["planes_moved"], true) << "the first unbalanced frame";
  EXPECT_NE(r.err.find("planes moved before frame"), std::string::npos) << r.err;
  // Each moved cut loaded: every worker's part within the budget (a worker checks its upload).
  EXPECT_EQ(r.err.find("did not load"), std::string::npos) << r.err;

  // A move must repay its pause: within one frame, none of these does.
  const ProcessRun unpaid =
      cluster(kWorkers, fmt::format("--batch {} --json --worker-memory {} --leaves 1 "
                                    "--plane-move-window 2 --plane-move-above 1.0 "
                                    "--plane-move-payback 1",
                                    scene, budget));
  ASSERT_EQ(unpaid.exit_code, 0) << unpaid.err;
  for (const nlohmann::json& line : frames(unpaid)) {
    EXPECT_FALSE(line["planes_moved"].get<bool>()) << line["view"];
    EXPECT_EQ(line["primid_digest"], expected.at(line["view"]).first) << line["view"];
  }
  EXPECT_NE(unpaid.err.find("not repaid within 1 frames"), std::string::npos) << unpaid.err;
}

// A scene of many face runs (the manuscript page, written row by row): each worker reads by the
// master's face index only the runs that meet its cell, says so in --json, and the frames seen
// from above are those of one worker.
TEST(Cluster, WorkersReadOnlyTheFaceRunsOfTheirCells) {
  const std::filesystem::path dir = scratch("face_runs");
  const std::filesystem::path ply = dir / "page.ply";
  const shardcast::scene::Mesh page = shardcast::scene::make_manuscript(256);
  ASSERT_GT(page.triangle_count(), 4u * 16384u);
  ASSERT_TRUE(shardcast::scene::write_ply(ply, page).ok());
  shardcast::scene::PlyFaceIndex index;
  ASSERT_TRUE(shardcast::scene::visit_ply_triangles(
                  ply, [](auto, const auto&, const auto&, const auto&) { return true; }, &index)
                  .ok());
  const std::filesystem::path cams = dir / "above.cams";
  std::ofstream(cams) << "above 0.0,3.9,2.2 0.0,0.015,0.0 0,1,0 45 48x48\n";
  const std::string scene = fmt::format("{} --cameras {}", ply.string(), cams.string());
  const ProcessRun r = cluster(4, fmt::format("--batch {} --json", scene));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::uint64_t read = 0;
  const nlohmann::json placement_line = placement(r);
  for (const nlohmann::json& w : placement_line["placement"]) {
    EXPECT_EQ(w["face_runs"].get<std::uint64_t>(), index.runs.size()) << w;
    EXPECT_GT(w["face_runs_read"].get<std::uint64_t>(), 0u) << w;
    read += w["face_runs_read"].get<std::uint64_t>();
  }
  EXPECT_LT(read, 3 * index.runs.size()) << "the cells of 4 read most of the file 4 times";
  expect_exact(scene, {4}, "", 1);
}

TEST(Cluster, LatticeIsExact) {
  const std::filesystem::path dir = scratch("lattice");
  const std::filesystem::path ply = dir / "lattice.ply";
  ASSERT_TRUE(shardcast::scene::write_ply(ply, shardcast::scene::make_lattice(5)).ok());
  expect_exact(fmt::format("{} --view 4 --width 64 --height 64", ply.string()), {3, 4});
}

// Rays along split planes and box faces (the cube's and the flat grid's own cameras), the
// stadium's telephoto and inside views, passed between five ranks: the default settings with
// both strategies (every traversal and schedule of these cases: LocalCluster.HardCasesAreExact).
TEST(Cluster, HardCasesAreExact) {
  for (const char* name : {"cube", "grid_flat", "stadium"}) {
    expect_exact(fmt::format("{} --cameras {}",
                             (kScenesDir / "hard" / (std::string(name) + ".ply")).string(),
                             cameras_at(name, 48).string()),
                 {5}, "--strategy passing,sort-last", 2);
  }
}

TEST(Cluster, RefusesToRunWithoutWorkers) {
  const ProcessRun r = shardcast::testing::run(
      shardcast::testing::mpiexec_line({"--batch", (kScenesDir / "bunny.ply").string()}, 0), 60s);
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("no worker ranks"), std::string::npos) << r.err;
}

// A rejected option or camera: exit code 2 with the problem named, every rank ended.
TEST(Cluster, RejectsBadOptionsAndCameras) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const ProcessRun nan =
      cluster(2, fmt::format("--batch {} --eye nan,0,0 --target 0,0,0", scene), 60s);
  EXPECT_EQ(nan.exit_code, 2) << nan.err;
  EXPECT_NE(nan.err.find("NaN"), std::string::npos) << nan.err;
  const ProcessRun bogus = cluster(2, fmt::format("--batch {} --traversal bogus", scene), 60s);
  EXPECT_EQ(bogus.exit_code, 2) << bogus.err;
  EXPECT_NE(bogus.err.find("unknown traversal \"bogus\""), std::string::npos) << bogus.err;
  // A scene without --batch is neither mode: the service opens scenes under --scene-root.
  const ProcessRun service = cluster(2, scene, 60s);
  EXPECT_EQ(service.exit_code, 2) << service.err;
  EXPECT_NE(service.err.find("needs --scene-root DIR and --scene NAME"), std::string::npos)
      << service.err;
  const ProcessRun no_scene = cluster(2, "--batch --view 0", 60s);
  EXPECT_EQ(no_scene.exit_code, 2) << no_scene.err;
  EXPECT_NE(no_scene.err.find("--batch needs a SCENE.ply"), std::string::npos) << no_scene.err;
}

TEST(Cluster, ABadSceneEndsEveryRank) {
  const ProcessRun r = cluster(
      2, fmt::format("--batch {} --view 0", (kScenesDir / "bad" / "truncated.ply").string()), 60s);
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("truncated.ply"), std::string::npos) << r.err;
  const ProcessRun missing = cluster(2, "--batch /nonexistent/scene.ply --view 0", 60s);
  EXPECT_EQ(missing.exit_code, 1) << missing.err;
}

// Under a budget that one worker cannot hold, the master says how many it needs, and a
// cluster of that many renders the scene.
TEST(Cluster, MemoryBudgetSetsTheWorkerCount) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const ProcessRun refused = cluster(1,
                                     fmt::format("--batch {} --view 0 --width 32 --height 32 "
                                                 "--worker-memory 160KiB",
                                                 scene),
                                     60s);
  EXPECT_EQ(refused.exit_code, 1) << refused.err;
  const std::size_t at = refused.err.find("needs at least ");
  ASSERT_NE(at, std::string::npos) << refused.err;
  const int needed = std::stoi(refused.err.substr(at + 15));
  EXPECT_GT(needed, 1);
  const ProcessRun fits = cluster(needed,
                                  fmt::format("--batch {} --view 0 --width 32 --height 32 "
                                              "--worker-memory 160KiB --json",
                                              scene),
                                  120s);
  EXPECT_EQ(fits.exit_code, 0) << fits.err;
  EXPECT_EQ(frames(fits).size(), 1u) << fits.err;
  // A frame that no worker count can hold is refused for what it is.
  const ProcessRun huge = cluster(2,
                                  fmt::format("--batch {} --view 0 --width 8192 --height 8192 "
                                              "--worker-memory 64MiB",
                                              scene),
                                  60s);
  EXPECT_EQ(huge.exit_code, 1) << huge.err;
  EXPECT_NE(huge.err.find("a 8192x8192 frame needs"), std::string::npos) << huge.err;
}

// A worker that fails (here: its GL context, pointed at an EGL device that does not exist)
// reports it; the master names the worker, every rank ends, and the job fails, without a hang.
TEST(Cluster, AWorkerFailureIsReportedNotHung) {
  const ProcessRun r = cluster(2,
                               fmt::format("--batch {} --view 0 --width 32 --height 32",
                                           (kScenesDir / "bunny.ply").string()),
                               120s, {"SHARDCAST_EGL_DEVICE=99"});
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("the cluster did not start: rank 1 (cell 0)"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("99"), std::string::npos) << r.err;
}

// A worker killed mid-job: mpiexec ends every rank and exits non-zero, within the timeout. The
// victim is a worker rank below the mpiexec this test started, killed once the job has written
// its first frame (the workers have loaded and cast).
TEST(Cluster, AWorkerThatDiesEndsTheJob) {
  const std::filesystem::path out = scratch("worker_dies");
  Process job(
      {.argv = cluster_command(2, fmt::format("--batch {} --orbit --width 1024 --height "
                                              "1024 --schedule multipass --out {}",
                                              (kScenesDir / "bunny.ply").string(), out.string())),
       .stderr_path = out / "job.log"});
  ASSERT_TRUE(job.started());
  const auto start = std::chrono::steady_clock::now();
  while (!std::filesystem::exists(out / "view_00.exr") && job.running() &&
         std::chrono::steady_clock::now() - start < 110s) {
    std::this_thread::sleep_for(20ms);
  }
  ASSERT_TRUE(job.running()) << "the job ended before its first frame";
  const std::vector<pid_t> workers =
      shardcast::testing::descendants_running(job.pid(), SHARDCAST_WORKER);
  ASSERT_EQ(workers.size(), 2u) << "the workers are not below the mpiexec started";
  ASSERT_EQ(kill(workers.back(), SIGKILL), 0);
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
      110s - (std::chrono::steady_clock::now() - start));
  ASSERT_TRUE(job.wait_for(left)) << "the job hung after its worker died: "
                                  << shardcast::testing::read_text(out / "job.log");
  EXPECT_NE(job.exit_code(), 0);
  EXPECT_FALSE(std::filesystem::exists(out / "view_35.exr")) << "the job went on without it";
}

}  // namespace
