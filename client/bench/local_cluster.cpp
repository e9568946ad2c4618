#include "client/bench/local_cluster.h"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <fstream>
#include <iterator>
#include <thread>

extern char** environ;

namespace shardcast::bench {
namespace {

using Clock = std::chrono::steady_clock;

// Waits for `pid` to exit, up to `timeout`; true once it has (and is reaped).
bool wait_for_exit(pid_t pid, std::chrono::milliseconds timeout) {
  const Clock::time_point deadline = Clock::now() + timeout;
  while (Clock::now() < deadline) {
    int status = 0;
    const pid_t done = waitpid(pid, &status, WNOHANG);
    if (done == pid || (done < 0 && errno == ECHILD)) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  return false;
}

}  // namespace

LocalCluster::LocalCluster(ClusterLaunch launch, pid_t mpiexec)
    : launch_(std::move(launch)), mpiexec_(mpiexec) {}

LocalCluster::~LocalCluster() { stop(); }

std::string LocalCluster::log_tail() const {
  std::ifstream in(launch_.run_dir / "server.log");
  std::string log{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
  constexpr std::size_t kTail = 2000;
  return log.size() > kTail ? log.substr(log.size() - kTail) : log;
}

absl::StatusOr<std::unique_ptr<LocalCluster>> LocalCluster::start(const ClusterLaunch& launch) {
  std::error_code ec;
  std::filesystem::create_directories(launch.run_dir, ec);
  const std::filesystem::path port_file = launch.run_dir / "port";
  std::filesystem::remove(port_file, ec);
  std::vector<std::string> args = {launch.mpiexec.string(), "-n", "1", launch.server.string(),
                                   "--listen", "127.0.0.1:0", "--port-file", port_file.string(),
                                   "--scene-root", launch.scene_root.string(), "--scene",
                                   launch.scene, "--max-side", "1024"};
  args.insert(args.end(), launch.server_flags.begin(), launch.server_flags.end());
  args.insert(args.end(), {":", "-n", std::to_string(launch.workers), launch.worker.string()});
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);

  posix_spawn_file_actions_t files;
  posix_spawn_file_actions_init(&files);
  const std::string log = (launch.run_dir / "server.log").string();
  posix_spawn_file_actions_addopen(&files, STDOUT_FILENO, log.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_adddup2(&files, STDOUT_FILENO, STDERR_FILENO);
  posix_spawn_file_actions_addopen(&files, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
  // A process group of its own: a cluster that will not stop is killed whole.
  posix_spawnattr_t attributes;
  posix_spawnattr_init(&attributes);
  posix_spawnattr_setflags(&attributes, POSIX_SPAWN_SETPGROUP);
  posix_spawnattr_setpgroup(&attributes, 0);
  pid_t pid = -1;
  const int spawned = posix_spawnp(&pid, argv[0], &files, &attributes, argv.data(), environ);
  posix_spawn_file_actions_destroy(&files);
  posix_spawnattr_destroy(&attributes);
  if (spawned != 0) {
    return absl::UnavailableError(fmt::format("cannot run {}: {}", args[0], std::strerror(spawned)));
  }
  spdlog::info("cluster: {} workers on {} ({})", launch.workers, launch.scene,
               fmt::join(launch.server_flags, " "));
  // From here the object owns the processes: every return below stops them.
  std::unique_ptr<LocalCluster> cluster(new LocalCluster(launch, pid));

  // The port file appears once the server listens; health turns SERVING once the workers load.
  const Clock::time_point deadline = Clock::now() + launch.load_timeout;
  int port = 0;
  while (port == 0 && Clock::now() < deadline) {
    int status = 0;
    if (waitpid(pid, &status, WNOHANG) == pid) {
      cluster->mpiexec_ = -1;
      std::ifstream in(log);
      return absl::UnavailableError(fmt::format(
          "the cluster exited before serving; its log:\n{}",
          std::string{std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()}));
    }
    std::ifstream(port_file) >> port;
    if (port == 0) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  if (port == 0) {
    return absl::UnavailableError(
        fmt::format("the server wrote no port in {} s; its log:\n{}",
                    launch.load_timeout.count(), cluster->log_tail()));
  }
  client::ConnectOptions options;
  options.server = fmt::format("127.0.0.1:{}", port);
  absl::StatusOr<client::Connection> connection = client::Connection::open(options);
  if (!connection.ok()) return connection.status();
  cluster->connection_ = *std::move(connection);
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
  if (absl::Status serving = cluster->connection().wait_until_serving(left); !serving.ok()) {
    return absl::UnavailableError(fmt::format("{}; the server's log:\n{}", std::string(serving.message()),
                                              cluster->log_tail()));
  }
  return cluster;
}

void LocalCluster::stop() {
  if (mpiexec_ <= 0) return;
  // The server rank's own process: its command line starts with the server and names this
  // cluster's port file (mpiexec's starts with mpiexec).
  const std::string pattern = fmt::format("^{} .*{}", launch_.server.string(),
                                          (launch_.run_dir / "port").string());
  const std::string command = fmt::format("pkill -TERM -f '{}' >/dev/null 2>&1", pattern);
  if (std::system(command.c_str()) != 0) spdlog::warn("cluster: no server process to stop");
  if (!wait_for_exit(mpiexec_, std::chrono::seconds(60))) {
    spdlog::warn("cluster: mpiexec did not end 60 s after SIGTERM; killing its process group");
    killpg(mpiexec_, SIGKILL);
    wait_for_exit(mpiexec_, std::chrono::seconds(10));
  }
  mpiexec_ = -1;
}

}  // namespace shardcast::bench
