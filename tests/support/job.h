#pragma once
// Shell commands for the end-to-end tests, with a wall-clock limit (coreutils timeout: a hang
// fails the test, never blocks it), their stdout, stderr and exit code, and scratch folders.

#include <fmt/format.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "tests/support/run_command.h"

namespace shardcast::testing {

struct JobRun {
  int exit_code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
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

// An empty folder of this process's own under the temporary directory.
inline std::filesystem::path scratch(const std::string& name) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    fmt::format("shardcast_test_{}_{}", getpid(), name);
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

inline JobRun shell(const std::string& command, int timeout_s) {
  static int counter = 0;
  const std::filesystem::path err = scratch("stderr") / fmt::format("{}.txt", counter++);
  const std::string line =
      fmt::format("timeout -k 10 {} {} 2>{}", timeout_s, command, err.string());
  const CommandOutput output = run_command(line);
  JobRun result;
  result.exit_code = output.exit_code;
  result.out = output.out;
  std::ifstream in(err);
  result.err.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  return result;
}

}  // namespace shardcast::testing
