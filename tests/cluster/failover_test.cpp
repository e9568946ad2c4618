// Workers that die or stall, on a real localhost cluster launched for failover: every rank
// under its own hydra proxy (`-launcher fork -hosts` with a name a rank) and
// `-disable-auto-cleanup`, as the README's launch lines do. A worker SIGKILLed or SIGSTOPped
// mid-orbit, in ray passing and sort-last, or during the load, is dropped; the cells are
// re-planned over the others and every frame's digests still equal shardcast-render's (one
// worker, the whole scene). Two workers lost in turn; the scene too big for the workers left;
// the master killed; senders killed in the middle of their messages (sender_probe). No rank is left behind: every rank of a job carries a tag in its
// environment, and none may be running after the job.

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/ptrace.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "tests/cluster/single_worker.h"
#include "tests/support/mpiexec.h"
#include "tests/support/process.h"

namespace {

using shardcast::testing::Process;
using shardcast::testing::ProcessRun;
using shardcast::testing::scratch;
using shardcast::testing::single_worker;
using shardcast::testing::tagged_processes;
using shardcast::testing::words;
using namespace std::chrono_literals;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;
// The floor of the workers' deadlines: generous beside these frames (tens of ms, more under
// the sanitizers), so that only the victims miss them.
constexpr const char* kTimeout = "--worker-timeout 3";

// mpiexec's options for a failover launch of `ranks` ranks: a hydra proxy each.
std::vector<std::string> failover_launch(int ranks) {
  std::string hosts;
  for (int r = 0; r < ranks; ++r) hosts += fmt::format("{}rank{}", r ? "," : "", r);
  return {"-launcher", "fork", "-disable-auto-cleanup", "-hosts", hosts};
}

std::vector<std::string> failover_command(int workers, const std::string& arguments) {
  return shardcast::testing::mpiexec_line(words(arguments), workers,
                                          failover_launch(workers + 1));
}

// A batch job under a failover launch, its stdout (the --json frames) and stderr in `dir`.
class Job {
 public:
  Job(const std::string& name, int workers, const std::string& arguments)
      : dir_(scratch(name)), tag_("SHARDCAST_TEST_JOB=" + dir_.string()) {
    process_ = Process({.argv = failover_command(workers, arguments),
                        .env = {tag_},
                        .stdout_path = dir_ / "frames.json",
                        .stderr_path = dir_ / "job.log"});
  }
  ~Job() {
    // A rank stopped by a test, or left behind, must not outlive it.
    for (pid_t pid : tagged_processes(tag_)) kill(pid, SIGKILL);
  }

  const std::filesystem::path& dir() const { return dir_; }
  Process& process() { return process_; }
  std::string log() const { return shardcast::testing::read_text(dir_ / "job.log"); }
  std::vector<nlohmann::json> frames() const {
    std::vector<nlohmann::json> out;
    std::istringstream lines(shardcast::testing::read_text(dir_ / "frames.json"));
    for (std::string line; std::getline(lines, line);) {
      nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
      if (j.is_object() && j.contains("view")) out.push_back(std::move(j));
    }
    return out;
  }
  // Waits until `frames` frames are written (or the job ends, or `timeout`).
  bool wait_for_frames(std::size_t frames, std::chrono::seconds timeout = 300s) {
    const auto give_up = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < give_up) {
      if (this->frames().size() >= frames) return true;
      // The job may have written them and ended since the look above.
      if (!process_.running()) return this->frames().size() >= frames;
      std::this_thread::sleep_for(20ms);
    }
    return false;
  }
  bool wait_for_log(const std::string& text, std::chrono::seconds timeout = 300s) {
    const auto give_up = std::chrono::steady_clock::now() + timeout;
    while (std::chrono::steady_clock::now() < give_up) {
      if (log().find(text) != std::string::npos) return true;
      if (!process_.running()) return false;
      std::this_thread::sleep_for(10ms);
    }
    return false;
  }
  // The port a service job listens on, once its log says so; nullopt where it ended first.
  std::optional<int> port() {
    if (!wait_for_log("listening on")) return std::nullopt;
    const std::string text = log();
    const std::size_t at = text.find("(port ");
    if (at == std::string::npos) return std::nullopt;
    return std::stoi(text.substr(at + 6));
  }
  // SIGTERMs a service job's master; the seconds until the job ended, nullopt where it had not
  // within 60 s (or no master was found).
  std::optional<double> terminate() {
    const std::vector<pid_t> masters = servers();
    if (masters.size() != 1 || kill(masters[0], SIGTERM) != 0) return std::nullopt;
    const auto sent = std::chrono::steady_clock::now();
    if (!process_.wait_for(60s)) return std::nullopt;
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - sent).count();
  }
  std::vector<pid_t> workers() const {
    return shardcast::testing::descendants_running(process_.pid(), SHARDCAST_WORKER);
  }
  std::vector<pid_t> servers() const {
    return shardcast::testing::descendants_running(process_.pid(), SHARDCAST_SERVER);
  }
  // The job's processes still there 2 s after it ended. A rank that hydra killed as it ended
  // may still be tearing down (an llvmpipe process's threads) for a moment after mpiexec
  // returns (this check failed twice so, in about twenty runs of the suite); a rank left
  // waiting for its master would stay for its master_silence_s (15 s with kTimeout), so 2 s
  // tells the two apart.
  std::vector<pid_t> ranks_left() const {
    std::vector<pid_t> left = tagged_processes(tag_);
    for (int tries = 0; tries < 40 && !left.empty(); ++tries) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      left = tagged_processes(tag_);
    }
    return left;
  }

 private:
  std::filesystem::path dir_;
  std::string tag_;
  Process process_;
};

