#pragma once
// What every cluster frame must equal: shardcast-render's primid and Z digests per view stem,
// one worker holding the whole scene. For the tests of this folder, whose targets define
// SHARDCAST_RENDER.

#include <gtest/gtest.h>

#include <chrono>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>

#include <fmt/format.h>

#include "tests/support/process.h"

namespace shardcast::testing {

inline std::map<std::string, std::pair<std::string, std::string>> single_worker(
    const std::string& scene_and_cameras) {
  const ProcessRun r = run(words(fmt::format("{} {} --json", SHARDCAST_RENDER, scene_and_cameras)),
                           std::chrono::seconds(600));
  EXPECT_EQ(r.exit_code, 0) << r.err;
  std::map<std::string, std::pair<std::string, std::string>> digests;
  for (const nlohmann::json& line : r.lines()) {
    digests[line["view"]] = {line["primid_digest"], line["z_digest"]};
  }
  return digests;
}

}  // namespace shardcast::testing
