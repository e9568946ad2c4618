#pragma once
// Runs a shell command for the end-to-end tests: its stdout and exit code.

#include <sys/wait.h>

#include <cstdio>
#include <string>

namespace shardcast::testing {

struct CommandOutput {
  int exit_code = -1;  // -1: it did not exit normally
  std::string out;     // stdout
};

inline CommandOutput run_command(const std::string& command) {
  CommandOutput result;
  FILE* pipe = popen(command.c_str(), "r");
  if (pipe == nullptr) return result;
  char buffer[4096];
  for (std::size_t n; (n = std::fread(buffer, 1, sizeof(buffer), pipe)) > 0;) {
    result.out.append(buffer, n);
  }
  const int status = pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

}  // namespace shardcast::testing
