// Ranks on separate hosts: the cluster across network namespaces this test makes itself, so
// that the ranks talk TCP between "hosts" that share nothing but a bridge, launched from a
// hostfile as a user would write one. Hydra enters a namespace where it would ssh to a host
// (netns_launcher.sh); UCX is held to TCP on each namespace's eth0 (UCX_TLS, UCX_NET_DEVICES),
// the README's settings for a cluster on Ethernet, as UCX would otherwise use shared memory
// between processes of one machine whatever their namespaces. Skips, saying why, where
// namespaces cannot be made (not root, no CAP_NET_ADMIN, no `ip`); removes every namespace and
// link it made, also when an assertion fails.
#include <fmt/format.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <sstream>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "tests/cluster/single_worker.h"
#include "tests/support/process.h"

namespace {

using shardcast::testing::Process;
using shardcast::testing::ProcessRun;
using shardcast::testing::run;
using shardcast::testing::scratch;
using shardcast::testing::single_worker;
using shardcast::testing::words;
using namespace std::chrono_literals;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

// Hosts made of network namespaces: host i is namespace names[i], with eth0 at 10.X.Y.(i + 2)
// on a bridge (10.X.Y.1) in a namespace of its own, the hub, where mpiexec runs
// (`hub_command`) and makes its own connections. No link the test makes is ever in this
// machine's namespace: MPI_Init of every other test's ranks lists the machine's network
// devices, and one that a multi-host test removed in the meantime failed it ("init_worker No
// such device", seen in a suite run). Names carry the test's pid, so that two runs of the test
// do not meet.
class NamespaceHosts {
 public:
  // nullopt, with the reason in `why_not`, where this machine does not let us make them.
  static std::optional<NamespaceHosts> make(int count, std::string& why_not) {
    remove_strays();
    NamespaceHosts hosts;
    const int id = static_cast<int>(getpid() % 100000);
    hosts.hub_ = fmt::format("sch{}-0", id);
    hosts.bridge_ = fmt::format("scb{}", id);
    hosts.subnet_ = fmt::format("10.231.{}", id % 250);
    if (!hosts.ip(fmt::format("netns add {}", hosts.hub_), why_not)) return std::nullopt;
    hosts.made_hub_ = true;
    const std::string in_hub = fmt::format("-n {} ", hosts.hub_);
    if (!hosts.ip(in_hub + fmt::format("link add {} type bridge", hosts.bridge_), why_not) ||
        !hosts.ip(in_hub + fmt::format("addr add {}.1/24 dev {}", hosts.subnet_, hosts.bridge_),
                  why_not) ||
        !hosts.ip(in_hub + fmt::format("link set {} up", hosts.bridge_), why_not) ||
        !hosts.ip(in_hub + "link set lo up", why_not)) {
      return std::nullopt;
    }
    for (int i = 0; i < count; ++i) {
      const std::string name = fmt::format("sch{}-{}", id, i + 1);
      const std::string veth = fmt::format("scv{}-{}", id, i + 1);
      if (!hosts.ip(fmt::format("netns add {}", name), why_not)) return std::nullopt;
      hosts.names_.push_back(name);
      if (!hosts.ip(
              in_hub + fmt::format("link add {} type veth peer name eth0 netns {}", veth, name),
              why_not) ||
          !hosts.ip(in_hub + fmt::format("link set {} master {} up", veth, hosts.bridge_),
                    why_not) ||
          !hosts.ip(fmt::format("-n {} addr add {}.{}/24 dev eth0", name, hosts.subnet_, i + 2),
                    why_not) ||
          !hosts.ip(fmt::format("-n {} link set eth0 up", name), why_not) ||
          !hosts.ip(fmt::format("-n {} link set lo up", name), why_not)) {
        return std::nullopt;
      }
    }
    return hosts;
  }

  NamespaceHosts(NamespaceHosts&& other) noexcept
      : hub_(std::move(other.hub_)),
        bridge_(std::move(other.bridge_)),
        subnet_(std::move(other.subnet_)),
        names_(std::move(other.names_)),
        made_hub_(std::exchange(other.made_hub_, false)) {
    other.names_.clear();
  }
  NamespaceHosts& operator=(NamespaceHosts&&) = delete;
  ~NamespaceHosts() { remove(); }

  const std::vector<std::string>& names() const { return names_; }
  const std::string& bridge() const { return bridge_; }
  // `command` run in the hub, where the bridge is.
  std::string hub_command(const std::string& command) const {
    return fmt::format("ip netns exec {} {}", hub_, command);
  }
  // Every namespace this made, removed (their links go with them); the names it used, the
  // links' too, to check that they are gone.
  std::vector<std::string> remove() {
    std::vector<std::string> made = names_;
    std::string ignored;
    for (const std::string& name : names_) ip(fmt::format("netns del {}", name), ignored);
    if (made_hub_) {
      ip(fmt::format("netns del {}", hub_), ignored);
      made.push_back(hub_);
      made.push_back(bridge_);
    }
    names_.clear();
    made_hub_ = false;
    return made;
  }

