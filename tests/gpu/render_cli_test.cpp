// shardcast-render end to end: outputs and their names, the JSON line, the exit codes.

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "scene/image/image_io.h"
#include "tests/support/process.h"

namespace {

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

using CliRun = shardcast::testing::ProcessRun;

CliRun run(const std::string& arguments) {
  return shardcast::testing::run(
      shardcast::testing::words(fmt::format("{} {}", SHARDCAST_RENDER_CLI, arguments)),
      std::chrono::seconds(300));
}

// A folder for the outputs, which shardcast-render creates.
std::filesystem::path scratch(const std::string& name) {
  const std::filesystem::path dir = shardcast::testing::scratch(name);
  std::filesystem::remove_all(dir);
  return dir;
}

TEST(RenderCli, OrbitViewWritesPngExrAndJson) {
  const std::filesystem::path out = scratch("view");
  const CliRun r =
      run(fmt::format("{} --view 3 --width 64 --height 48 --traversal eacd --json --out {}",
                      (kScenesDir / "bunny.ply").string(), out.string()));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json line = nlohmann::json::parse(r.out);
  EXPECT_EQ(line["view"], "view_03");
  EXPECT_EQ(line["traversal"], "eacd");
  EXPECT_EQ(line["schedule"], "single");
  EXPECT_EQ(line["passes"], 1);
  EXPECT_GT(line["hits"].get<int>(), 0);
  EXPECT_GT(line["mrays_per_s"].get<double>(), 0.0);
  EXPECT_TRUE(line["stages"].contains("single_pass"));
  absl::StatusOr<shardcast::scene::Frame> frame = shardcast::scene::read_exr(out / "view_03.exr");
  ASSERT_TRUE(frame.ok()) << frame.status();
  EXPECT_EQ(frame->width, 64u);
  EXPECT_EQ(frame->height, 48u);
  EXPECT_TRUE(std::filesystem::exists(out / "view_03.png"));
  std::filesystem::remove_all(out);
}

TEST(RenderCli, MultiPassJsonCountsPassesAndLiveRays) {
  const CliRun r =
      run(fmt::format("{} --view 3 --width 64 --height 48 --traversal dda "
                      "--schedule multipass --json",
                      (kScenesDir / "bunny.ply").string()));
  ASSERT_EQ(r.exit_code, 0) << r.out;
  const nlohmann::json line = nlohmann::json::parse(r.out);
  EXPECT_EQ(line["schedule"], "multipass");
  // generate, advance, then at least one round of traverse and two advances, then shade.
  EXPECT_GE(line["passes"].get<int>(), 6);
  for (const char* stage : {"generate", "traverse", "advance", "shade"}) {
    EXPECT_TRUE(line["stages"].contains(stage)) << stage;
  }
  const std::vector<std::uint64_t> live = line["live_rays"].get<std::vector<std::uint64_t>>();
  ASSERT_FALSE(live.empty());
  EXPECT_GT(live.front(), 0u);
  EXPECT_LE(live.front(), 64u * 48u);
  for (std::size_t i = 1; i < live.size(); ++i) EXPECT_LE(live[i], live[i - 1]) << i;
  EXPECT_GT(line["hits"].get<int>(), 0);
}

// --entry compute renders the fragment kernel's frame (the digests), from a compute stage.
TEST(RenderCli, TheComputeEntryRendersTheSameFrame) {
  const std::string view = fmt::format("{} --view 5 --width 64 --height 48 --traversal bvh --json",
                                       (kScenesDir / "bunny.ply").string());
  const CliRun fragment = run(view);
  const CliRun compute = run(view + " --entry compute");
  ASSERT_EQ(fragment.exit_code, 0) << fragment.out;
  ASSERT_EQ(compute.exit_code, 0) << compute.out;
  const nlohmann::json a = nlohmann::json::parse(fragment.out);
  const nlohmann::json b = nlohmann::json::parse(compute.out);
  EXPECT_TRUE(b["stages"].contains("compute"));
  EXPECT_EQ(a["primid_digest"], b["primid_digest"]);
  EXPECT_EQ(a["z_digest"], b["z_digest"]);
  EXPECT_EQ(a["hits"], b["hits"]);
}

TEST(RenderCli, CamerasFileAndExplicitCameraNames) {
  const std::filesystem::path out = scratch("cams");
  CliRun r = run(fmt::format("{} --cameras {} --out {}", (kScenesDir / "hard/cube.ply").string(),
                             (kScenesDir / "hard/cube.cams").string(), out.string()));
  ASSERT_EQ(r.exit_code, 0);
  EXPECT_TRUE(std::filesystem::exists(out / "cube_face_diag.exr"));
  EXPECT_TRUE(std::filesystem::exists(out / "cube_vertex_tele.png"));
  r = run(fmt::format("{} --eye 0,0,5 --target 0,0,0 --fov 30 --width 33 --height 33 --out {}",
                      (kScenesDir / "hard/cube.ply").string(), out.string()));
  ASSERT_EQ(r.exit_code, 0);
  EXPECT_TRUE(std::filesystem::exists(out / "camera.exr"));
  std::filesystem::remove_all(out);
}

TEST(RenderCli, ExitCodes) {
  const std::string bunny = (kScenesDir / "bunny.ply").string();
  EXPECT_EQ(run(fmt::format("{}/bad/truncated.ply", kScenesDir.string())).exit_code, 1);
  EXPECT_EQ(run(fmt::format("{} --memory-budget 16KiB", bunny)).exit_code, 1);
  EXPECT_EQ(run(fmt::format("{} --eye 1,1,1 --target 1,1,1", bunny)).exit_code, 2);
  EXPECT_EQ(run(fmt::format("{} --eye nan,0,0 --target 0,0,0", bunny)).exit_code, 2);
  EXPECT_EQ(run(fmt::format("{} --view 36", bunny)).exit_code, 2);
  EXPECT_EQ(run(fmt::format("{} --traversal kdtree", bunny)).exit_code, 2);
  EXPECT_EQ(run(fmt::format("{} --entry vertex", bunny)).exit_code, 2);
  EXPECT_EQ(run(fmt::format("{} --view 1 --orbit", bunny)).exit_code, 2);
}

}  // namespace
