// The cluster end to end: real mpiexec on localhost, one master and N workers on llvmpipe.
// Exactness: for every worker count, strategy, traversal and schedule, each frame's primid and
// Z digests equal shardcast-render's for the same camera (one worker, the whole scene). Then
// the refusals and failures: no workers, a bad scene, the memory budget, a worker that fails a
// frame, a worker that dies; none may hang (every run has a timeout).

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "scene/generators.h"
#include "scene/ply.h"
#include "tests/support/run_command.h"
#include "tests/support/job.h"

namespace {

using shardcast::testing::JobRun;
using shardcast::testing::scratch;
using shardcast::testing::shell;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

JobRun cluster(int workers, const std::string& arguments, int timeout_s = 600) {
  return shell(fmt::format("mpiexec -n 1 {} {} : -n {} {}", SHARDCAST_SERVER, arguments,
                           workers, SHARDCAST_WORKER),
               timeout_s);
}

// shardcast-render's digests per view stem, for one worker holding the whole scene.
std::map<std::string, std::pair<std::string, std::string>> single_worker(
    const std::string& scene_and_cameras) {
  const JobRun r = shell(fmt::format("{} {} --json", SHARDCAST_RENDER, scene_and_cameras), 600);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  std::map<std::string, std::pair<std::string, std::string>> digests;
  for (const nlohmann::json& line : r.lines()) {
    digests[line["view"]] = {line["primid_digest"], line["z_digest"]};
  }
  return digests;
}

// Every combination of traversal, schedule and strategy for each worker count.
void expect_exact(const std::string& scene_and_cameras, std::initializer_list<int> worker_counts) {
  const auto expected = single_worker(scene_and_cameras);
  ASSERT_FALSE(expected.empty());
  for (int workers : worker_counts) {
    const JobRun r = cluster(workers, fmt::format("--batch {} --json --traversal dda,pc,acd,eacd "
                                               "--schedule single,multipass "
                                               "--strategy passing,sort-last",
                                               scene_and_cameras));
    ASSERT_EQ(r.exit_code, 0) << workers << " workers: " << r.err;
    const std::vector<nlohmann::json> lines = r.lines();
    EXPECT_EQ(lines.size(), expected.size() * 16) << workers << " workers";
    for (const nlohmann::json& line : lines) {
      const std::string what =
          fmt::format("{} {} {} {} {} with {} workers", scene_and_cameras,
                      line["view"].get<std::string>(), line["traversal"].get<std::string>(),
                      line["schedule"].get<std::string>(), line["strategy"].get<std::string>(),
                      workers);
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
    }
  }
}

TEST(Cluster, BunnyIsExactForEveryWorkerCount) {
  expect_exact(fmt::format("{} --view 11 --width 64 --height 64",
                           (kScenesDir / "bunny.ply").string()),
               {1, 2, 3, 4, 5, 8});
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
  const std::string scene = fmt::format("{} --view 20 --width 64 --height 64",
                                        (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(scene);
  const JobRun r = cluster(3, fmt::format("--batch {} --json --send-parts --strategy "
                                          "passing,sort-last",
                                          scene));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_NE(r.err.find("worker 3: sending its"), std::string::npos) << r.err;
  const std::vector<nlohmann::json> lines = r.lines();
  ASSERT_EQ(lines.size(), 2u);
  for (const nlohmann::json& line : lines) {
    EXPECT_EQ(line["primid_digest"], expected.at("view_20").first) << line["strategy"];
    EXPECT_EQ(line["z_digest"], expected.at("view_20").second) << line["strategy"];
  }
}

TEST(Cluster, LatticeIsExact) {
  const std::filesystem::path dir = scratch("lattice");
  const std::filesystem::path ply = dir / "lattice.ply";
  ASSERT_TRUE(shardcast::scene::write_ply(ply, shardcast::scene::make_lattice(5)).ok());
  expect_exact(fmt::format("{} --view 4 --width 64 --height 64", ply.string()), {3, 4});
}

// Rays along split planes and box faces (the cube's and the flat grid's own cameras), the
// stadium's telephoto and inside views.
TEST(Cluster, HardCasesAreExact) {
  for (const char* name : {"cube", "grid_flat", "stadium"}) {
    expect_exact(fmt::format("{} --cameras {}",
                             (kScenesDir / "hard" / (std::string(name) + ".ply")).string(),
                             cameras_at(name, 48).string()),
                 {2, 5});
  }
}

TEST(Cluster, RefusesToRunWithoutWorkers) {
  const JobRun r = shell(fmt::format("mpiexec -n 1 {} --batch {}", SHARDCAST_SERVER,
                                  (kScenesDir / "bunny.ply").string()),
                      60);
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_NE(r.err.find("no worker ranks"), std::string::npos) << r.err;
}

// A rejected option or camera: exit code 2 with the problem named, every rank ended.
TEST(Cluster, RejectsBadOptionsAndCameras) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const JobRun nan = cluster(2, fmt::format("--batch {} --eye nan,0,0 --target 0,0,0", scene), 60);
  EXPECT_EQ(nan.exit_code, 2) << nan.err;
  EXPECT_NE(nan.err.find("NaN"), std::string::npos) << nan.err;
  const JobRun bogus = cluster(2, fmt::format("--batch {} --traversal bogus", scene), 60);
  EXPECT_EQ(bogus.exit_code, 2) << bogus.err;
  EXPECT_NE(bogus.err.find("unknown traversal \"bogus\""), std::string::npos) << bogus.err;
  // A scene without --batch is neither mode: the service opens scenes under --scene-root.
  const JobRun service = cluster(2, scene, 60);
  EXPECT_EQ(service.exit_code, 2) << service.err;
  EXPECT_NE(service.err.find("needs --scene-root DIR and --scene NAME"), std::string::npos)
      << service.err;
  const JobRun no_scene = cluster(2, "--batch --view 0", 60);
  EXPECT_EQ(no_scene.exit_code, 2) << no_scene.err;
  EXPECT_NE(no_scene.err.find("--batch needs a SCENE.ply"), std::string::npos) << no_scene.err;
}

TEST(Cluster, ABadSceneEndsEveryRank) {
  const JobRun r = cluster(2, fmt::format("--batch {} --view 0",
                                       (kScenesDir / "bad" / "truncated.ply").string()),
                        60);
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("truncated.ply"), std::string::npos) << r.err;
  const JobRun missing = cluster(2, "--batch /nonexistent/scene.ply --view 0", 60);
  EXPECT_EQ(missing.exit_code, 1) << missing.err;
}

// Under a budget that one worker cannot hold, the master says how many it needs, and a
// cluster of that many renders the scene.
TEST(Cluster, MemoryBudgetSetsTheWorkerCount) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const JobRun refused = cluster(1, fmt::format("--batch {} --view 0 --width 32 --height 32 "
                                             "--worker-memory 160KiB",
                                             scene),
                              60);
  EXPECT_EQ(refused.exit_code, 1) << refused.err;
  const std::size_t at = refused.err.find("needs at least ");
  ASSERT_NE(at, std::string::npos) << refused.err;
  const int needed = std::stoi(refused.err.substr(at + 15));
  EXPECT_GT(needed, 1);
  const JobRun fits = cluster(needed, fmt::format("--batch {} --view 0 --width 32 --height 32 "
                                               "--worker-memory 160KiB --json",
                                               scene),
                           120);
  EXPECT_EQ(fits.exit_code, 0) << fits.err;
  EXPECT_EQ(fits.lines().size(), 1u) << fits.err;
  // A frame that no worker count can hold is refused for what it is.
  const JobRun huge = cluster(2, fmt::format("--batch {} --view 0 --width 8192 --height 8192 "
                                             "--worker-memory 64MiB",
                                             scene),
                              60);
  EXPECT_EQ(huge.exit_code, 1) << huge.err;
  EXPECT_NE(huge.err.find("a 8192x8192 frame needs"), std::string::npos) << huge.err;
}

