// shardcast-bench report --quick end to end: it starts its localhost clusters, renders through
// the client and writes the report; this checks that every file is there and that the tables
// agree with each other and with what the system guarantees (not the timings).
#include <fmt/format.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "scene/timing.h"
#include "tests/support/process.h"

namespace shardcast {
namespace {

using shardcast::testing::ProcessRun;
using shardcast::testing::scratch;
using shardcast::testing::words;

// A CSV file as rows of column name -> value (no quoted commas but in the last column).
std::vector<std::map<std::string, std::string>> read_csv(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::string line;
  std::vector<std::string> header;
  std::vector<std::map<std::string, std::string>> rows;
  const auto split = [](const std::string& text) {
    std::vector<std::string> cells;
    std::string cell;
    bool quoted = false;
    for (char c : text) {
      if (c == '"') {
        quoted = !quoted;
      } else if (c == ',' && !quoted) {
        cells.push_back(cell);
        cell.clear();
      } else {
        cell += c;
      }
    }
    cells.push_back(cell);
    return cells;
  };
  if (!std::getline(in, line)) return rows;
  header = split(line);
  while (std::getline(in, line)) {
    const std::vector<std::string> cells = split(line);
    std::map<std::string, std::string> row;
    for (std::size_t i = 0; i < header.size() && i < cells.size(); ++i) row[header[i]] = cells[i];
    rows.push_back(row);
  }
  return rows;
}

TEST(BenchReport, QuickReportIsCompleteAndConsistent) {
  const std::filesystem::path dir = scratch("report");
  const std::filesystem::path out = dir / "results";
  const ProcessRun run = shardcast::testing::run(
      words(fmt::format("{} report --quick --repeats 2 --out {} --work {}", SHARDCAST_BENCH,
                        out.string(), (dir / "work").string())),
      std::chrono::seconds(280));
  ASSERT_EQ(run.exit_code, 0) << run.out << run.err;

  // Every table and plot, the plots real images.
  for (const char* name : {"report.md", "plan.csv", "scenes.csv", "frames.csv", "ranks.csv",
                           "speed_vs_error.csv"}) {
    EXPECT_GT(std::filesystem::file_size(out / name), 0u) << name;
  }
  const auto scenes = read_csv(out / "scenes.csv");
  std::set<std::string> scene_names;
  for (const auto& row : scenes) scene_names.insert(row.at("scene"));
  ASSERT_EQ(scene_names, (std::set<std::string>{"bunny", "lattice_small", "sphere_small"}));
  std::vector<std::string> plots = {"speedup.png", "overhead.png", "strategies.png",
                                    "imbalance.png", "speed_vs_error.png"};
  for (const std::string& scene : scene_names) plots.push_back("angle_" + scene + ".png");
  // matplotlib writes RGBA PNGs: the signature and the IHDR chunk's width say it is an image.
  for (const std::string& plot : plots) {
    const std::string bytes = shardcast::testing::read_text(out / plot);
    ASSERT_GT(bytes.size(), 1000u) << plot;
    EXPECT_EQ(bytes.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8)) << plot;
    const auto byte = [&](std::size_t i) { return static_cast<std::uint32_t>(static_cast<unsigned char>(bytes[i])); };
    const std::uint32_t width = byte(16) << 24 | byte(17) << 16 | byte(18) << 8 | byte(19);
    EXPECT_GT(width, 300u) << plot;
  }

  // frames.csv: the default settings give every view at the sweep size for each worker count
  // and at every size for the most workers; every frame's stats are whole.
  const auto frames = read_csv(out / "frames.csv");
  const std::string base = "eacd single passing overlap";
  std::map<std::tuple<std::string, std::string, std::string>, std::vector<double>> by_group;
  for (const auto& f : frames) {
    EXPECT_GT(std::stod(f.at("cluster_ms")), 0.0);
    EXPECT_GE(std::stod(f.at("roundtrip_ms")), std::stod(f.at("server_ms")) - 0.5);
    EXPECT_GE(std::stod(f.at("imbalance")), 1.0 - 1e-9);
    if (f.at("variant") == base && f.at("cluster") == "default") {
      by_group[{f.at("scene"), f.at("workers"), f.at("size")}].push_back(
          std::stod(f.at("cluster_ms")));
    }
  }
  for (const std::string& scene : scene_names) {
    for (const char* workers : {"1", "2"}) {
      EXPECT_EQ((by_group[{scene, workers, "64"}].size()), 4u) << scene << " " << workers;
    }
    EXPECT_EQ((by_group[{scene, "2", "96"}].size()), 4u) << scene;
  }
  // Balance off beside it at the most workers and the sweep size, every view of each scene,
  // and the balanced frames' CPU imbalance the markdown's median.
  std::map<std::string, std::vector<double>> unbalanced, balanced_cpu;
  for (const auto& f : frames) {
    if (f.at("cluster") != "default" || f.at("workers") != "2" || f.at("size") != "64") continue;
    EXPECT_GE(std::stod(f.at("imbalance_cpu")), 1.0 - 1e-9);
    if (f.at("variant") == base + " unbalanced") {
      unbalanced[f.at("scene")].push_back(std::stod(f.at("imbalance_cpu")));
    }
    if (f.at("variant") == base) balanced_cpu[f.at("scene")].push_back(std::stod(f.at("imbalance_cpu")));
  }
  // ranks.csv: one row per worker of each frame.
  const auto ranks = read_csv(out / "ranks.csv");
  std::size_t expected_ranks = 0;
  for (const auto& f : frames) expected_ranks += std::stoul(f.at("workers"));
  EXPECT_EQ(ranks.size(), expected_ranks);

