#pragma once
// The one way the tests run programs. A child runs in a process group of its own, so that
// whatever it starts (mpiexec's proxies and ranks, Xvfb's clients) goes with it: a Process that
// goes out of scope, a failed assertion included, ends its whole group; run() kills the group at
// its timeout, so a hang fails a test and never blocks it. Arguments go to execvp as they are,
// never through a shell.
//
//   const ProcessRun r = run({SHARDCAST_RENDER, "--view", "3", "--json"}, std::chrono::seconds(60));
//   Process server({.argv = {...}, .pipe_stdout = true});  // runs beside the test
//   server.read_line(timeout); server.signal_group(SIGTERM); server.wait_for(timeout);

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <gtest/gtest.h>
#include <iterator>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <thread>
#include <utility>
#include <vector>

namespace shardcast::testing {

class Process {
 public:
  struct Spawn {
    std::vector<std::string> argv = {};
    std::vector<std::string> env = {};       // NAME=VALUE, added to (or replacing) ours
    std::filesystem::path stdout_path = {};  // where stdout goes when not piped; empty: inherit
    std::filesystem::path stderr_path = {};  // where stderr goes when not piped; empty: inherit
    bool pipe_stdout = false;           // read with read_line() or read_all()
    bool pipe_stderr = false;           // read with read_all()
    int extra_fd = -1;                  // inherited by the child as fd 3 (Xvfb -displayfd)
  };

  Process() = default;
  explicit Process(const Spawn& spawn) {
    int out[2] = {-1, -1};
    int err[2] = {-1, -1};
    if (spawn.pipe_stdout && pipe2(out, O_CLOEXEC) != 0) return;
    if (spawn.pipe_stderr && pipe2(err, O_CLOEXEC) != 0) return;
    std::vector<std::string> env = spawn.env;
    pid_ = fork();
    if (pid_ == 0) {
      setpgid(0, 0);
      redirect(spawn.pipe_stdout ? out[1] : -1, spawn.stdout_path, STDOUT_FILENO);
      redirect(spawn.pipe_stderr ? err[1] : -1, spawn.stderr_path, STDERR_FILENO);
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
    if (spawn.pipe_stderr) {
      close(err[1]);
      stderr_fd_ = err[0];
    }
  }
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;
  Process(Process&& other) noexcept { *this = std::move(other); }
  Process& operator=(Process&& other) noexcept {
    std::swap(pid_, other.pid_);
    std::swap(stdout_fd_, other.stdout_fd_);
    std::swap(stderr_fd_, other.stderr_fd_);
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
    if (stderr_fd_ >= 0) close(stderr_fd_);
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
      if (!read_some(stdout_fd_, buffer_)) {
        close(stdout_fd_);
        stdout_fd_ = -1;
        return std::nullopt;
      }
    }
  }

  // Everything the piped stdout and stderr carry until both close (the child and every
  // process of its group that holds them have ended), or false at `deadline`.
  bool read_all(std::chrono::steady_clock::time_point deadline, std::string& out,
                std::string& err) {
    out = std::exchange(buffer_, {});
    for (;;) {
      std::array<pollfd, 2> fds{pollfd{stdout_fd_, POLLIN, 0}, pollfd{stderr_fd_, POLLIN, 0}};
      if (stdout_fd_ < 0 && stderr_fd_ < 0) return true;
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
          deadline - std::chrono::steady_clock::now());
      if (left.count() <= 0) return false;
      if (poll(fds.data(), fds.size(), static_cast<int>(left.count())) <= 0) continue;
      for (auto [fd, text] : {std::pair{&stdout_fd_, &out}, std::pair{&stderr_fd_, &err}}) {
        const pollfd& p = fds[fd == &stdout_fd_ ? 0 : 1];
        if (*fd < 0 || (p.revents & (POLLIN | POLLHUP | POLLERR)) == 0) continue;
        if (!read_some(*fd, *text)) {
          close(*fd);
          *fd = -1;
        }
      }
    }
  }