 private:
  NamespaceHosts() = default;

  // What a run killed before its destructor (ctest's timeout) left: the namespaces and bridge
  // of a test pid that no longer runs.
  static void remove_strays() {
    const std::string netns = run({"ip", "netns", "list"}, 30s).out;
    std::set<int> dead;
    std::istringstream lines(netns);
    for (std::string line; std::getline(lines, line);) {
      int pid = 0;
      int host = 0;
      if (std::sscanf(line.c_str(), "sch%d-%d", &pid, &host) != 2 || pid == getpid() % 100000) {
        continue;
      }
      // A pid this test took modulo 100000 may be some other process's now: leave those.
      if (kill(pid, 0) != 0 && errno == ESRCH) {
        std::string ignored;
        ip(fmt::format("netns del {}", line.substr(0, line.find(' '))), ignored);
        dead.insert(pid);
      }
    }
    // A run from before the hub kept its bridge in this machine's namespace.
    std::string ignored;
    for (int pid : dead) ip(fmt::format("link del scb{}", pid), ignored);
  }

  static bool ip(const std::string& arguments, std::string& error) {
    std::vector<std::string> argv = {"ip"};
    for (std::string& word : words(arguments)) argv.push_back(std::move(word));
    const ProcessRun r = run(argv, 30s);
    if (r.exit_code == 0) return true;
    error = fmt::format("`ip {}` failed ({}): {}", arguments, r.exit_code, r.err);
    return false;
  }