// Every view of `expected` once in `frames`, with its digests.
void expect_exact(const std::vector<nlohmann::json>& frames,
                  const std::map<std::string, std::pair<std::string, std::string>>& expected) {
  ASSERT_EQ(frames.size(), expected.size());
  for (const nlohmann::json& f : frames) {
    const auto want = expected.find(f["view"]);
    ASSERT_NE(want, expected.end()) << f["view"];
    EXPECT_EQ(f["primid_digest"], want->second.first) << f["view"] << " on " << f["workers"];
    EXPECT_EQ(f["z_digest"], want->second.second) << f["view"] << " on " << f["workers"];
  }
}

int recovered_frames(const std::vector<nlohmann::json>& frames) {
  int n = 0;
  for (const nlohmann::json& f : frames) n += f["recovered"].get<bool>() ? 1 : 0;
  return n;
}

// A service's arguments for the bunny, in a scene folder of its own named for `name`.
std::string bunny_service(const std::string& name) {
  const std::filesystem::path root = scratch(name + "_scenes");
  std::filesystem::copy_file(kScenesDir / "bunny.ply", root / "bunny.ply");
  return fmt::format("--listen localhost:0 --scene-root {} --scene bunny.ply", root.string());
}

// shardcast (the client) against the service on `port`.
ProcessRun service_client(int port, const std::string& arguments,
                          std::chrono::seconds timeout = 300s) {
  return shardcast::testing::run(
      words(fmt::format("{} --server 127.0.0.1:{} {}", SHARDCAST_CLIENT, port, arguments)),
      timeout);
}

// An Interact stream of `shardcast bench <arguments> --json` against the service on `port`,
// returned once the server counts it and has cast for a second.
Process start_stream(int port, const std::string& arguments) {
  Process bench({.argv = words(fmt::format("{} --server 127.0.0.1:{} bench {} --json",
                                           SHARDCAST_CLIENT, port, arguments)),
                 .pipe_stdout = true,
                 .pipe_stderr = true});
  for (int i = 0;
       i < 6000 && service_client(port, "status").out.find("active streams 1") == std::string::npos;
       ++i) {
    std::this_thread::sleep_for(10ms);
  }
  std::this_thread::sleep_for(1s);
  return bench;
}

const std::string kOrbit =
    fmt::format("{} --orbit --width 96 --height 96", (kScenesDir / "bunny.ply").string());
// For a stalled worker resumed while the master still renders: frames that take a while.
const std::string kLongerOrbit =
    fmt::format("{} --orbit --width 320 --height 320", (kScenesDir / "bunny.ply").string());

