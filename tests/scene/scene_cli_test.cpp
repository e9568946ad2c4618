// shardcast-scene, run as a user runs it: exit codes, one-line errors, the --json object.

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "scene/bvh_layout.h"
#include "scene/image/image_io.h"
#include "tests/support/process.h"

namespace {

const std::string kScenes = SHARDCAST_SCENES_DIR;

using CliResult = shardcast::testing::ProcessRun;

CliResult run_program(const std::string& program, const std::string& arguments) {
  return shardcast::testing::run(shardcast::testing::words(program + " " + arguments),
                                 std::chrono::seconds(300));
}

CliResult run_cli(const std::string& arguments) {
  return run_program(SHARDCAST_SCENE_CLI, arguments);
}
CliResult run_reference(const std::string& arguments) {
  return run_program(SHARDCAST_REFERENCE_CLI, arguments);
}

class SceneCli : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = std::filesystem::temp_directory_path() /
           ("scene_cli_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::filesystem::path dir_;
};

TEST_F(SceneCli, GeneratesAndDescribesACube) {
  const std::string file = (dir_ / "cube.ply").string();
  ASSERT_EQ(run_cli("gen cube -o " + file).exit_code, 0);
  const CliResult info = run_cli("info " + file + " --json");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  const nlohmann::json j = nlohmann::json::parse(info.out);
  EXPECT_EQ(j["vertices"], 8);
  EXPECT_EQ(j["triangles"], 12);
  EXPECT_EQ(j["bounds"]["lo"], nlohmann::json({-1.0, -1.0, -1.0}));
  EXPECT_EQ(j["bounds"]["hi"], nlohmann::json({1.0, 1.0, 1.0}));
  EXPECT_EQ(j["attributes"]["normals"], false);
}

TEST_F(SceneCli, PartitionPreviewCoversEveryTriangle) {
  const CliResult info = run_cli("info " + kScenes + "/bunny.ply --workers 3 --json");
  ASSERT_EQ(info.exit_code, 0) << info.err;
  const nlohmann::json j = nlohmann::json::parse(info.out);
  ASSERT_EQ(j["partition"]["cells"].size(), 3u);
  std::size_t references = 0;
  for (const auto& cell : j["partition"]["cells"]) {
    const auto triangles = cell["triangles"].get<std::uint64_t>();
    references += triangles;
    // The cell's hierarchy: a texel (16 bytes) a triangle at least, within the layout's bound.
    const auto bvh_bytes = cell["bvh_bytes"].get<std::uint64_t>();
    EXPECT_GE(bvh_bytes, 16 * triangles) << cell;
    EXPECT_LE(bvh_bytes, shardcast::scene::bvh_layout_bytes_bound(triangles)) << cell;
  }
  EXPECT_GE(references, 3674u);
  EXPECT_DOUBLE_EQ(j["partition"]["duplication_ratio"].get<double>(),
                   static_cast<double>(references) / 3674.0);
}

TEST_F(SceneCli, SubdividedBunnyHasTheReadmeCount) {
  const std::string file = (dir_ / "bunny1.ply").string();
  ASSERT_EQ(run_cli("gen bunny --levels 1 -o " + file).exit_code, 0);
  const nlohmann::json j = nlohmann::json::parse(run_cli("info " + file + " --json").out);
  EXPECT_EQ(j["triangles"], 14696);
}

// A large page is written streaming: 12.5M triangles (a 237 MB file, whose mesh would hold
// ~300 MB) in a small fraction of that.
TEST_F(SceneCli, TheManuscriptIsWrittenInBoundedMemory) {
  const std::string file = (dir_ / "page.ply").string();
  const CliResult gen = run_cli("gen manuscript --cells 2500 -o " + file);
  ASSERT_EQ(gen.exit_code, 0) << gen.err;
  const std::string said = gen.out + gen.err;
  const std::size_t at = said.find("peak memory ");
  ASSERT_NE(at, std::string::npos) << said;
  const double peak_mib = std::stod(said.substr(at + 12));
  EXPECT_LT(peak_mib, 96.0) << said;
  EXPECT_EQ(std::filesystem::file_size(file), 237'560'223u);
  const nlohmann::json j = nlohmann::json::parse(run_cli("info " + file + " --json").out);
  EXPECT_EQ(j["triangles"], 12'500'000);
  EXPECT_EQ(j["vertices"], 6'255'001);
}

TEST_F(SceneCli, EveryBadFileIsOneLineAndExitCodeOne) {
  for (const auto& entry : std::filesystem::directory_iterator(kScenes + "/bad")) {
    const CliResult info = run_cli("info " + entry.path().string());
    EXPECT_EQ(info.exit_code, 1) << entry.path();
    EXPECT_NE(info.err.find(entry.path().filename().string()), std::string::npos)
        << "the message must name the file: " << info.err;
    EXPECT_EQ(std::count(info.err.begin(), info.err.end(), '\n'), 1) << info.err;
  }
  EXPECT_EQ(run_cli("info " + (dir_ / "missing.ply").string()).exit_code, 1);
}

TEST_F(SceneCli, BadCommandLinesExitTwo) {
  EXPECT_EQ(run_cli("gen no-such-kind -o x.ply").exit_code, 2);
  EXPECT_EQ(run_cli("info").exit_code, 2);
  EXPECT_EQ(run_cli("info " + kScenes + "/bunny.ply --workers 0").exit_code, 2);
  EXPECT_EQ(run_cli("frobnicate").exit_code, 2);
}

TEST_F(SceneCli, ReferenceWritesTheFramesOfTheConventions) {
  const CliResult render = run_reference(kScenes + "/hard/cube.ply --cameras " + kScenes +
                                         "/hard/cube.cams --out " + dir_.string() + " --json");
  ASSERT_EQ(render.exit_code, 0) << render.err;
  EXPECT_EQ(std::count(render.out.begin(), render.out.end(), '\n'), 5) << render.out;
  // The README's answer for the face-diagonal camera: the centre pixel hits id 8 at Z = 4.
  absl::StatusOr<shardcast::scene::Frame> frame =
      shardcast::scene::read_exr(dir_ / "cube_face_diag.exr");
  ASSERT_TRUE(frame.ok()) << frame.status();
  ASSERT_EQ(frame->width, 513u);
  const std::size_t centre = frame->index(256, 256);
  EXPECT_EQ(frame->primid[centre], 8u);
  EXPECT_EQ(frame->z[centre], 4.0f);
  EXPECT_TRUE(std::filesystem::exists(dir_ / "cube_face_diag.png"));

  ASSERT_EQ(
      run_reference(kScenes + "/bunny.ply --view 7 --width 64 --height 48 --out " + dir_.string())
          .exit_code,
      0);
  EXPECT_TRUE(std::filesystem::exists(dir_ / "view_07.exr"));
}

TEST_F(SceneCli, ReferenceRefusesBadCamerasAndScenes) {
  const CliResult same = run_reference(kScenes + "/bunny.ply --eye 1,2,3 --target 1,2,3");
  EXPECT_EQ(same.exit_code, 2);
  EXPECT_NE(same.err.find("eye equals its target"), std::string::npos) << same.err;
  EXPECT_EQ(run_reference(kScenes + "/bunny.ply --view 3 --orbit").exit_code, 2);
  EXPECT_EQ(run_reference(kScenes + "/bunny.ply --view 36").exit_code, 2);
  EXPECT_EQ(run_reference(kScenes + "/bunny.ply --eye nan,0,0 --target 0,0,0").exit_code, 2);
  EXPECT_EQ(run_reference(kScenes + "/bad/nan_coordinate.ply --view 0").exit_code, 1);
}

}  // namespace
