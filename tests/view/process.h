#pragma once
// Child processes for the viewer's end-to-end test: each in a process group of its own, so that
// a failed assertion anywhere still takes down everything it started (Xvfb, mpiexec with its
// proxies and ranks, the viewer) when the Process goes out of scope.

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace shardcast::testing {

class Process {
 public:
  struct Spawn {
    std::vector<std::string> argv;
    std::vector<std::string> env;       // NAME=VALUE, added to (or replacing) ours
    std::filesystem::path stderr_path;  // empty: inherit
    bool pipe_stdout = false;           // read with read_line()
    int extra_fd = -1;                  // inherited by the child as fd 3 (Xvfb -displayfd)
  };

  Process() = default;
  explicit Process(const Spawn& spawn) {
    int out[2] = {-1, -1};
    if (spawn.pipe_stdout && pipe2(out, O_CLOEXEC) != 0) return;
    std::vector<std::string> env = spawn.env;
    pid_ = fork();
    if (pid_ == 0) {
      setpgid(0, 0);
      if (spawn.pipe_stdout) dup2(out[1], STDOUT_FILENO);
      if (!spawn.stderr_path.empty()) {
        const int err = open(spawn.stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
        if (err >= 0) dup2(err, STDERR_FILENO);
      }
      // dup2 clears close-on-exec, except when the descriptor is 3 already.
      if (spawn.extra_fd == 3) fcntl(3, F_SETFD, 0);
      if (spawn.extra_fd >= 0) dup2(spawn.extra_fd, 3);
      for (std::string& e : env) putenv(e.data());
      std::vector<char*> argv;
      for (const std::string& a : spawn.argv) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      execvp(argv[0], argv.data());
      _exit(127);
    }
    // Set here too, so that killpg works even if the child has not run setpgid yet.
    if (pid_ > 0) setpgid(pid_, pid_);
    if (spawn.pipe_stdout) {
      close(out[1]);
      stdout_fd_ = out[0];
    }
  }
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;
  Process(Process&& other) noexcept { *this = std::move(other); }
  Process& operator=(Process&& other) noexcept {
    std::swap(pid_, other.pid_);
    std::swap(stdout_fd_, other.stdout_fd_);
    std::swap(exit_code_, other.exit_code_);
    std::swap(buffer_, other.buffer_);
    return *this;
  }
  ~Process() {
    if (running()) {
      killpg(pid_, SIGTERM);
      if (!wait_for(std::chrono::seconds(5))) {
        killpg(pid_, SIGKILL);
        wait_for(std::chrono::seconds(5));
      }
    }
    // The group may outlive its leader (a rank that ignored the leader's end): no strays.
    if (pid_ > 0) killpg(pid_, SIGKILL);
    if (stdout_fd_ >= 0) close(stdout_fd_);
  }

  pid_t pid() const { return pid_; }
  bool started() const { return pid_ > 0; }
  bool running() {
    if (pid_ <= 0 || exit_code_) return false;
    return !reap(WNOHANG);
  }
  void signal_group(int sig) const {
    if (pid_ > 0) killpg(pid_, sig);
  }
  // Waits for the exit; false on timeout.
  bool wait_for(std::chrono::milliseconds timeout) {
    const auto give_up = std::chrono::steady_clock::now() + timeout;
    while (running()) {
      if (std::chrono::steady_clock::now() >= give_up) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return true;
  }
  // The exit status once exited: the code, or 128 + the signal that ended it.
  std::optional<int> exit_code() const { return exit_code_; }

  // The next line of the child's stdout (without the newline), or nothing at the timeout or
  // when its stdout closed.
  std::optional<std::string> read_line(std::chrono::milliseconds timeout) {
    const auto give_up = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      if (const auto newline = buffer_.find('\n'); newline != std::string::npos) {
        std::string line = buffer_.substr(0, newline);
        buffer_.erase(0, newline + 1);
        return line;
      }
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          give_up - std::chrono::steady_clock::now());
      if (stdout_fd_ < 0 || left.count() <= 0) return std::nullopt;
      pollfd p{stdout_fd_, POLLIN, 0};
      if (poll(&p, 1, static_cast<int>(left.count())) <= 0) continue;
      char chunk[4096];
      const ssize_t n = read(stdout_fd_, chunk, sizeof(chunk));
      if (n <= 0) {
        close(stdout_fd_);
        stdout_fd_ = -1;
        return std::nullopt;
      }
      buffer_.append(chunk, static_cast<std::size_t>(n));
    }
  }

 private:
  bool reap(int options) {
    int status = 0;
    const pid_t r = waitpid(pid_, &status, options);
    if (r != pid_) return false;
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    return true;
  }

  pid_t pid_ = -1;
  int stdout_fd_ = -1;
  std::optional<int> exit_code_;
  std::string buffer_;
};

inline std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// The processes below `root` (children, grandchildren...) whose executable is `exe`.
inline std::vector<pid_t> descendants_running(pid_t root, const std::filesystem::path& exe) {
  std::vector<std::pair<pid_t, pid_t>> parent_of;  // (pid, ppid)
  for (const auto& entry : std::filesystem::directory_iterator("/proc")) {
    const std::string name = entry.path().filename().string();
    if (name.empty() || name.find_first_not_of("0123456789") != std::string::npos) continue;
    const std::string stat = read_text(entry.path() / "stat");
    // pid (comm) state ppid ...: comm may hold spaces, so parse after the last ')'.
    const auto close = stat.rfind(')');
    if (close == std::string::npos) continue;
    int ppid = 0;
    char state = 0;
    if (std::sscanf(stat.c_str() + close + 1, " %c %d", &state, &ppid) != 2) continue;
    if (state == 'Z') continue;
    parent_of.emplace_back(std::stoi(name), ppid);
  }
  std::vector<pid_t> tree = {root};
  for (bool grew = true; grew;) {
    grew = false;
    for (const auto& [pid, ppid] : parent_of) {
      if (std::find(tree.begin(), tree.end(), ppid) != tree.end() &&
          std::find(tree.begin(), tree.end(), pid) == tree.end()) {
        tree.push_back(pid);
        grew = true;
      }
    }
  }
  std::vector<pid_t> found;
  std::error_code error;
  const std::filesystem::path want = std::filesystem::weakly_canonical(exe, error);
  for (pid_t pid : tree) {
    const auto link = std::filesystem::read_symlink(
        std::filesystem::path("/proc") / std::to_string(pid) / "exe", error);
    if (!error && link == want) found.push_back(pid);
  }
  return found;
}

}  // namespace shardcast::testing