 private:
  // In the child: `fd` (a pipe's end), else `path`, becomes `target`.
  static void redirect(int fd, const std::filesystem::path& path, int target) {
    if (fd < 0 && !path.empty()) fd = open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) dup2(fd, target);
  }
  // Appends what `fd` has; false at its end.
  static bool read_some(int fd, std::string& text) {
    char chunk[4096];
    const ssize_t n = read(fd, chunk, sizeof(chunk));
    if (n <= 0) return false;
    text.append(chunk, static_cast<std::size_t>(n));
    return true;
  }
  bool reap(int options) {
    int status = 0;
    const pid_t r = waitpid(pid_, &status, options);
    if (r != pid_) return false;
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    return true;
  }

  pid_t pid_ = -1;
  int stdout_fd_ = -1;
  int stderr_fd_ = -1;
  std::optional<int> exit_code_;
  std::string buffer_;
};

// What a program that ran to its end said.
struct ProcessRun {
  int exit_code = -1;      // the code, or 128 + the signal that ended it; -1 if it timed out
  bool timed_out = false;  // killed, with its group, at the timeout
  std::string out;         // stdout
  std::string err;         // stderr
  // stdout's lines as JSON (programs' --json output).
  std::vector<nlohmann::json> lines() const {
    std::vector<nlohmann::json> parsed;
    std::size_t start = 0;
    for (std::size_t end; (end = out.find('\n', start)) != std::string::npos; start = end + 1) {
      if (end > start) parsed.push_back(nlohmann::json::parse(out.substr(start, end - start)));
    }
    return parsed;
  }
};

// Runs `argv` to its end, at most `timeout`; `env` adds NAME=VALUE to the environment.
inline ProcessRun run(std::vector<std::string> argv, std::chrono::seconds timeout,
               std::vector<std::string> env = {}) {
  Process process({.argv = std::move(argv), .env = std::move(env), .pipe_stdout = true,
                   .pipe_stderr = true});
  ProcessRun result;
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  const bool closed = process.read_all(deadline, result.out, result.err);
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
      deadline - std::chrono::steady_clock::now());
  if (!closed || !process.wait_for(std::max(left, std::chrono::milliseconds(0)))) {
    result.timed_out = true;
    return result;  // the Process's end takes its group down
  }
  result.exit_code = process.exit_code().value_or(-1);
  return result;
}

// The words of `command`, split at spaces: for the tests' command lines, whose arguments (paths
// under the build and temporary folders) hold none.
inline std::vector<std::string> words(std::string_view command) {
  std::vector<std::string> out;
  for (std::size_t at = 0; at < command.size();) {
    const std::size_t end = std::min(command.find(' ', at), command.size());
    if (end > at) out.emplace_back(command.substr(at, end - at));
    at = end + 1;
  }
  return out;
}

inline std::string read_text(const std::filesystem::path& path) {
  std::ifstream in(path);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// The scratch folders this process made. They go when it ends with every test passed, and stay,
// named on stderr, after a failure, for whoever looks into it. (gtest's UnitTest is made before
// main, so it outlives this.)
class ScratchFolders {
 public:
  static ScratchFolders& of_this_process() {
    static ScratchFolders folders;
    return folders;
  }
  void add(const std::filesystem::path& dir) {
    if (std::find(dirs_.begin(), dirs_.end(), dir) == dirs_.end()) dirs_.push_back(dir);
  }
  ~ScratchFolders() {
    const bool passed = ::testing::UnitTest::GetInstance()->Passed();
    for (const std::filesystem::path& dir : dirs_) {
      std::error_code ec;
      if (passed) {
        std::filesystem::remove_all(dir, ec);
      } else {
        std::fprintf(stderr, "kept the failed test's folder %s\n", dir.c_str());
      }
    }
  }

 private:
  ScratchFolders() = default;
  std::vector<std::filesystem::path> dirs_;
};

// An empty folder of this process's own under the temporary directory.
inline std::filesystem::path scratch(const std::string& name) {
  const std::filesystem::path dir =
      std::filesystem::temp_directory_path() /
      ("shardcast_test_" + std::to_string(getpid()) + "_" + name);
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  ScratchFolders::of_this_process().add(dir);
  return dir;
}

// The processes whose environment holds `tag` (every rank of a job started with it).
inline std::vector<pid_t> tagged_processes(const std::string& tag) {
  std::vector<pid_t> out;
  for (const auto& entry : std::filesystem::directory_iterator("/proc")) {
    const std::string name = entry.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream environ(entry.path() / "environ", std::ios::binary);
    std::string variable;
    while (std::getline(environ, variable, '\0')) {
      if (variable == tag) {
        out.push_back(std::stoi(name));
        break;
      }
    }
  }
  return out;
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