  std::string hub_;
  std::string bridge_;
  std::string subnet_;
  std::vector<std::string> names_;
  bool made_hub_ = false;
};

// Whether any network namespace or link is still called one of `names`.
bool any_left(const std::vector<std::string>& names) {
  const std::string netns = run({"ip", "netns", "list"}, 30s).out;
  const std::string links = run({"ip", "-o", "link", "show"}, 30s).out;
  for (const std::string& name : names) {
    const std::string word = name + " ";
    if (netns.find(word) != std::string::npos || netns.find(name + "\n") != std::string::npos ||
        links.find(" " + name + ":") != std::string::npos ||
        links.find(" " + name + "@") != std::string::npos) {
      return true;
    }
  }
  return false;
}

TEST(MultiHost, FramesAcrossHostsOverTcpEqualOneWorkersAndEveryRunEnds) {
  std::string why_not;
  std::optional<NamespaceHosts> hosts = NamespaceHosts::make(3, why_not);
  if (!hosts) GTEST_SKIP() << "no network namespaces can be made here: " << why_not;

  const std::filesystem::path dir = scratch("multi_host");
  // The hostfile as a user writes one: the master and a worker on the first host, two workers
  // on the second, one on the third.
  const std::filesystem::path hostfile = dir / "hosts";
  std::ofstream(hostfile) << fmt::format("{}:2\n{}:2\n{}:1\n", hosts->names()[0], hosts->names()[1],
                                         hosts->names()[2]);
  const std::filesystem::path launches = dir / "launches";
  std::filesystem::remove(launches);

  const std::string cameras =
      fmt::format("{} --view 20 --width 64 --height 64", (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(cameras);
  ASSERT_EQ(expected.size(), 1u);

  // The README's launch across hosts, with the namespaces' launcher for ssh.
  std::vector<std::string> argv = words(hosts->hub_command(fmt::format(
      "mpiexec -launcher ssh -launcher-exec {} -iface {} -f {} -genv UCX_TLS tcp,self "
      "-genv UCX_NET_DEVICES eth0 -n 1 {} --batch {} --strategy passing,sort-last --json "
      ": -n 4 {}",
      SHARDCAST_NETNS_LAUNCHER, hosts->bridge(), hostfile.string(), SHARDCAST_SERVER, cameras,
      SHARDCAST_WORKER)));
  // MPI_Finalize of MPICH 4.0.2 over UCX's TCP hung at the end of about half such jobs
  // (worker/transport.h, end_process): each of these runs must end by itself.
  for (int attempt = 0; attempt < 3; ++attempt) {
    SCOPED_TRACE(fmt::format("run {}", attempt + 1));
    const ProcessRun r =
        run(argv, 180s, {fmt::format("SHARDCAST_NETNS_LOG={}", launches.string())});
    ASSERT_FALSE(r.timed_out) << "the job did not end\n" << r.err;
    ASSERT_EQ(r.exit_code, 0) << r.err;
    int frames = 0;
    for (const nlohmann::json& line : r.lines()) {
      if (!line.contains("view")) continue;
      ++frames;
      EXPECT_EQ(line["workers"], 4);
      const auto& [primid, z] = expected.at(line["view"]);
      EXPECT_EQ(line["primid_digest"], primid) << line["strategy"];
      EXPECT_EQ(line["z_digest"], z) << line["strategy"];
    }
    EXPECT_EQ(frames, 2) << r.out;
  }
  // Hydra entered every host, each once a job.
  std::map<std::string, int> entered;
  std::ifstream log(launches);
  for (std::string host; std::getline(log, host);) ++entered[host];
  for (const std::string& name : hosts->names()) EXPECT_EQ(entered[name], 3) << name;

  const std::vector<std::string> made = hosts->remove();
  EXPECT_FALSE(any_left(made)) << "a namespace or link the test made is still there";
}

// The failover launch across hosts: the master on a host of its own, a worker on each of three
// others, ranks over TCP, -disable-auto-cleanup. A worker SIGSTOPped mid-orbit and never
// resumed is dropped, the orbit ends exact on the other two, and the job still ends within 10 s
// of its last frame with the exit code of a job that lost ranks (3): the master ends it
// through MPI_Abort, and every host's proxy SIGKILLs its ranks. Then the same for the service
// on SIGTERM. No rank of either is left.
TEST(MultiHost, AWorkerStoppedOnAnotherHostEndsWithItsJob) {
  std::string why_not;
  std::optional<NamespaceHosts> hosts = NamespaceHosts::make(4, why_not);
  if (!hosts) GTEST_SKIP() << "no network namespaces can be made here: " << why_not;
  const std::filesystem::path dir = scratch("multi_host_stopped");
  const std::filesystem::path hostfile = dir / "hosts";
  {
    std::ofstream out(hostfile);
    for (const std::string& name : hosts->names()) out << name << ":1\n";
  }
  // Frames large enough that the orbit still has seconds to go when the first is in (at 48^2 a
  // 3-worker orbit took 0.6 s: the stop came after its last frame once in a suite run).
  const std::string orbit =
      fmt::format("{} --orbit --width 96 --height 96", (kScenesDir / "bunny.ply").string());
  const auto expected = single_worker(orbit);
  const auto launch = [&](const std::string& tag, const std::string& master_arguments) {
    return words(hosts->hub_command(
        fmt::format("mpiexec -launcher ssh -launcher-exec {} -iface {} -f {} -disable-auto-cleanup "
                    "-genv UCX_TLS tcp,self -genv UCX_NET_DEVICES eth0 -genv {} -n 1 {} {} "
                    "--worker-timeout 3 : -n 3 {}",
                    SHARDCAST_NETNS_LAUNCHER, hosts->bridge(), hostfile.string(), tag,
                    SHARDCAST_SERVER, master_arguments, SHARDCAST_WORKER)));
  };
  const auto workers_of = [](const Process& job) {
    return shardcast::testing::descendants_running(job.pid(), SHARDCAST_WORKER);
  };
  const auto frames_in = [](const std::filesystem::path& file) {
    std::vector<nlohmann::json> out;
    std::istringstream lines(shardcast::testing::read_text(file));
    for (std::string line; std::getline(lines, line);) {
      nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
      if (j.is_object() && j.contains("view")) out.push_back(std::move(j));
    }
    return out;
  };
  // Whether `job` ends within 10 s from now (`after` names now), with the exit code of a job
  // that lost ranks.
  const auto ends_within_10s = [](Process& job, std::string_view after) {
    const auto start = std::chrono::steady_clock::now();
    if (!job.wait_for(60s)) return false;
    const double ended_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    fmt::print("across hosts, the job ended {:.2f} s after {}, exit code {}\n", ended_s, after,
               job.exit_code().value_or(-1));
    EXPECT_LT(ended_s, 10.0);
    EXPECT_EQ(job.exit_code(), 3);
    return true;
  };
  // Every process of the tagged job gone, allowing 2 s for ranks hydra killed to tear down.
  const auto none_left = [](const std::string& tag) {
    for (int tries = 0; tries < 40; ++tries) {
      if (shardcast::testing::tagged_processes(tag).empty()) return true;
      std::this_thread::sleep_for(50ms);
    }
    return false;
  };

  {  // The batch.
    SCOPED_TRACE("batch");
    const std::string tag = fmt::format("SHARDCAST_TEST_JOB={}", (dir / "batch").string());
    Process job({.argv = launch(tag, fmt::format("--batch {} --json", orbit)),
                 .env = {tag},
                 .stdout_path = dir / "batch.json",
                 .stderr_path = dir / "batch.log"});
    const auto log = [&] { return shardcast::testing::read_text(dir / "batch.log"); };
    const auto give_up = std::chrono::steady_clock::now() + 300s;
    // The workers found while the job loads, so that the stop follows the first frame at once.
    std::vector<pid_t> workers;
    while (frames_in(dir / "batch.json").empty() && job.running() &&
           std::chrono::steady_clock::now() < give_up) {
      if (workers.size() < 3) workers = workers_of(job);
      std::this_thread::sleep_for(10ms);
    }
    ASSERT_EQ(workers.size(), 3u) << log();
    ASSERT_EQ(kill(workers[1], SIGSTOP), 0);
    ASSERT_LT(frames_in(dir / "batch.json").size(), 36u) << "the orbit ended before the stop";
    while (frames_in(dir / "batch.json").size() < 36 && job.running() &&
           std::chrono::steady_clock::now() < give_up) {
      std::this_thread::sleep_for(20ms);
    }
    ASSERT_TRUE(ends_within_10s(job, "its last frame")) << log();
    EXPECT_NE(log().find("1 worker rank(s) were lost during the job: rank "), std::string::npos)
        << log();
    const std::vector<nlohmann::json> frames = frames_in(dir / "batch.json");
    ASSERT_EQ(frames.size(), 36u) << log();
    for (const nlohmann::json& f : frames) {
      const auto& [primid, z] = expected.at(f["view"]);
      EXPECT_EQ(f["primid_digest"], primid) << f["view"];
      EXPECT_EQ(f["z_digest"], z) << f["view"];
    }
    EXPECT_EQ(frames.back()["workers"], 2);
    EXPECT_TRUE(none_left(tag)) << "a rank of the batch is still running";
    for (pid_t pid : shardcast::testing::tagged_processes(tag)) kill(pid, SIGKILL);
  }

  {  // The service, on SIGTERM.
    SCOPED_TRACE("service");
    const std::filesystem::path root = dir / "scenes";
    std::filesystem::create_directories(root);
    std::filesystem::copy_file(kScenesDir / "bunny.ply", root / "bunny.ply");
    const std::string tag = fmt::format("SHARDCAST_TEST_JOB={}", (dir / "service").string());
    Process job({.argv = launch(tag, fmt::format("--listen localhost:0 --scene-root {} --scene "
                                                 "bunny.ply",
                                                 root.string())),
                 .env = {tag},
                 .stderr_path = dir / "service.log"});
    const auto log = [&] { return shardcast::testing::read_text(dir / "service.log"); };
    const auto give_up = std::chrono::steady_clock::now() + 300s;
    while (log().find("(port ") == std::string::npos && job.running() &&
           std::chrono::steady_clock::now() < give_up) {
      std::this_thread::sleep_for(20ms);
    }
    const std::string text = log();
    ASSERT_NE(text.find("(port "), std::string::npos) << text;
    const int port = std::stoi(text.substr(text.find("(port ") + 6));
    // The client dials the master inside the master's host.
    const auto client = [&](const std::string& arguments) {
      return run(words(fmt::format("ip netns exec {} {} --server 127.0.0.1:{} {}",
                                   hosts->names()[0], SHARDCAST_CLIENT, port, arguments)),
                 300s);
    };
    ASSERT_EQ(client("status --wait 300").exit_code, 0) << log();
    ASSERT_EQ(client("render --view 3 --width 96 --height 96").exit_code, 0) << log();
    const std::vector<pid_t> workers = workers_of(job);
    ASSERT_EQ(workers.size(), 3u) << log();
    ASSERT_EQ(kill(workers[2], SIGSTOP), 0);
    const ProcessRun after = client("render --view 4 --width 96 --height 96 --json");
    ASSERT_EQ(after.exit_code, 0) << after.err << log();
    ASSERT_FALSE(after.lines().empty());
    EXPECT_EQ(after.lines().front()["primid_digest"], expected.at("view_04").first);
    EXPECT_NE(log().find("is lost: it answered no ping"), std::string::npos) << log();
    const std::vector<pid_t> servers =
        shardcast::testing::descendants_running(job.pid(), SHARDCAST_SERVER);
    ASSERT_EQ(servers.size(), 1u);
    ASSERT_EQ(kill(servers[0], SIGTERM), 0);
    ASSERT_TRUE(ends_within_10s(job, "its SIGTERM")) << log();
    EXPECT_TRUE(none_left(tag)) << "a rank of the service is still running";
    for (pid_t pid : shardcast::testing::tagged_processes(tag)) kill(pid, SIGKILL);
  }

  const std::vector<std::string> made = hosts->remove();
  EXPECT_FALSE(any_left(made)) << "a namespace or link the test made is still there";
}

}  // namespace
