#pragma once
// The one way the tests write mpiexec's command line for a cluster of the built programs: the
// server (SHARDCAST_SERVER, which the test target defines with SHARDCAST_WORKER) as rank 0 and
// the workers after it, as the README launches them.

#include <string>
#include <utility>
#include <vector>

#if !defined(SHARDCAST_SERVER) || !defined(SHARDCAST_WORKER)
#error "tests/support/mpiexec.h needs SHARDCAST_SERVER and SHARDCAST_WORKER (the programs' paths)"
#endif

namespace shardcast::testing {

// mpiexec [launch...] -n 1 SERVER server_args... : -n WORKERS WORKER; with no workers, the
// server alone. `launch` holds mpiexec's own options (-launcher fork, -hosts ...).
inline std::vector<std::string> mpiexec_line(std::vector<std::string> server_args, int workers,
                                             std::vector<std::string> launch = {}) {
  std::vector<std::string> argv = {"mpiexec"};
  for (std::string& word : launch) argv.push_back(std::move(word));
  for (const char* word : {"-n", "1", SHARDCAST_SERVER}) argv.emplace_back(word);
  for (std::string& word : server_args) argv.push_back(std::move(word));
  if (workers > 0) {
    for (std::string word : {std::string(":"), std::string("-n"), std::to_string(workers),
                             std::string(SHARDCAST_WORKER)}) {
      argv.push_back(std::move(word));
    }
  }
  return argv;
}

}  // namespace shardcast::testing