  // The markdown's tables are the CSV's figures: each angle-table median is there.
  const std::string md = shardcast::testing::read_text(out / "report.md");
  for (const char* heading :
       {"## Machine", "## Scenes and memory per worker", "## Frame time against angle",
        "## Speedup", "## Overhead per rank", "## Strategies, overlap", "## Load imbalance",
        "## Speed against error"}) {
    EXPECT_THAT(md, ::testing::HasSubstr(heading));
  }
  EXPECT_THAT(md, ::testing::HasSubstr("llvmpipe"));
  for (const std::string& scene : scene_names) {
    const std::string row = fmt::format("| {} | 96² | {:.1f} |", scene,
                                        percentile(by_group[{scene, "2", "96"}], 0.5));
    EXPECT_THAT(md, ::testing::HasSubstr(row));
    EXPECT_THAT(md, ::testing::HasSubstr(fmt::format("(angle_{}.png)", scene)));
    EXPECT_EQ(unbalanced[scene].size(), 4u) << scene;
    EXPECT_THAT(md, ::testing::HasSubstr(fmt::format("| {:.2f} | {:.2f} |",
                                                     percentile(balanced_cpu[scene], 0.5),
                                                     percentile(unbalanced[scene], 0.5))));
  }
  EXPECT_THAT(md, ::testing::HasSubstr("| median on | median off |"));

  // The hierarchy, served alone on a cluster of its own: every view at the most workers.
  std::size_t hierarchy_views = 0;
  for (const auto& f : frames) {
    if (f.at("variant") == "bvh single passing overlap" && f.at("workers") == "2" &&
        f.at("size") == "64") {
      ++hierarchy_views;
    }
  }
  EXPECT_EQ(hierarchy_views, 4u);

  // Speed against error: every knob; the traversals give one frame (the same error), and
  // re-basing is what keeps the far bunny exact.
  const auto errors = read_csv(out / "speed_vs_error.csv");
  std::map<std::string, std::vector<std::map<std::string, std::string>>> knobs;
  for (const auto& e : errors) knobs[e.at("knob")].push_back(e);
  std::set<std::string> traversals;
  for (const auto& t : knobs["traversal"]) {
    traversals.insert(t.at("value"));
    EXPECT_THAT(t.at("note"), ::testing::HasSubstr("Mrays/s"));
    // Only the hierarchy's row has its bytes and build time.
    EXPECT_EQ(t.at("note").find("the hierarchy") != std::string::npos, t.at("value") == "bvh")
        << t.at("note");
  }
  EXPECT_EQ(traversals, (std::set<std::string>{"dda", "pc", "acd", "eacd", "bvh"}));
  EXPECT_EQ(knobs["resolution"].size(), 2u);
  EXPECT_EQ(knobs["jpeg quality"].size(), 2u);
  EXPECT_EQ(knobs["grid density"].size(), 2u);
  ASSERT_EQ(knobs["coordinates"].size(), 2u);
  // The interactive reductions: coarser loses more against the full frame.
  ASSERT_EQ(knobs["interactive reduction"].size(), 2u);
  EXPECT_GT(std::stod(knobs["interactive reduction"][0].at("psnr_db")),
            std::stod(knobs["interactive reduction"][1].at("psnr_db")));
  EXPECT_LT(std::stod(knobs["interactive reduction"][0].at("psnr_db")), 99.0);
  for (const auto& t : knobs["traversal"]) {
    EXPECT_EQ(t.at("primid_mismatch"), knobs["traversal"][0].at("primid_mismatch"));
    EXPECT_LT(std::stod(t.at("primid_mismatch")), 1e-3);
    EXPECT_EQ(std::stod(t.at("holes")), 0.0);
  }
  for (const auto& d : knobs["grid density"]) {
    EXPECT_EQ(d.at("primid_mismatch"), knobs["traversal"][0].at("primid_mismatch"));
  }
  const auto& rebased = knobs["coordinates"][0].at("value") == "re-based" ? knobs["coordinates"][0]
                                                                         : knobs["coordinates"][1];
  const auto& world = knobs["coordinates"][0].at("value") == "re-based" ? knobs["coordinates"][1]
                                                                       : knobs["coordinates"][0];
  EXPECT_LT(std::stod(rebased.at("primid_mismatch")), std::stod(world.at("primid_mismatch")));
  // A higher JPEG quality loses less; the largest resolution is the reference's own.
  EXPECT_LT(std::stod(knobs["jpeg quality"][0].at("psnr_db")),
            std::stod(knobs["jpeg quality"][1].at("psnr_db")));
  EXPECT_LT(std::stod(knobs["resolution"][0].at("psnr_db")),
            std::stod(knobs["resolution"][1].at("psnr_db")));
}

}  // namespace
}  // namespace shardcast