// A worker SIGKILLed mid-orbit (ray passing): the frame in flight is cast again on the other
// three, and the orbit goes on there, every frame exact.
// A 4-worker orbit (`flags` beside the batch's) whose worker `victim` is SIGKILLed after 5
// frames: one frame is recovered on the 3 left, every frame equals one worker's, and the log
// says `replanned` of the re-plan.
std::vector<nlohmann::json> expect_kill_mid_orbit_recovered(const std::string& name,
                                                            const std::string& flags,
                                                            std::size_t victim,
                                                            const std::string& replanned) {
  const auto expected = single_worker(kOrbit);
  Job job(name, 4, fmt::format("--batch {} --json {} {}", kOrbit, flags, kTimeout));
  EXPECT_TRUE(job.wait_for_frames(5)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  EXPECT_EQ(workers.size(), 4u);
  if (workers.size() != 4u) return {};
  EXPECT_EQ(kill(workers[victim], SIGKILL), 0);
  EXPECT_TRUE(job.process().wait_for(300s)) << job.log();
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(recovered_frames(frames), 1) << job.log();
  EXPECT_EQ(frames.back()["workers"], 3) << job.log();
  EXPECT_NE(job.log().find("is lost: it answered no ping"), std::string::npos) << job.log();
  EXPECT_NE(job.log().find("recovered on 3 workers"), std::string::npos) << job.log();
  EXPECT_NE(job.log().find(replanned), std::string::npos) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
  return frames;
}

TEST(Failover, AWorkerKilledMidOrbitLeavesEveryFrameExact) {
  expect_kill_mid_orbit_recovered("killed", "", 2, "BSP of 3 cells, 1 leaves a cell");
}

// The same loss where each worker's cell is cut into 4 leaves, each with replicas of single
// leaves of the others, re-placed by cost every 2 frames before the loss: the recovery cuts
// the scene into the 3 workers' leaves.
TEST(Failover, AWorkerKilledMidOrbitWithLeavesLeavesEveryFrameExact) {
  expect_kill_mid_orbit_recovered("killed_leaves",
                                  "--leaves 4 --plane-move-window 2 --plane-move-payback 0", 1,
                                  "BSP of 3 cells, 4 leaves a cell");
}

// The same loss after leaves migrated (Master::plan_leaf_moves) at a tight budget: room for
// 0.7 of a cell beside each worker's own and its frame's, 4 leaves a cell, and every window of
// 2 frames migrating what the packing moves. The worker is lost with leaves of other cells as
// its own (or in the middle of the steps): the recovery re-plans the scene over the 3 left,
// cut into their leaves, and every frame is exact.
TEST(Failover, AWorkerLostAfterLeavesMigratedIsRecoveredOverTheLeavesLeft) {
  const ProcessRun probe = shardcast::testing::run(
      failover_command(4, fmt::format("--batch {} --view 0 --width 96 --height 96 --json "
                                      "--balance off --traversal dda",
                                      (kScenesDir / "bunny.ply").string())),
      120s);
  ASSERT_EQ(probe.exit_code, 0) << probe.err;
  std::uint64_t largest = 0;
  for (const nlohmann::json& line : probe.lines()) {
    if (!line.contains("placement")) continue;
    for (const nlohmann::json& w : line["placement"]) {
      largest = std::max(largest, w["gpu_bytes"].get<std::uint64_t>());
    }
  }
  ASSERT_GT(largest, 0u) << probe.out;
  constexpr std::uint64_t kTargets96 = 96 * 96 * 34;
  const std::uint64_t budget = kTargets96 + largest * 17 / 10;
  const std::vector<nlohmann::json> frames = expect_kill_mid_orbit_recovered(
      "killed_migrated",
      fmt::format("--traversal dda --leaves 4 --worker-memory {} --plane-move-window 2 "
                  "--plane-move-payback 0 --leaf-migration always",
                  budget),
      2, "BSP of 3 cells, 4 leaves a cell");
  std::uint64_t migrated_before_loss = 0;
  for (const nlohmann::json& f : frames) {
    if (f["recovered"].get<bool>()) break;
    migrated_before_loss += f["leaves_migrated"].get<std::uint64_t>();
  }
  EXPECT_GT(migrated_before_loss, 0u) << "no leaf migrated before the loss";
}

// A job of sender_probe: `senders` that stream to rank 0, each but the last SIGKILLed in turn
// at a moment of its stream that nothing chooses. The receiver's report, once it has listened
// 2 s after the last kill; an empty object where it gave none.
nlohmann::json kill_senders_in_turn(const std::string& name, int senders) {
  const std::filesystem::path dir = scratch(name);
  const std::string tag = "SHARDCAST_TEST_JOB=" + dir.string();
  std::vector<std::string> argv = {"mpiexec"};
  for (std::string& word : failover_launch(senders + 1)) argv.push_back(std::move(word));
  for (std::string word : {std::string("-n"), std::to_string(senders + 1),
                           std::string(SHARDCAST_SENDER_PROBE), dir.string()}) {
    argv.push_back(std::move(word));
  }
  Process job({.argv = argv,
               .env = {tag},
               .stderr_path = dir / "job.log",
               .pipe_stdout = true});
  const auto pid_of = [&](int rank) -> pid_t {
    std::ifstream in(dir / fmt::format("sender_{}.pid", rank));
    pid_t pid = 0;
    return in >> pid ? pid : 0;
  };
  for (int tries = 0; tries < 3000; ++tries) {
    bool all = true;
    for (int r = 1; r <= senders; ++r) all = all && pid_of(r) > 0;
    if (all) break;
    std::this_thread::sleep_for(10ms);
  }
  std::mt19937 random(std::random_device{}());
  for (int r = 1; r < senders; ++r) {
    std::this_thread::sleep_for(
        std::chrono::microseconds(std::uniform_int_distribution<int>(100'000, 400'000)(random)));
    const pid_t victim = pid_of(r);
    EXPECT_GT(victim, 0) << "sender " << r << " never started";
    if (victim > 0) {
      EXPECT_EQ(kill(victim, SIGKILL), 0);
    }
  }
  std::this_thread::sleep_for(2s);
  std::ofstream(dir / "stop") << "\n";
  const std::string line = job.read_line(60s).value_or("");
  EXPECT_TRUE(job.wait_for(60s));
  for (pid_t pid : tagged_processes(tag)) kill(pid, SIGKILL);
  const nlohmann::json report = nlohmann::json::parse(line, nullptr, false);
  if (!report.is_object()) {
    ADD_FAILURE() << "no report: " << line << shardcast::testing::read_text(dir / "job.log");
    return nlohmann::json::object();
  }
  return report;
}

// Senders SIGKILLed in the middle of their messages, one after another, leave their receiver
// hearing the last sender all the same. Over UCX's shared memory, a sender killed between
// claiming a slot of its receiver's ring and marking it full left the receiver deaf to everyone
// (worker::init_mpi): in a failover job, a master that dropped every worker as silent. The
// ranks run on their own transport settings, as shardcast's do. With shared memory let back in
// (UCX_TLS=posix,sysv,self), this test failed in 8 runs of 10.
TEST(Failover, SendersKilledMidMessageLeaveTheirReceiverHearingTheOthers) {
  constexpr int kSenders = 6;
  for (int job = 0; job < 2; ++job) {
    const nlohmann::json report =
        kill_senders_in_turn(fmt::format("sender_probe_{}", job), kSenders);
    ASSERT_TRUE(report.contains("senders"));
    const nlohmann::json& last = report["senders"][kSenders - 1];
    EXPECT_GT(last["taken"].get<long>(), 0) << report;
    // Heard within the last second, two after the last kill: not cut off at one of them.
    EXPECT_LT(last["silent_s"].get<double>(), 1.0) << report;
  }
}

// A worker SIGSTOPped mid-orbit (sort-last) is dropped at its deadline and the orbit ends on
// the others; resumed, it reads that it was dropped and exits, and so does the job.
TEST(Failover, AStalledWorkerIsDroppedAndExitsWhenItComesBack) {
  const auto expected = single_worker(kLongerOrbit);
  Job job("stalled", 3,
          fmt::format("--batch {} --strategy sort-last --json {}", kLongerOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(5)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[0], SIGSTOP), 0);
  // Resumed while the master still renders (once the master is gone, hydra ends the job and
  // the stopped rank with it).
  ASSERT_TRUE(job.wait_for_log("recovered on 2 workers")) << job.log();
  ASSERT_EQ(kill(workers[0], SIGCONT), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  EXPECT_NE(job.log().find("dropped by the master"), std::string::npos) << job.log();
  EXPECT_EQ(job.process().exit_code(), 3) << job.log();  // a job that lost ranks
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(recovered_frames(frames), 1) << job.log();
  EXPECT_EQ(frames.back()["workers"], 2) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// A worker SIGSTOPped mid-orbit and never resumed, as a hung driver leaves it: the orbit ends on
// the others, every frame exact, and the job still ends within 10 s of its last frame (the
// master ends it through MPI_Abort, and hydra SIGKILLs the stopped rank), with the exit code
// of a job that lost ranks (3) and the log naming the rank.
TEST(Failover, AJobWhoseWorkerStaysStoppedEndsWithItsMaster) {
  const auto expected = single_worker(kOrbit);
  Job job("stays_stopped", 3, fmt::format("--batch {} --json {}", kOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(5)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[1], SIGSTOP), 0);
  ASSERT_TRUE(job.wait_for_frames(36)) << job.log();
  const auto last_frame = std::chrono::steady_clock::now();
  ASSERT_TRUE(job.process().wait_for(60s)) << job.log();
  const double ended_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - last_frame).count();
  EXPECT_LT(ended_s, 10.0) << job.log();
  fmt::print("the job ended {:.2f} s after its last frame\n", ended_s);
  EXPECT_EQ(job.process().exit_code(), 3) << job.log();
  EXPECT_NE(job.log().find("1 worker rank(s) were lost during the job: rank "), std::string::npos)
      << job.log();
  expect_exact(job.frames(), expected);
  EXPECT_TRUE(job.ranks_left().empty());
}

// A driver that hangs the GL thread alone: the worker's main thread is frozen (ptrace's
// PTRACE_INTERRUPT stops one thread, not the process) while its liveness thread goes on
// answering pings. It is never silent, but its main thread stays in one step past the hang
// limit (--worker-hang-limit 1, so 4 deadlines: about 8 s): it is dropped as hung, and the
// orbit ends exact on the others.
TEST(Failover, AWorkerWhoseMainThreadHangsIsDroppedAsHung) {
  const auto expected = single_worker(kOrbit);
  Job job("hung", 3,
          fmt::format("--batch {} --json --worker-timeout 2 --worker-hang-limit 1", kOrbit));
  ASSERT_TRUE(job.wait_for_frames(5)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  const pid_t main_thread = workers[1];  // a process's first thread has its pid as its id
  if (ptrace(PTRACE_SEIZE, main_thread, nullptr, nullptr) != 0) {
    GTEST_SKIP() << "this process may not trace its job's ranks: " << std::strerror(errno);
  }
  ASSERT_EQ(ptrace(PTRACE_INTERRUPT, main_thread, nullptr, nullptr), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  const std::string log = job.log();
  EXPECT_NE(log.find("is lost: it answers pings, but its main thread has been in one step for"),
            std::string::npos)
      << log;
  EXPECT_EQ(log.find("answered no ping"), std::string::npos) << log;
  const std::size_t lost = log.find("is lost: ");
  if (lost != std::string::npos) {
    fmt::print("{}\n", log.substr(log.rfind('\n', lost) + 1,
                                  log.find('\n', lost) - log.rfind('\n', lost) - 1));
  }
  EXPECT_EQ(job.process().exit_code(), 3) << log;
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(frames.back()["workers"], 2) << log;
  EXPECT_TRUE(job.ranks_left().empty());
}

// A worker whose load takes longer than a frame's hang limit, but not its load's (its main
// thread held for 14 s while its liveness thread answers, as a long read and build of a large
// part would): the load is waited for, and the first frame must not take the last answer of
// the load, "working for 14 s", for a frame's step hung past its 8 s. Every worker casts the
// whole orbit.
TEST(Failover, ALoadLongerThanAFramesHangLimitIsNotAHang) {
  const auto expected = single_worker(kOrbit);
  Job job("long_load", 3,
          fmt::format("--batch {} --json --worker-timeout 2 --worker-hang-limit 1", kOrbit));
  ASSERT_TRUE(job.wait_for_log("BSP of 3 cells")) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  const pid_t main_thread = workers[1];
  if (ptrace(PTRACE_SEIZE, main_thread, nullptr, nullptr) != 0) {
    GTEST_SKIP() << "this process may not trace its job's ranks: " << std::strerror(errno);
  }
  ASSERT_EQ(ptrace(PTRACE_INTERRUPT, main_thread, nullptr, nullptr), 0);
  std::this_thread::sleep_for(14s);
  ASSERT_EQ(ptrace(PTRACE_DETACH, main_thread, nullptr, nullptr), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  const std::string log = job.log();
  EXPECT_NE(log.find("past its deadline"), std::string::npos) << "the load was not held\n" << log;
  EXPECT_EQ(log.find("is lost"), std::string::npos) << log;
  EXPECT_EQ(job.process().exit_code(), 0) << log;
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  for (const nlohmann::json& f : frames) EXPECT_EQ(f["workers"], 3) << f["view"];
  EXPECT_TRUE(job.ranks_left().empty());
}

// A worker killed while the cells load (after the BSP, before the first frame): the cluster
// starts on the others.
TEST(Failover, AWorkerKilledAtLoadIsDroppedBeforeTheFirstFrame) {
  const auto expected = single_worker(kOrbit);
  Job job("killed_at_load", 3, fmt::format("--batch {} --json {}", kOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_log("BSP of 3 cells")) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[1], SIGKILL), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  for (const nlohmann::json& f : frames) EXPECT_EQ(f["workers"], 2) << f["view"];
  EXPECT_NE(job.log().find("recovered on 2 workers"), std::string::npos) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// A worker stalled while the cells load: it misses the load's deadline, is dropped, and the
// cluster starts on the others; resumed, it exits.
TEST(Failover, AWorkerStalledAtLoadIsDroppedAndExitsWhenItComesBack) {
  const auto expected = single_worker(kLongerOrbit);
  Job job("stalled_at_load", 3,
          fmt::format("--batch {} --strategy sort-last --json {}", kLongerOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_log("BSP of 3 cells")) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[2], SIGSTOP), 0);
  ASSERT_TRUE(job.wait_for_log("recovered on 2 workers")) << job.log();
  ASSERT_EQ(kill(workers[2], SIGCONT), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  EXPECT_NE(job.log().find("dropped by the master"), std::string::npos) << job.log();
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  for (const nlohmann::json& f : frames) EXPECT_EQ(f["workers"], 2) << f["view"];
  EXPECT_TRUE(job.ranks_left().empty());
}

// A stall shorter than the deadline: the worker is reported late, not dropped, and the orbit
// ends on every worker.
TEST(Failover, AWorkerLateWithinItsDeadlineIsOnlyReported) {
  const auto expected = single_worker(kOrbit);
  // A floor of 4 s: the reply after a 3 s stall comes past half the deadline, within it.
  Job job("late", 3, fmt::format("--batch {} --json --worker-timeout 4", kOrbit));
  ASSERT_TRUE(job.wait_for_frames(5)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[1], SIGSTOP), 0);
  std::this_thread::sleep_for(3s);
  ASSERT_EQ(kill(workers[1], SIGCONT), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  EXPECT_EQ(job.process().exit_code(), 0) << job.log();
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(recovered_frames(frames), 0) << job.log();
  EXPECT_EQ(frames.back()["workers"], 3) << job.log();
  EXPECT_NE(job.log().find("is late: it answered frame"), std::string::npos) << job.log();
  EXPECT_EQ(job.log().find("is lost"), std::string::npos) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// Two workers lost in turn, one killed and one stopped: each loss re-plans over the rest.
TEST(Failover, TwoWorkersLostInTurn) {
  const auto expected = single_worker(kOrbit);
  Job job("two_lost", 4, fmt::format("--batch {} --json {}", kOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(3)) << job.log();
  std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 4u);
  ASSERT_EQ(kill(workers[3], SIGKILL), 0);
  ASSERT_TRUE(job.wait_for_log("recovered on 3 workers")) << job.log();
  ASSERT_TRUE(job.wait_for_frames(job.frames().size() + 3)) << job.log();
  ASSERT_EQ(kill(workers[1], SIGKILL), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  const std::vector<nlohmann::json> frames = job.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(recovered_frames(frames), 2) << job.log();
  EXPECT_EQ(frames.back()["workers"], 2) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// How many workers the bunny needs under a budget of 160 KiB a worker, as a job with one
// worker refuses it saying so (0 where it does not).
int workers_the_bunny_needs(const std::string& scene) {
  const ProcessRun refused = shardcast::testing::run(
      failover_command(1, fmt::format("--batch {} --view 0 --width 32 --height 32 "
                                      "--worker-memory 160KiB",
                                      scene)),
      120s);
  const std::size_t at = refused.err.find("needs at least ");
  EXPECT_NE(at, std::string::npos) << refused.err;
  return at == std::string::npos ? 0 : std::stoi(refused.err.substr(at + 15));
}

// Under a budget that needs every worker, losing one leaves a scene that does not fit: the job
// fails saying how many workers the scene needs, and ends.
TEST(Failover, ASceneTooBigForTheWorkersLeftSaysHowManyItNeeds) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const int needed = workers_the_bunny_needs(scene);
  ASSERT_GT(needed, 1);
  Job job("too_big", needed,
          fmt::format("--batch {} --orbit --width 32 --height 32 --worker-memory 160KiB --json {}",
                      scene, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(3)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), static_cast<std::size_t>(needed));
  ASSERT_EQ(kill(workers[0], SIGKILL), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  EXPECT_NE(job.process().exit_code(), 0);
  EXPECT_NE(job.log().find(fmt::format("needs at least {} workers", needed)), std::string::npos)
      << job.log();
  EXPECT_LT(job.frames().size(), 36u);
  EXPECT_TRUE(job.ranks_left().empty());
}

// The same with the planes moved toward the cost before every frame: a worker killed right
// after a frame is written is lost while the next move loads (when the window asks for one) or
// in the frame after it, and either way the job says how many workers the scene needs and
// ends. (A loss during a move once reloaded the cut before it, which had a cell for the lost
// worker: the survivors read a corrupt setup and aborted, and ranks were left.)
TEST(Failover, AWorkerLostWhileThePlanesMoveIsALossLikeAnyOther) {
  const std::string scene = (kScenesDir / "bunny.ply").string();
  const int needed = workers_the_bunny_needs(scene);
  ASSERT_GT(needed, 1);
  Job job(
      "moving_loss", needed,
      fmt::format("--batch {} --orbit --width 32 --height 32 --worker-memory 160KiB --leaves 1 "
                  "--plane-move-window 1 --plane-move-above 1.0 --plane-move-payback 0 --json {}",
                  scene, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(3)) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), static_cast<std::size_t>(needed));
  ASSERT_EQ(kill(workers.back(), SIGKILL), 0);
  ASSERT_TRUE(job.process().wait_for(300s)) << job.log();
  EXPECT_NE(job.process().exit_code(), 0);
  EXPECT_NE(job.log().find(fmt::format("needs at least {} workers", needed)), std::string::npos)
      << job.log();
  EXPECT_EQ(job.log().find("corrupt"), std::string::npos) << job.log();
  // mpiexec may end before the last survivor does (hydra ends with a rank's SIGPIPE, 141, in
  // some runs): every rank ends by itself within its master-silence limit (10 s).
  const auto give_up = std::chrono::steady_clock::now() + 30s;
  while (!job.ranks_left().empty() && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(100ms);
  }
  EXPECT_TRUE(job.ranks_left().empty());
}

// The service with too few workers left for its scene: every frame is FAILED_PRECONDITION
// saying how many workers it needs, and the server stays up, NOT_SERVING, for GetStatus.
TEST(Failover, TheServiceWithTooFewWorkersLeftRefusesFramesAndStaysUp) {
  const std::filesystem::path root = scratch("failover_too_few_scenes");
  std::filesystem::copy_file(kScenesDir / "bunny.ply", root / "bunny.ply");
  // The service plans for every traversal's map: it says how many workers that takes.
  const std::string service = fmt::format(
      "--listen localhost:0 --scene-root {} --scene bunny.ply --max-side 32 "
      "--worker-memory 160KiB {}",
      root.string(), kTimeout);
  const ProcessRun refused = shardcast::testing::run(failover_command(1, service), 120s);
  const std::size_t needs = refused.err.find("needs at least ");
  ASSERT_NE(needs, std::string::npos) << refused.err;
  const int needed = std::stoi(refused.err.substr(needs + 15));
  Job job("too_few", needed, service);
  const std::optional<int> port_number = job.port();
  ASSERT_TRUE(port_number) << job.log();
  const int port = *port_number;
  const auto client = [&](const std::string& arguments) { return service_client(port, arguments); };
  ASSERT_EQ(client("status --wait 300").exit_code, 0) << job.log();
  ASSERT_EQ(client("render --view 1 --width 32 --height 32").exit_code, 0) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), static_cast<std::size_t>(needed));
  ASSERT_EQ(kill(workers[0], SIGKILL), 0);
  const ProcessRun render = client("render --view 2 --width 32 --height 32");
  EXPECT_NE(render.exit_code, 0);
  EXPECT_NE(render.err.find("FAILED_PRECONDITION"), std::string::npos) << render.err;
  EXPECT_NE(render.err.find(fmt::format("needs at least {} workers", needed)), std::string::npos)
      << render.err;
  const ProcessRun again = client("render --view 3 --width 32 --height 32");
  EXPECT_NE(again.err.find("FAILED_PRECONDITION"), std::string::npos) << again.err;
  const ProcessRun status = client("status");
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_NE(status.out.find("cluster        not serving: after losing 1 worker rank(s)"),
            std::string::npos)
      << status.out;
  EXPECT_NE(client("status --wait 2").exit_code, 0) << "health should be NOT_SERVING";
  const std::vector<pid_t> servers = job.servers();
  ASSERT_EQ(servers.size(), 1u);
  ASSERT_EQ(kill(servers[0], SIGTERM), 0);
  ASSERT_TRUE(job.process().wait_for(60s)) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// A worker SIGSTOPped while the service is idle, when no step watches it: the shutdown on
// SIGTERM finds it (a worker answers the shutdown before it leaves), so the job ends within
// 10 s through MPI_Abort with the exit code of a job that lost ranks, where MPI_Finalize would
// have waited for the stopped rank forever.
TEST(Failover, AWorkerStoppedWhileTheServiceIsIdleDoesNotKeepItFromEnding) {
  Job job("idle_stop", 2, fmt::format("{} {}", bunny_service("failover_idle_stop"), kTimeout));
  const std::optional<int> port = job.port();
  ASSERT_TRUE(port) << job.log();
  ASSERT_EQ(service_client(*port, "status --wait 300").exit_code, 0) << job.log();
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 2u);
  ASSERT_EQ(kill(workers[1], SIGSTOP), 0);
  const std::optional<double> ended_s = job.terminate();
  ASSERT_TRUE(ended_s) << job.log();
  fmt::print("the job ended {:.2f} s after its SIGTERM\n", *ended_s);
  EXPECT_LT(*ended_s, 10.0) << job.log();
  EXPECT_EQ(job.process().exit_code(), 3) << job.log();
  EXPECT_NE(job.log().find("during the shutdown"), std::string::npos) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// The master killed: the workers hear nothing more, take it for gone and exit, and so does
// mpiexec, non-zero.
TEST(Failover, TheMasterKilledEndsEveryRank) {
  Job job("master_killed", 2, fmt::format("--batch {} --json {}", kOrbit, kTimeout));
  ASSERT_TRUE(job.wait_for_frames(2)) << job.log();
  const std::vector<pid_t> servers = job.servers();
  ASSERT_EQ(servers.size(), 1u);
  ASSERT_EQ(kill(servers[0], SIGKILL), 0);
  // The workers' limit is 5 floors of the deadlines (at least 10 s).
  ASSERT_TRUE(job.process().wait_for(90s)) << job.log();
  EXPECT_NE(job.process().exit_code(), 0);
  EXPECT_NE(job.log().find("the master has been silent"), std::string::npos) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// The service under a worker SIGKILLed mid-stream: an Interact client (shardcast bench) sees a
// late frame, never an error; GetStatus names the lost rank; a path the client asks for
// during a loss completes, and --resume renders only the frames missing; frames after the loss
// are exact; SIGTERM ends every rank. (The clients dial 127.0.0.1: a name would take them through
// c-ares, whose resolver leaks a few bytes that LeakSanitizer reports.)
TEST(Failover, TheServiceOutlivesAWorkerAndItsClientsSeeNoError) {
  Job job("service", 3, fmt::format("{} {}", bunny_service("failover_service"), kTimeout));
  const std::optional<int> port_number = job.port();
  ASSERT_TRUE(port_number) << job.log();
  const int port = *port_number;
  const auto client = [&](const std::string& arguments) { return service_client(port, arguments); };
  ASSERT_EQ(client("status --wait 300").exit_code, 0) << job.log();

  Process bench =
      start_stream(port, "--frames 1000000 --seconds 12 --warmup 2 --width 96 --height 96");
  const std::vector<pid_t> workers = job.workers();
  ASSERT_EQ(workers.size(), 3u);
  ASSERT_EQ(kill(workers[1], SIGKILL), 0);
  std::optional<std::string> line = bench.read_line(300s);
  ASSERT_TRUE(line.has_value()) << job.log();
  const nlohmann::json result = nlohmann::json::parse(*line);
  EXPECT_EQ(result["failed_frames"], 0) << *line;
  EXPECT_EQ(result["recovered_frames"], 1) << *line;
  ASSERT_TRUE(bench.wait_for(60s));
  EXPECT_EQ(bench.exit_code(), 0);

  const ProcessRun status = client("status");
  EXPECT_EQ(status.exit_code, 0) << status.err;
  EXPECT_NE(status.out.find("cluster        serving"), std::string::npos) << status.out;
  EXPECT_NE(status.out.find("| lost | - | answered no ping for"), std::string::npos) << status.out;

  // Frames after the loss are the single worker's.
  const auto expected = single_worker(kOrbit);
  const std::filesystem::path out = scratch("failover_service_path");
  const ProcessRun path =
      client(fmt::format("path --orbit --width 96 --height 96 --out {}", out.string()));
  ASSERT_EQ(path.exit_code, 0) << path.err;
  const ProcessRun rendered = client("render --orbit --width 96 --height 96 --json");
  ASSERT_EQ(rendered.exit_code, 0) << rendered.err;
  std::size_t compared = 0;
  for (const nlohmann::json& f : rendered.lines()) {
    const auto want = expected.find(f["view"]);
    ASSERT_NE(want, expected.end());
    EXPECT_EQ(f["primid_digest"], want->second.first) << f["view"];
    ++compared;
  }
  EXPECT_EQ(compared, 36u);
  // --resume renders what is missing only.
  for (const char* view : {"view_04", "view_17", "view_35"}) {
    ASSERT_TRUE(std::filesystem::remove(out / (std::string(view) + ".exr")));
  }
  const ProcessRun resumed =
      client(fmt::format("path --orbit --width 96 --height 96 --resume --out {}", out.string()));
  ASSERT_EQ(resumed.exit_code, 0) << resumed.err;
  EXPECT_NE(resumed.err.find("resuming: 33 of 36 frames"), std::string::npos) << resumed.err;
  EXPECT_NE(resumed.out.find("3 frames written"), std::string::npos) << resumed.out;
  for (const char* view : {"view_04", "view_17", "view_35"}) {
    EXPECT_TRUE(std::filesystem::exists(out / (std::string(view) + ".exr"))) << view;
  }

  const std::vector<pid_t> servers = job.servers();
  ASSERT_EQ(servers.size(), 1u);
  ASSERT_EQ(kill(servers[0], SIGTERM), 0);
  ASSERT_TRUE(job.process().wait_for(60s)) << job.log();
  EXPECT_TRUE(job.ranks_left().empty());
}

// Alive but busy is not lost: a CPU load of three busy processes a core beside a 5-worker
// batch and a 3-worker service, at the default --worker-timeout (2 s), under the sanitizers.
// The kernels' compile, the loads and the frames all run late here; no worker is dropped and
// every frame is exact. In the same run, a worker of the service SIGSTOPped mid-stream is still
// found within 5 s (the silence limit, 2 s, and the pings' period), and the service goes on.
TEST(Failover, UnderACpuLoadNoLiveWorkerIsDroppedAndAStopIsStillFound) {
  const std::string orbit =
      fmt::format("{} --orbit --width 64 --height 64", (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(orbit);
  std::vector<Process> load;
  for (unsigned i = 0; i < 3 * std::max(1u, std::thread::hardware_concurrency()); ++i) {
    load.emplace_back(Process::Spawn{.argv = {"/bin/sh", "-c", "while :; do :; done"}});
  }

  Job service("under_load_service", 3, bunny_service("under_load"));
  Job batch("under_load_batch", 5, fmt::format("--batch {} --json", orbit));
  const std::optional<int> port_number = service.port();
  ASSERT_TRUE(port_number) << service.log();
  const int port = *port_number;
  const auto client = [&](const std::string& arguments) {
    return service_client(port, arguments, 600s);
  };
  ASSERT_EQ(client("status --wait 600").exit_code, 0) << service.log();
  const ProcessRun rendered = client("render --orbit --width 64 --height 64 --json");
  ASSERT_EQ(rendered.exit_code, 0) << rendered.err << service.log();
  std::size_t compared = 0;
  for (const nlohmann::json& f : rendered.lines()) {
    const auto want = expected.find(f["view"]);
    ASSERT_NE(want, expected.end());
    EXPECT_EQ(f["primid_digest"], want->second.first) << f["view"];  // the wire's digest
    ++compared;
  }
  EXPECT_EQ(compared, 36u);
  EXPECT_EQ(service.log().find("is lost"), std::string::npos) << service.log();

  // A stop mid-stream, still under the load.
  Process stream =
      start_stream(port, "--frames 1000000 --seconds 12 --warmup 0 --width 64 --height 64");
  const std::vector<pid_t> workers = service.workers();
  ASSERT_EQ(workers.size(), 3u);
  const auto stopped_at = std::chrono::steady_clock::now();
  ASSERT_EQ(kill(workers[1], SIGSTOP), 0);
  ASSERT_TRUE(service.wait_for_log("is lost: it answered no ping", 60s)) << service.log();
  const double found_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - stopped_at).count();
  EXPECT_LT(found_s, 5.0) << service.log();
  fmt::print("a SIGSTOPped worker under the load was found lost {:.2f} s after the stop\n",
             found_s);
  std::optional<std::string> line = stream.read_line(600s);
  ASSERT_TRUE(line.has_value()) << service.log();
  const nlohmann::json result = nlohmann::json::parse(*line);
  EXPECT_EQ(result["failed_frames"], 0) << *line;
  EXPECT_EQ(result["recovered_frames"], 1) << *line;
  ASSERT_TRUE(stream.wait_for(60s));

  // The batch beside it all: every frame exact, on all 5 workers, nothing recovered.
  ASSERT_TRUE(batch.process().wait_for(600s)) << batch.log();
  EXPECT_EQ(batch.process().exit_code(), 0) << batch.log();
  const std::vector<nlohmann::json> frames = batch.frames();
  expect_exact(frames, expected);
  EXPECT_EQ(recovered_frames(frames), 0) << batch.log();
  for (const nlohmann::json& f : frames) EXPECT_EQ(f["workers"], 5) << f["view"];
  EXPECT_EQ(batch.log().find("is lost"), std::string::npos) << batch.log();
  EXPECT_TRUE(batch.ranks_left().empty());

  // The stopped worker is never resumed: SIGTERM still ends every rank, within 10 s, and the
  // exit code says ranks were lost.
  const std::optional<double> ended_s = service.terminate();
  ASSERT_TRUE(ended_s) << service.log();
  EXPECT_LT(*ended_s, 10.0) << service.log();
  fmt::print("the service with a stopped worker ended {:.2f} s after its SIGTERM\n", *ended_s);
  EXPECT_EQ(service.process().exit_code(), 3) << service.log();
  EXPECT_TRUE(service.ranks_left().empty());
  // Only the stopped rank is lost: one "is lost" line.
  const std::string final_log = service.log();
  EXPECT_EQ(final_log.find("is lost"), final_log.rfind("is lost")) << final_log;
}

}  // namespace
