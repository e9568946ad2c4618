// The cost model past one machine (client/bench/scale_model.h): its arithmetic on hand-made
// cases, and the simulated flow of a frame (rays per rank, hits, rays passed, ray-id bytes,
// rounds) against what a real 3-worker batch run reports for the same frame.
#include "client/bench/scale_model.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "gpu/upload_plan.h"
#include "scene/bsp.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "tests/support/mpiexec.h"
#include "tests/support/process.h"
#include "worker/balance.h"

namespace shardcast::bench {
namespace {

using namespace std::chrono_literals;

const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

TEST(ScaleModel, DdaStepsCountTheGridCellsASegmentVisits) {
  CellGrid grid{scene::Bounds3d(glm::dvec3(0.0), glm::dvec3(4.0)), glm::ivec3(4), {}};
  // Along x through the whole grid: its 4 cells (the exit on the far face stays in the last).
  EXPECT_DOUBLE_EQ(dda_steps(grid, {-1.0, 0.5, 0.5}, {1.0, 0.0, 0.0}, 1.0, 5.0).steps, 4.0);
  // Diagonally in the xy plane from cell (0,0,0) to (2,2,0): 2 steps on x, 2 on y, the first.
  const glm::dvec3 d = glm::dvec3(1.0, 1.0, 0.0) / std::sqrt(2.0);
  EXPECT_DOUBLE_EQ(dda_steps(grid, {0.5, 0.5, 0.5}, d, 0.0, 2.0 * std::sqrt(2.0)).steps, 5.0);
  // Within one cell, and an empty segment.
  EXPECT_DOUBLE_EQ(dda_steps(grid, {0.5, 0.5, 0.5}, {0.0, 0.0, 1.0}, 0.0, 0.25).steps, 1.0);
  EXPECT_DOUBLE_EQ(dda_steps(grid, {0.5, 0.5, 0.5}, {0.0, 0.0, 1.0}, 1.0, 0.5).steps, 0.0);

  // One small triangle in cell (2, 0, 0) and one spanning cells (0..1, 3, 0): the walk along
  // x at y = 0.5 meets the first, the one at y = 3.5 both cells of the second.
  scene::Mesh mesh;
  mesh.positions = {{2.2, 0.2, 0.2}, {2.8, 0.2, 0.2}, {2.5, 0.8, 0.2},
                    {0.5, 3.2, 0.5}, {1.5, 3.2, 0.5}, {1.0, 3.8, 0.5}};
  mesh.triangles = {{0, 1, 2}, {3, 4, 5}};
  const std::vector<std::uint32_t> both = {0, 1};
  mark_occupancy(grid, mesh, both);
  EXPECT_TRUE(grid.is_occupied({2, 0, 0}));
  EXPECT_TRUE(grid.is_occupied({0, 3, 0}));
  EXPECT_TRUE(grid.is_occupied({1, 3, 0}));
  EXPECT_FALSE(grid.is_occupied({2, 3, 0}));
  const DdaSteps low = dda_steps(grid, {-1.0, 0.5, 0.5}, {1.0, 0.0, 0.0}, 1.0, 5.0);
  EXPECT_DOUBLE_EQ(low.steps, 4.0);
  EXPECT_DOUBLE_EQ(low.occupied, 1.0);
  const DdaSteps high = dda_steps(grid, {-1.0, 3.5, 0.5}, {1.0, 0.0, 0.0}, 1.0, 5.0);
  EXPECT_DOUBLE_EQ(high.occupied, 2.0);
  // A walk that stops at a hit in cell 1 sees only the cells before it.
  EXPECT_DOUBLE_EQ(dda_steps(grid, {-1.0, 3.5, 0.5}, {1.0, 0.0, 0.0}, 1.0, 1.5).occupied, 1.0);
}

TEST(ScaleModel, PredictAddsUpTheFramesParts) {
  FrameFlow flow;
  flow.workers = 2;
  flow.pieces = {
      {.worker = 0, .cell = 0, .rays_in = 100, .hits = 50, .dda_steps = 1000.0,
       .occupied_steps = 100.0, .band_casts = 2, .band_pixels = 512},
      {.worker = 1, .cell = 1, .rays_in = 40, .hits = 40, .dda_steps = 400.0,
       .occupied_steps = 10.0, .band_casts = 1, .band_pixels = 256},
  };
  flow.rounds = {{.rays = 140, .bytes = 1000, .max_worker_bytes = 1000}, {.rays = 20}};
  CostModel model;
  model.piece = {0.01, 0.001, 0.005, 0.02, 0.5, 0.0001};
  model.rank_ms = 1.0;
  model.exchange_ms = 0.25;
  model.wall_per_cpu = 0.5;
  const NetworkModel network{"test", 10.0, 1.0, 8.0};  // 8 Gb/s: 1000 bytes a microsecond
  const MasterCost master{.composite_ms = 0.3, .encode_ms = 1.2, .gather_bytes = 2000};
  const FramePrediction p = predict(flow, model, network, 2.0, master);
  // Routing 2 + rank 1 + 2 exchanges x 0.25, then each piece's counts priced.
  ASSERT_EQ(p.rank_cpu_ms.size(), 2u);
  EXPECT_NEAR(p.rank_cpu_ms[0], 3.5 + 1.0 + 1.0 + 0.5 + 1.0 + 1.0 + 0.0512, 1e-12);
  EXPECT_NEAR(p.rank_cpu_ms[1], 3.5 + 0.4 + 0.4 + 0.05 + 0.8 + 0.5 + 0.0256, 1e-12);
  EXPECT_EQ(p.hottest, 0u);
  EXPECT_NEAR(p.compute_ms, 0.5 * p.rank_cpu_ms[0], 1e-12);
  // 2 rounds x (10 + 1 x 1 us), and the camera's broadcast and the gather: 2 x (10 + 2 x 1 us).
  EXPECT_NEAR(p.latency_ms, (2 * 11.0 + 2 * 12.0) * 1e-3, 1e-12);
  // The round's busiest worker's 1000 bytes and the gather's 2000 over 1 GB/s.
  EXPECT_NEAR(p.bytes_ms, 3e-3, 1e-12);
  EXPECT_NEAR(p.frame_ms, p.compute_ms + p.latency_ms + p.bytes_ms + 0.3 + 1.2, 1e-12);
  // One worker exchanges with nobody: no exchange cost, no rounds' latency.
  flow.workers = 1;
  flow.pieces.pop_back();
  const FramePrediction one = predict(flow, model, network, 2.0, master);
  EXPECT_NEAR(one.rank_cpu_ms[0], 3.0 + 4.5512, 1e-12);
  EXPECT_NEAR(one.latency_ms, 2 * (10.0 + 1.0) * 1e-3, 1e-12);
}

TEST(ScaleModel, CalibrateRecoversKnownCostsAndNeverANegativeOne) {
  const std::array<double, CostModel::kTerms> truth = {0.002, 0.0001, 0.0007, 0.003, 0.4,
                                                       0.00002};
  std::vector<CalibrationSample> samples;
  for (int k = 0; k < 40; ++k) {
    PieceFlow p;
    p.rays_in = 1000 + 137 * k;
    p.dda_steps = 5000.0 + 911.0 * ((k * 7) % 13);
    p.occupied_steps = 800.0 + 97.0 * ((k * 11) % 7) + 13.0 * k;
    p.hits = 300 + 53 * ((k * 5) % 11);
    p.band_casts = 1 + k % 4;
    p.band_pixels = 256 * (10 + (k * 3) % 17);
    const auto t = CostModel::terms(p);
    double y = 0.0;
    for (int i = 0; i < CostModel::kTerms; ++i) y += t[i] * truth[i];
    samples.push_back({p, y});
  }
  std::vector<RankSample> ranks;
  for (int e = 0; e < 5; ++e) ranks.push_back({0.5 + 0.3 * e, static_cast<double>(e)});
  absl::StatusOr<CostModel> model = calibrate(samples, ranks, 0.9);
  ASSERT_TRUE(model.ok()) << model.status();
  for (int i = 0; i < CostModel::kTerms; ++i) {
    EXPECT_NEAR(model->piece[i], truth[i], 1e-9 * truth[i] + 1e-12) << CostModel::kTermNames[i];
  }
  EXPECT_NEAR(model->rank_ms, 0.5, 1e-9);
  EXPECT_NEAR(model->exchange_ms, 0.3, 1e-9);
  EXPECT_EQ(model->wall_per_cpu, 0.9);

  // Times that fall with the hits: least squares would price a hit negative; the fit does not.
  for (CalibrationSample& s : samples) {
    s.measured_cpu_ms = 0.01 * static_cast<double>(s.simulated.rays_in) -
                        0.004 * static_cast<double>(s.simulated.hits);
  }
  model = calibrate(samples, {}, 1.0);
  ASSERT_TRUE(model.ok()) << model.status();
  for (int i = 0; i < CostModel::kTerms; ++i) EXPECT_GE(model->piece[i], 0.0);
  EXPECT_GT(model->piece[CostModel::kRays], 0.0);
  EXPECT_FALSE(calibrate({}, {}, 1.0).ok());
}

// The simulated frame against a real one: 3 workers (each its own cell, or its cell's `leaves`
// leaves, --balance off, without local continuation: the simulator exchanges every ray passed)
// render the bunny's orbit view 3 at 96x96. The simulator's rays per rank, hits, rays passed,
// ray-id bytes and rounds are those the workers report. Its hits are the float64 BVH's, the
// workers' the GPU's float ones, which break a tie the other way on about 1e-6 of the pixels
// (README): the counts may differ by a few rays, never more than 2 + 0.1 % of the frame's.
void expect_simulated_flow_matches_a_three_worker_run(std::uint32_t leaves) {
  const std::filesystem::path scene_file = kScenesDir / "bunny.ply";
  constexpr std::uint32_t kWorkers = 3, kSize = 96;
  const shardcast::testing::ProcessRun run = shardcast::testing::run(
      shardcast::testing::mpiexec_line(
          {"--batch", scene_file.string(), "--view", "3", "--width", std::to_string(kSize),
           "--height", std::to_string(kSize), "--json", "--balance", "off", "--leaves",
           std::to_string(leaves), "--local-continuation", "off"},
          kWorkers),
      300s);
  ASSERT_EQ(run.exit_code, 0) << run.err;
  nlohmann::json frame;
  for (const nlohmann::json& line : run.lines()) {
    if (line.contains("view")) frame = line;
  }
  ASSERT_TRUE(frame.contains("ranks")) << run.out;
  ASSERT_EQ(frame["ranks"].size(), kWorkers);

  absl::StatusOr<scene::StreamedBsp> bsp =
      scene::build_bsp_from_ply(scene_file, kWorkers, std::uint64_t{1} << 24, leaves);
  ASSERT_TRUE(bsp.ok()) << bsp.status();
  absl::StatusOr<scene::Mesh> mesh = scene::read_ply(scene_file);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  const scene::Bvh bvh = scene::Bvh::build(*mesh);
  const scene::Camera camera = scene::orbit_camera(bsp->tree.root_box, 3, kSize, kSize);
  absl::StatusOr<scene::RayRouter> router = scene::RayRouter::create(
      bsp->tree, gpu::rebasing_origin(bsp->tree.root_box), camera);
  ASSERT_TRUE(router.ok()) << router.status();
  const scene::BspAssignment assignment = scene::assign_triangles(bsp->tree, *mesh);
  std::vector<std::uint64_t> counts;
  for (const auto& cell : assignment.cell_triangles) counts.push_back(cell.size());
  const worker::RaySplit split = worker::RaySplit::primaries(
      worker::Placement::primaries(static_cast<std::uint32_t>(bsp->tree.cell_count()), leaves));
  const FrameFlow flow = route_frame(*router, hit_distances(bvh, *router),
                                     cell_grids(bsp->tree, counts), split, kWorkers);

  // Every ray that enters ends once: a hit or the scene left.
  std::uint64_t ended = 0;
  for (const PieceFlow& p : flow.pieces) ended += p.hits + p.rays_left;
  EXPECT_EQ(ended, flow.rays_started);
  EXPECT_EQ(flow.rays_started, frame["rays_started"].get<std::uint64_t>());
  const double tolerance = 2.0 + 0.001 * static_cast<double>(flow.rays_started);
  std::uint64_t passed = 0;
  for (std::uint32_t w = 0; w < kWorkers; ++w) {
    const nlohmann::json& rank = frame["ranks"][w];
    const WorkerFlow& sim = flow.per_worker[w];
    SCOPED_TRACE("worker " + std::to_string(w + 1));
    EXPECT_NEAR(static_cast<double>(sim.rays_in), rank["rays_in"].get<double>(), tolerance);
    EXPECT_NEAR(static_cast<double>(sim.hits), rank["rays_hit"].get<double>(), tolerance);
    EXPECT_NEAR(static_cast<double>(sim.rays_passed), rank["rays_passed"].get<double>(),
                tolerance);
    // Ray ids cost at most 5 bytes each beyond the batches' fixed frame.
    EXPECT_NEAR(static_cast<double>(sim.bytes_sent), rank["bytes_sent"].get<double>(),
                5.0 * tolerance);
    EXPECT_EQ(sim.rounds, rank["rounds"].get<std::uint32_t>());
    passed += sim.rays_passed;
  }
  // The view passes rays (otherwise the comparison above says little about routing).
  EXPECT_GT(passed, 0u);
  EXPECT_EQ(flow.max_worker_rounds(), frame["rounds"].get<std::uint32_t>());
}

TEST(ScaleModel, SimulatedFlowMatchesARealThreeWorkerRun) {
  expect_simulated_flow_matches_a_three_worker_run(1);
}

TEST(ScaleModel, SimulatedFlowMatchesARealThreeWorkerRunOnLeaves) {
  expect_simulated_flow_matches_a_three_worker_run(4);
}

// Validation on a cameras file: every view measured and predicted (none is fitted on, the
// calibration being the orbit's), a row for each frame size the file holds; a file that is not
// a cameras file is refused, naming it.
TEST(ScaleCommand, ValidatesOnACamerasFileWithARowPerSize) {
  const std::filesystem::path dir = shardcast::testing::scratch("scale_cameras");
  const std::filesystem::path cams = dir / "views.cams";
  std::ofstream(cams) << "a 0.0,0.1,0.3 0,0.1,0 0,1,0 45 48x48\n"
                         "b 0.3,0.1,0.0 0,0.1,0 0,1,0 45 32x40\n"
                         "c -0.2,0.2,0.2 0,0.1,0 0,1,0 40 48x48\n";
  const std::string common = fmt::format(
      "{} scale --validate --calibration-scene {} --calibration-sizes 32,48 --calibrate-workers 1 "
      "--validate-workers 2 --no-plots --work {}",
      SHARDCAST_BENCH, (kScenesDir / "bunny.ply").string(), (dir / "work").string());
  const shardcast::testing::ProcessRun run = shardcast::testing::run(
      shardcast::testing::words(fmt::format("{} --validate-cameras {} --out {}", common,
                                            cams.string(), (dir / "out").string())),
      600s);
  ASSERT_EQ(run.exit_code, 0) << run.err;
  std::ifstream csv(dir / "out" / "validation.csv");
  std::string header, row;
  ASSERT_TRUE(std::getline(csv, header));
  EXPECT_EQ(header.rfind("workers,size,views,", 0), 0u) << header;
  std::vector<std::string> rows;
  while (std::getline(csv, row)) {
    std::size_t end = 0;
    for (int field = 0; field < 3 && end != std::string::npos; ++field) end = row.find(',', end + 1);
    rows.push_back(row.substr(0, end));  // workers,size,views
  }
  EXPECT_EQ(rows, (std::vector<std::string>{"2,48x48,2", "2,32x40,1"}));
  const std::string md = shardcast::testing::read_text(dir / "out" / "validation.md");
  EXPECT_NE(md.find("on the views of views.cams"), std::string::npos) << md;

  const std::filesystem::path bad = dir / "bad.cams";
  std::ofstream(bad) << "a 0,0,1 0,0,0\n";
  const shardcast::testing::ProcessRun refused = shardcast::testing::run(
      shardcast::testing::words(fmt::format("{} --validate-cameras {} --out {}", common,
                                            bad.string(), (dir / "bad_out").string())),
      600s);
  EXPECT_NE(refused.exit_code, 0);
  EXPECT_NE(refused.err.find("bad.cams"), std::string::npos) << refused.err;
}

}  // namespace
}  // namespace shardcast::bench