// A worker that fails (here: its GL context, pointed at an EGL device that does not exist)
// reports it; the master names the worker, every rank ends, and the job fails, without a hang.
JobRun cluster_with_env(const std::string& env, int workers, const std::string& arguments) {
  return shell(fmt::format("env {} mpiexec -n 1 {} {} : -n {} {}", env, SHARDCAST_SERVER,
                           arguments, workers, SHARDCAST_WORKER),
               120);
}

TEST(Cluster, AWorkerFailureIsReportedNotHung) {
  const JobRun r = cluster_with_env(
      "SHARDCAST_EGL_DEVICE=99", 2,
      fmt::format("--batch {} --view 0 --width 32 --height 32", (kScenesDir / "bunny.ply").string()));
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_NE(r.err.find("the cluster did not start: worker 1 (cell 0)"), std::string::npos)
      << r.err;
  EXPECT_NE(r.err.find("99"), std::string::npos) << r.err;
}

// A worker killed mid-job: mpiexec ends every rank and exits non-zero, within the timeout.
// Only this job's worker is killed: ctest runs other cluster jobs beside it, so the victim is
// found under the mpiexec whose command line names this test's own output directory.
TEST(Cluster, AWorkerThatDiesEndsTheJob) {
  const std::string out = scratch("worker_dies").string();
  // The shell and mpiexec name `out`; their children include hydra's proxy, whose children
  // are the ranks.
  const std::string job = fmt::format("pgrep -d, -f 'mpiexec.*{}'", out);
  const std::string proxies = fmt::format("pgrep -d, -P \"$({})\"", job);
  const std::string workers =
      fmt::format("-P \"$({})\" -f '^{}'", proxies, SHARDCAST_WORKER);
  std::thread killer([&] {
    for (int tries = 0; tries < 300; ++tries) {
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      // Kill once the workers have started their frames (loaded, GL up).
      if (std::system(fmt::format("pgrep {} >/dev/null 2>&1", workers).c_str()) == 0) {
        std::this_thread::sleep_for(std::chrono::seconds(2));
        EXPECT_EQ(std::system(fmt::format("pkill -9 -n {}", workers).c_str()), 0);
        return;
      }
    }
  });
  const auto start = std::chrono::steady_clock::now();
  const JobRun r = cluster(2, fmt::format("--batch {} --orbit --width 1024 --height 1024 "
                                       "--schedule multipass --out {}",
                                       (kScenesDir / "bunny.ply").string(), out),
                        120);
  killer.join();
  EXPECT_NE(r.exit_code, 0) << r.err;
  EXPECT_NE(r.exit_code, 124) << "the job hung until the timeout: " << r.err;
  EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(110));
}

}  // namespace
