// A whole cluster in one process: every BSP cell uploaded as its own worker scene on one
// renderer, the rounds of ray passing (or sort-last's one round) run cell after cell, the frame
// composited as the master does. The exactness property: for any worker count, strategy,
// traversal and schedule, the primid and Z buffers equal one worker's, bit for bit.

#include "worker/cell_frame.h"

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <gtest/gtest.h>

#include <cstring>
#include <filesystem>
#include <memory>
#include <random>
#include <string>
#include <string_view>
#include <tuple>
#include <vector>

#include "gpu/renderer.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/generators.h"
#include "scene/overlap.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "tests/support/scenes.h"
#include "tests/support/shared_renderer.h"
#include "worker/balance.h"
#include "worker/composite.h"
#include "worker/part_frame.h"

namespace shardcast::worker {
namespace {

using gpu::FrameSettings;
using gpu::GpuScene;
using gpu::Renderer;
using gpu::Schedule;
using scene::Camera;
using scene::Frame;
using scene::Mesh;
using scene::Traversal;

using shardcast::testing::kScenesDir;

Renderer& renderer() { return testing::shared_renderer(); }

// A worker's part: the triangles overlapping its cell widened by the margin, as a worker reads
// them from the file (scene::read_ply_in_box).
Mesh cell_part(const Mesh& mesh, const scene::Bounds3d& cell, double margin) {
  const scene::Bounds3d box(cell.lo - glm::dvec3(margin), cell.hi + glm::dvec3(margin));
  std::vector<std::uint32_t> triangles;
  for (std::uint32_t t = 0; t < mesh.triangle_count(); ++t) {
    const scene::TriangleCorners c = scene::corners(mesh, t);
    if (scene::triangle_overlaps_box(c.a, c.b, c.c, box)) triangles.push_back(t);
  }
  return scene::extract_triangles(mesh, triangles);
}

// The cells of one cluster, uploaded: `workers` cells of `leaves` leaves each (scene/bsp.h),
// every leaf a scene of its own.
struct LocalCluster {
  scene::BspTree tree;
  std::uint32_t leaves = 1;
  std::vector<std::unique_ptr<GpuScene>> cells;
};

LocalCluster make_cluster(const Mesh& mesh, std::uint32_t workers,
                          const std::vector<Traversal>& traversals = scene::kAllTraversals,
                          std::uint32_t leaves = 1) {
  LocalCluster cluster;
  absl::StatusOr<scene::BspTree> tree =
      scene::build_bsp(scene::representative_points(mesh), mesh.bounds(), workers, leaves);
  EXPECT_TRUE(tree.ok()) << tree.status();
  if (!tree.ok()) return cluster;
  cluster.tree = *std::move(tree);
  cluster.leaves = leaves;
  const double margin = gpu::cell_margin(cluster.tree.root_box);
  for (std::uint32_t c = 0; c < cluster.tree.cell_count(); ++c) {
    const Mesh part = cell_part(mesh, cluster.tree.cells[c], margin);
    if (part.triangle_count() == 0) {
      cluster.cells.push_back(nullptr);  // an empty cell hits nothing and passes rays on
      continue;
    }
    gpu::SceneUploadOptions options;
    options.traversals = traversals;
    options.scene_box = cluster.tree.root_box;
    options.cluster_cells = cluster.tree.cells;
    options.cluster_cell = c;
    absl::StatusOr<std::unique_ptr<GpuScene>> uploaded = renderer().upload(part, options);
    EXPECT_TRUE(uploaded.ok()) << uploaded.status();
    cluster.cells.push_back(uploaded.ok() ? *std::move(uploaded) : nullptr);
  }
  return cluster;
}

struct ClusterFrame {
  Frame frame;
  std::uint64_t rays_started = 0;  // rays that enter the scene
  std::uint64_t rays_ended = 0;    // hits and rays leaving the scene, over the cells
  // Over the cells, the rays each took in and what became of them (hit, left, passed on): the
  // per-rank figures a cluster reports must add up.
  std::uint64_t rays_in = 0;
  std::uint64_t rays_out = 0;
  std::uint64_t rays_continued = 0;  // passed between two cells of one worker within a round
  int rounds = 0;
};

// Who holds which cells and who casts which of their rays (worker/balance.h); without one,
// every cell's rays are its primary's (cell c on worker c / leaves).
struct Assignment {
  Placement placement;
  RaySplit split;
};

// The frame as the workers' parts cast it (worker/part_frame.h), their batches handed over at
// each round's end as the MPI exchange does.
ClusterFrame render_cluster(const LocalCluster& cluster, const Camera& camera,
                            const FrameSettings& settings, Strategy strategy, bool overlap,
                            const Assignment* assignment = nullptr, bool continue_locally = true) {
  ClusterFrame result;
  const FrameRequest request{camera,          settings, strategy, overlap, assignment != nullptr,
                             continue_locally};
  const glm::dvec3 origin = gpu::rebasing_origin(cluster.tree.root_box);
  absl::StatusOr<scene::RayRouter> router = scene::RayRouter::create(cluster.tree, origin, camera);
  EXPECT_TRUE(router.ok()) << router.status();
  if (!router.ok()) return result;
  for (std::uint16_t c : router->first_cells()) result.rays_started += c != scene::kNoCell;

  const auto cells = static_cast<std::uint32_t>(cluster.cells.size());
  const Placement placement =
      assignment != nullptr ? assignment->placement : Placement::primaries(cells, cluster.leaves);
  RaySplit split = assignment != nullptr ? assignment->split : RaySplit::primaries(placement);
  if (split.owners.empty()) split.owners = placement.owners();
  const std::uint32_t workers = placement.worker_count();
  std::vector<std::vector<HeldScene>> held(workers);
  std::vector<std::unique_ptr<PartFrame>> parts;
  for (std::uint32_t w = 0; w < workers; ++w) {
    for (std::uint32_t c : placement.cells_of(w)) held[w].push_back({c, cluster.cells[c].get()});
    parts.push_back(std::make_unique<PartFrame>(renderer(), request, split, w));
    double routing_ms = 0.0;
    const absl::Status started = parts[w]->start(cluster.tree, origin, held[w], routing_ms);
    EXPECT_TRUE(started.ok()) << started;
    if (!started.ok()) return result;
  }
  // Each worker's rounds' counts, summed.
  std::vector<RoundWork> counted(workers);
  // A ray enters each convex cell at most once: more rounds than cells is a routing loop.
  const int max_rounds = static_cast<int>(cells) + 1;
  for (bool any = true; any; ++result.rounds) {
    EXPECT_LE(result.rounds, max_rounds) << "ray passing does not terminate";
    if (result.rounds > max_rounds) return result;
    std::vector<PartFrame::Casts> casts(workers);
    for (std::uint32_t w = 0; w < workers; ++w) {
      absl::Status status;
      casts[w] = parts[w]->cast_round(workers, status);
      EXPECT_TRUE(status.ok()) << status;
      const RoundWork& round = casts[w].work;
      counted[w] += round;
      EXPECT_LE(round.rows_cast, round.band_casts * camera.height);
      // Casts in bands only for rays to cast.
      if (round.rays_cast == 0) {
        EXPECT_EQ(round.band_casts, 0u) << "worker " << w;
      }
      if (!continue_locally) {
        EXPECT_EQ(round.rays_continued, 0u) << "worker " << w;
      }
    }
    any = false;
    for (std::uint32_t from = 0; from < workers; ++from) {
      for (std::uint32_t to = 0; to < workers; ++to) {
        const std::vector<RayBatch>& batches = casts[from].batches[to];
        if (batches.empty()) continue;
        for (const RayBatch& b : batches) {
          EXPECT_TRUE(std::is_sorted(b.ids.begin(), b.ids.end()));
          // Each id goes to the worker the split gives it.
          for (std::uint32_t id : b.ids) EXPECT_EQ(split.worker_of(b.to_cell, id), to);
        }
        const absl::Status received = parts[to]->receive(batches, from, counted[to].rays_received);
        EXPECT_TRUE(received.ok()) << received;
        if (!received.ok()) return result;
        any = true;
      }
    }
  }
  std::vector<FinishedPixels> finished;
  for (std::uint32_t w = 0; w < workers; ++w) {
    CellReport report;
    FinishedPixels part;
    parts[w]->add_to(report, part);
    finished.push_back(std::move(part));
    const CellFrameStats& stats = report.frame;
    // Every ray that came in was cast once, in some round, and its hits are the frame's; every
    // ray passed on went to another worker or on within the round.
    EXPECT_EQ(counted[w].rays_cast, stats.rays_in) << "worker " << w;
    EXPECT_EQ(counted[w].hits, stats.rays_hit) << "worker " << w;
    EXPECT_EQ(counted[w].rays_sent + counted[w].rays_continued, stats.rays_passed)
        << "worker " << w;
    result.rays_ended += stats.rays_hit + stats.rays_left;
    result.rays_in += stats.rays_in;
    result.rays_out += stats.rays_hit + stats.rays_left + stats.rays_passed;
    result.rays_continued += counted[w].rays_continued;
  }
  // The rays the workers sent one another are the rays they received.
  std::uint64_t sent = 0, received = 0;
  for (const RoundWork& w : counted) {
    sent += w.rays_sent;
    received += w.rays_received;
  }
  EXPECT_EQ(sent, received);
  const absl::Status composited =
      composite(strategy, finished, camera.width, camera.height, result.frame);
  EXPECT_TRUE(composited.ok()) << composited;
  return result;
}

Frame render_whole(GpuScene& scene, const Camera& camera, const FrameSettings& settings) {
  absl::StatusOr<gpu::RenderResult> result = renderer().render(scene, camera, settings);
  EXPECT_TRUE(result.ok()) << result.status();
  return result.ok() ? std::move(result->frame) : Frame(camera.width, camera.height);
}

std::size_t differing(const std::vector<std::uint32_t>& a, const std::vector<std::uint32_t>& b) {
  std::size_t n = 0;
  for (std::size_t i = 0; i < a.size(); ++i) n += a[i] != b[i];
  return n;
}
std::size_t differing_bits(const std::vector<float>& a, const std::vector<float>& b) {
  std::size_t n = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    n += std::memcmp(&a[i], &b[i], sizeof(float)) != 0;
  }
  return n;
}

// A cluster frame equals one worker's to the bit, and its rays add up: every ray into a
// worker left it once, and (ray passing) every ray that entered the scene ended once.
void expect_same_frame(const ClusterFrame& got, const Frame& expected, Strategy strategy,
                       const std::string& what) {
  ASSERT_EQ(got.frame.pixel_count(), expected.pixel_count()) << what;
  EXPECT_EQ(differing(got.frame.primid, expected.primid), 0u) << what;
  EXPECT_EQ(differing_bits(got.frame.z, expected.z), 0u) << what;
  EXPECT_EQ(got.rays_in, got.rays_out) << what;
  if (strategy == Strategy::kRayPassing) {
    EXPECT_EQ(got.rays_ended, got.rays_started) << what;
  }
}

struct Case {
  std::string name;
  Mesh mesh;
  std::vector<Camera> cameras;
};

std::vector<Camera> orbit(const Mesh& mesh, std::uint32_t size, std::initializer_list<int> views) {
  std::vector<Camera> cameras;
  for (int k : views) cameras.push_back(scene::orbit_camera(mesh.bounds(), k, size, size));
  return cameras;
}

std::vector<Camera> cameras_file(const std::string& relative, std::uint32_t size) {
  absl::StatusOr<std::vector<scene::NamedCamera>> named =
      scene::read_cameras(kScenesDir / relative);
  EXPECT_TRUE(named.ok()) << named.status();
  std::vector<Camera> cameras;
  if (!named.ok()) return cameras;
  for (scene::NamedCamera& n : *named) {
    n.camera.width = size;
    n.camera.height = size;
    cameras.push_back(n.camera);
  }
  return cameras;
}

// How the cluster splits a frame: the strategy, and for ray passing whether the CPU routes
// beside the GPU (the bands of worker/cell_frame.h) or after each whole round.
struct Split {
  Strategy strategy;
  bool overlap;
};
const std::vector<Split> kEverySplit = {
    {Strategy::kRayPassing, true}, {Strategy::kRayPassing, false}, {Strategy::kSortLast, true}};

// Checks every worker count against one worker, for the given traversal/schedule pairs and
// splits. One worker's frames are rendered once and compared with every worker count's.
void expect_exact(const Case& c, const std::vector<std::uint32_t>& worker_counts,
                  const std::vector<FrameSettings>& settings_list,
                  const std::vector<Split>& splits = kEverySplit) {
  gpu::SceneUploadOptions whole_options;
  whole_options.traversals = scene::kAllTraversals;
  absl::StatusOr<std::unique_ptr<GpuScene>> whole = renderer().upload(c.mesh, whole_options);
  ASSERT_TRUE(whole.ok()) << whole.status();
  std::vector<std::vector<Frame>> expected(settings_list.size());
  for (std::size_t s = 0; s < settings_list.size(); ++s) {
    for (const Camera& camera : c.cameras) {
      expected[s].push_back(render_whole(**whole, camera, settings_list[s]));
    }
  }
  // The hierarchy's frames are DDA's to the bit (the same hits), so a cluster's bvh frame that
  // equals one worker's equals DDA's too.
  for (std::size_t s = 0; s < settings_list.size(); ++s) {
    if (settings_list[s].traversal != Traversal::kBvh) continue;
    const FrameSettings dda{Traversal::kDda, settings_list[s].schedule};
    for (std::size_t v = 0; v < c.cameras.size(); ++v) {
      const Frame dda_frame = render_whole(**whole, c.cameras[v], dda);
      const std::string what =
          fmt::format("{} camera {}, bvh against dda, {}", c.name, v, gpu::to_string(dda.schedule));
      EXPECT_EQ(differing(dda_frame.primid, expected[s][v].primid), 0u) << what;
      EXPECT_EQ(differing_bits(dda_frame.z, expected[s][v].z), 0u) << what;
    }
  }
  // Every worker count with every traversal uploaded, then the first with the hierarchy alone
  // (no grid: its coverage proxies come from the triangles) where the settings walk it.
  struct Upload {
    std::uint32_t workers;
    std::vector<Traversal> traversals;
  };
  std::vector<Upload> uploads;
  for (std::uint32_t workers : worker_counts) uploads.push_back({workers, scene::kAllTraversals});
  if (std::any_of(settings_list.begin(), settings_list.end(),
                  [](const FrameSettings& s) { return s.traversal == Traversal::kBvh; })) {
    uploads.push_back({worker_counts.front(), {Traversal::kBvh}});
  }
  for (const auto& [workers, traversals] : uploads) {
    const LocalCluster cluster = make_cluster(c.mesh, workers, traversals);
    ASSERT_EQ(cluster.cells.size(), workers);
    for (std::size_t s = 0; s < settings_list.size(); ++s) {
      const FrameSettings& settings = settings_list[s];
      if (std::find(traversals.begin(), traversals.end(), settings.traversal) == traversals.end()) {
        continue;
      }
      for (std::size_t v = 0; v < c.cameras.size(); ++v) {
        for (const Split& split : splits) {
          const ClusterFrame got =
              render_cluster(cluster, c.cameras[v], settings, split.strategy, split.overlap);
          const std::string what =
              fmt::format("{} camera {} with {} workers, {} {} {}{}{}", c.name, v, workers,
                          scene::to_string(settings.traversal), gpu::to_string(settings.schedule),
                          to_string(split.strategy), split.overlap ? "" : " without overlap",
                          traversals.size() == 1 ? ", uploaded alone" : "");
          expect_same_frame(got, expected[s][v], split.strategy, what);
        }
      }
    }
  }
}

const std::vector<FrameSettings> kEveryTraversalSinglePass = {
    {Traversal::kDda, Schedule::kSinglePass},
    {Traversal::kProximityClouds, Schedule::kSinglePass},
    {Traversal::kAnisotropicChessboard, Schedule::kSinglePass},
    {Traversal::kExtendedAnisotropicChessboard, Schedule::kSinglePass},
    {Traversal::kBvh, Schedule::kSinglePass}};
const std::vector<FrameSettings> kMultiPass = {
    {Traversal::kDda, Schedule::kMultiPass},
    {Traversal::kExtendedAnisotropicChessboard, Schedule::kMultiPass}};
// Every traversal in both schedules.
const std::vector<FrameSettings> kEverySetting = [] {
  std::vector<FrameSettings> every;
  for (Traversal t : scene::kAllTraversals) {
    for (Schedule s : {Schedule::kSinglePass, Schedule::kMultiPass}) every.push_back({t, s});
  }
  return every;
}();

TEST(LocalCluster, BunnyOrbitIsExactForAnyWorkerCount) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const Case c{"bunny", bunny, orbit(bunny, 64, {0, 7, 20})};
  expect_exact(c, {1, 2, 3, 4, 5, 8}, kEveryTraversalSinglePass);
}

TEST(LocalCluster, MultiPassIsExactToo) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const Case c{"bunny", bunny, orbit(bunny, 64, {3})};
  expect_exact(c, {1, 3, 4}, kMultiPass);
}

TEST(LocalCluster, LatticeIsExact) {
  const Mesh lattice = scene::make_lattice(6);
  const Case c{"lattice", lattice, orbit(lattice, 64, {0, 5})};
  expect_exact(c, {2, 5, 8}, kEveryTraversalSinglePass);
}

// Rays exactly along split planes, faces in the box's faces, cameras inside the scene. Each
// hard scene with its own cameras: at 2 to 4 workers the default, the fastest grid traversal
// and the hierarchy with every split; and, for all but the tilted grid, at 2 and 5 workers every
// traversal in both schedules with both strategies (tests/cluster checks these cases' transport
// over MPI). A test per scene and check, so that ctest spreads them over the cores.
struct HardCase {
  const char* name;  // the scene
  const char* ply;
  const char* cams;
  std::vector<std::uint32_t> workers;
  std::vector<FrameSettings> settings;
  std::vector<Split> splits;
};

// The case as test names give it: "stadium_every_setting_5" (the worker counts last).
std::string name_of(const HardCase& h) {
  return fmt::format("{}_{}_{}", h.name, h.settings.size() > 3 ? "every_setting" : "fastest",
                     fmt::join(h.workers, "_"));
}
void PrintTo(const HardCase& h, std::ostream* out) { *out << name_of(h); }

class HardCase_ : public ::testing::TestWithParam<HardCase> {};

TEST_P(HardCase_, IsExact) {
  const HardCase& h = GetParam();
  const Mesh mesh = testing::load_scene(h.ply);
  const Case c{h.ply, mesh, cameras_file(h.cams, 48)};
  expect_exact(c, h.workers, h.settings, h.splits);
}

std::vector<HardCase> hard_cases() {
  const std::vector<FrameSettings> fastest = {
      {Traversal::kDda, Schedule::kSinglePass},
      {Traversal::kExtendedAnisotropicChessboard, Schedule::kSinglePass},
      {Traversal::kBvh, Schedule::kSinglePass}};
  const std::vector<Split> both_strategies = {{Strategy::kRayPassing, true},
                                              {Strategy::kSortLast, true}};
  std::vector<HardCase> cases;
  for (const auto& [name, ply, cams] :
       {std::tuple{"cube", "hard/cube.ply", "hard/cube.cams"},
        std::tuple{"grid_flat", "hard/grid_flat.ply", "hard/grid_flat.cams"},
        std::tuple{"grid_tilted", "hard/grid_tilted.ply", "hard/grid_tilted.cams"},
        std::tuple{"stadium", "hard/stadium.ply", "hard/stadium.cams"}}) {
    cases.push_back({name, ply, cams, {2, 3, 4}, fastest, kEverySplit});
    if (std::string_view(name) != "grid_tilted") {
      for (std::uint32_t workers : {2u, 5u}) {
        cases.push_back({name, ply, cams, {workers}, kEverySetting, both_strategies});
      }
    }
  }
  return cases;
}

// ctest names each case by its PrintTo: LocalCluster/HardCase_.IsExact/stadium_every_setting_5.
INSTANTIATE_TEST_SUITE_P(LocalCluster, HardCase_, ::testing::ValuesIn(hard_cases()));

// Balance (worker/balance.h): the frame is the same whoever casts a cell's rays. Assignments
// the planner would not make are planted beside the planner's own, over one worker's frame.
Placement every_worker_holds_every_cell(std::uint32_t cells) {
  Placement placement = Placement::primaries(cells);
  for (std::uint32_t c = 0; c < cells; ++c) {
    for (std::uint32_t w = 0; w < cells; ++w) {
      if (w != c) placement.holders[c].push_back(w);
    }
  }
  return placement;
}

// Pieces of `piece` pixels dealt to `workers` in turn.
CellSplit dealt(std::uint32_t pixels, std::uint32_t piece,
                const std::vector<std::uint32_t>& workers) {
  CellSplit split;
  for (std::uint32_t end = piece, k = 0; end - piece < pixels; end += piece, ++k) {
    split.ends.push_back(std::min(end, pixels));
    split.workers.push_back(workers[k % workers.size()]);
  }
  return split;
}

struct NamedAssignment {
  std::string name;
  Assignment assignment;
};

std::vector<NamedAssignment> planted_assignments(const LocalCluster& cluster, const Camera& camera,
                                                 Strategy strategy) {
  const auto cells = static_cast<std::uint32_t>(cluster.cells.size());
  const std::uint32_t pixels = camera.width * camera.height;
  std::vector<NamedAssignment> out;
  {  // Cell 0's rays three ways, in small pieces dealt in turn.
    Assignment a{Placement::primaries(cells), {}};
    a.placement.holders[0] = {0, 1, 2};
    a.split.cells.resize(cells);
    a.split.cells[0] = dealt(pixels, 37, {2, 0, 1});
    out.push_back({"cell 0 split three ways", a});
  }
  {  // Every ray of cells 0 and 1 on a replica, none on their own workers.
    Assignment a{Placement::primaries(cells), {}};
    a.placement.holders[0] = {0, cells - 1};
    a.placement.holders[1] = {1, 2};
    a.split.cells.resize(cells);
    a.split.cells[0] = {{pixels}, {cells - 1}};
    a.split.cells[1] = {{pixels}, {2}};
    out.push_back({"cells 0 and 1 all on their replicas", a});
  }
  {  // Every cell everywhere, at random.
    Assignment a{every_worker_holds_every_cell(cells), {}};
    std::mt19937 rng(cells * 7919 + pixels);
    a.split.cells.resize(cells);
    for (CellSplit& split : a.split.cells) {
      for (std::uint32_t end = 0; end < pixels;) {
        end = std::min(pixels, end + 1 + static_cast<std::uint32_t>(rng() % 300));
        split.ends.push_back(end);
        split.workers.push_back(static_cast<std::uint32_t>(rng() % cells));
      }
    }
    out.push_back({"every cell everywhere at random", a});
  }
  absl::StatusOr<scene::RayRouter> router =
      scene::RayRouter::create(cluster.tree, gpu::rebasing_origin(cluster.tree.root_box), camera);
  EXPECT_TRUE(router.ok()) << router.status();
  if (!router.ok()) return out;
  {  // The planner's, by the ray counts alone and with a cost model where cell 0 is dear.
    BalancePlanner planner(cells, cells);
    const Placement full = every_worker_holds_every_cell(cells);
    out.push_back({"the planner's without history", {full, planner.plan(*router, full, strategy)}});
    std::vector<CellWork> work;
    for (std::uint32_t c = 0; c < cells; ++c) work.push_back({c, 1000, 300, c == 0 ? 90.0 : 3.0});
    planner.record(work, {});
    out.push_back({"the planner's with history", {full, planner.plan(*router, full, strategy)}});
    // A chain: cell c on workers c and c + 1.
    const Placement chain =
        plan_replicas(Placement::primaries(cells), std::vector<std::uint64_t>(cells, 10),
                      std::vector<std::uint64_t>(cells, 10));
    out.push_back({"the planner's over a chain", {chain, planner.plan(*router, chain, strategy)}});
  }
  return out;
}

void expect_assignments_exact(const Case& c, std::uint32_t workers,
                              const std::vector<FrameSettings>& settings_list) {
  gpu::SceneUploadOptions whole_options;
  whole_options.traversals = scene::kAllTraversals;
  absl::StatusOr<std::unique_ptr<GpuScene>> whole = renderer().upload(c.mesh, whole_options);
  ASSERT_TRUE(whole.ok()) << whole.status();
  const LocalCluster cluster = make_cluster(c.mesh, workers);
  ASSERT_EQ(cluster.cells.size(), workers);
  for (const FrameSettings& settings : settings_list) {
    for (std::size_t v = 0; v < c.cameras.size(); ++v) {
      const Frame expected = render_whole(**whole, c.cameras[v], settings);
      for (const Split& split : kEverySplit) {
        for (const NamedAssignment& a :
             planted_assignments(cluster, c.cameras[v], split.strategy)) {
          const ClusterFrame got = render_cluster(cluster, c.cameras[v], settings, split.strategy,
                                                  split.overlap, &a.assignment);
          const std::string what = fmt::format(
              "{} camera {} with {} workers, {}, {} {} {}{}", c.name, v, workers, a.name,
              scene::to_string(settings.traversal), gpu::to_string(settings.schedule),
              to_string(split.strategy), split.overlap ? "" : " without overlap");
          expect_same_frame(got, expected, split.strategy, what);
        }
      }
    }
  }
}

// Who casts a ray is the CPU's routing, the same for every kernel: the default and the fastest
// traversals here, and every traversal of both schedules under balance over MPI
// (Cluster.BunnyIsExactForEveryWorkerCount runs with replicas).
TEST(LocalCluster, BalancedAssignmentsAreExact) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const Case c{"bunny", bunny, orbit(bunny, 64, {0, 20})};
  const std::vector<FrameSettings> fastest = {
      {Traversal::kDda, Schedule::kSinglePass},
      {Traversal::kExtendedAnisotropicChessboard, Schedule::kSinglePass},
      {Traversal::kBvh, Schedule::kSinglePass}};
  for (std::uint32_t workers : {3u, 5u}) expect_assignments_exact(c, workers, fastest);
  expect_assignments_exact(c, 4, {{Traversal::kDda, Schedule::kMultiPass}});
}

// The hard scenes with their own cameras, at 4 workers, with the default and the fastest
// traversals (the stadium, whose crowded cell makes every frame dear, with the default only and
// two of its cameras: one beside the bunny, the telephoto): a test per scene, so that ctest
// spreads them.
struct BalancedHardCase {
  const char* name;
  const char* ply;
  const char* cams;
  std::vector<FrameSettings> settings;
  std::vector<std::size_t> views = {};  // of the cameras file's; empty: every one
};
void PrintTo(const BalancedHardCase& h, std::ostream* out) { *out << h.name; }

class BalancedHardCase_ : public ::testing::TestWithParam<BalancedHardCase> {};

TEST_P(BalancedHardCase_, IsExact) {
  const BalancedHardCase& h = GetParam();
  const Mesh mesh = testing::load_scene(h.ply);
  std::vector<Camera> cameras = cameras_file(h.cams, 48);
  if (!h.views.empty()) {
    std::vector<Camera> chosen;
    for (std::size_t v : h.views) {
      ASSERT_LT(v, cameras.size());
      chosen.push_back(cameras[v]);
    }
    cameras = chosen;
  }
  const Case c{h.ply, mesh, cameras};
  expect_assignments_exact(c, 4, h.settings);
}

const std::vector<FrameSettings> kDefaultAndFastest = {
    {Traversal::kDda, Schedule::kSinglePass},
    {Traversal::kExtendedAnisotropicChessboard, Schedule::kSinglePass}};

INSTANTIATE_TEST_SUITE_P(
    LocalCluster, BalancedHardCase_,
    ::testing::Values(BalancedHardCase{"cube", "hard/cube.ply", "hard/cube.cams",
                                       kDefaultAndFastest},
                      BalancedHardCase{"grid_flat", "hard/grid_flat.ply", "hard/grid_flat.cams",
                                       kDefaultAndFastest},
                      BalancedHardCase{"stadium",
                                       "hard/stadium.ply",
                                       "hard/stadium.cams",
                                       {{Traversal::kDda, Schedule::kSinglePass}},
                                       {0, 4}}),
    [](const auto& param) { return std::string(param.param.name); });

// Leaves finer than workers (scene/bsp.h): the frame is one worker's for any K, any map of the
// leaves to workers, replicas of single leaves split among their holders, and local
// continuation on or off (worker/part_frame.h). With it on, rays go on between a worker's own
// leaves within the round, so a frame takes no more rounds than with it off. A test per K, so
// that ctest spreads them.
class Leaves_ : public ::testing::TestWithParam<std::uint32_t> {};

// Every cell on a worker drawn at random, each of the workers owning one at least.
Placement scrambled(std::uint32_t cells, std::uint32_t workers, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::vector<std::uint32_t> owner(cells);
  for (std::uint32_t c = 0; c < cells; ++c) {
    owner[c] = c < workers ? c : static_cast<std::uint32_t>(rng() % workers);
  }
  std::shuffle(owner.begin(), owner.end(), rng);
  return Placement::owned(owner);
}

TEST_P(Leaves_, AreExactForAnyOwnershipAndContinuation) {
  const std::uint32_t leaves = GetParam();
  constexpr std::uint32_t kWorkers = 3;
  const Mesh bunny = testing::load_scene("bunny.ply");
  const std::vector<Camera> cameras = orbit(bunny, 48, {0, 20});
  gpu::SceneUploadOptions whole_options;
  whole_options.traversals = scene::kAllTraversals;
  absl::StatusOr<std::unique_ptr<GpuScene>> whole = renderer().upload(bunny, whole_options);
  ASSERT_TRUE(whole.ok()) << whole.status();
  const LocalCluster cluster = make_cluster(bunny, kWorkers, scene::kAllTraversals, leaves);
  const auto cells = static_cast<std::uint32_t>(cluster.cells.size());
  ASSERT_EQ(cells, kWorkers * leaves);
  // The maps: leaves nested in their workers' cells, the same with room for two leaves of
  // replica each (split by the planner), and leaves scrambled over the workers.
  const Placement nested = Placement::primaries(cells, leaves);
  const Placement replicated = plan_replicas(nested, std::vector<std::uint64_t>(cells, 10),
                                             std::vector<std::uint64_t>(kWorkers, 20));
  ASSERT_EQ(replicated.replica_count(), 2u * kWorkers);
  const Placement shuffled = scrambled(cells, kWorkers, 7 * leaves);
  const std::vector<FrameSettings> every = [] {
    std::vector<FrameSettings> s = kEveryTraversalSinglePass;
    s.insert(s.end(), kMultiPass.begin(), kMultiPass.end());
    return s;
  }();
  for (const Camera& camera : cameras) {
    for (const FrameSettings& settings : every) {
      const Frame expected = render_whole(**whole, camera, settings);
      for (const Split& split : kEverySplit) {
        absl::StatusOr<scene::RayRouter> router = scene::RayRouter::create(
            cluster.tree, gpu::rebasing_origin(cluster.tree.root_box), camera);
        ASSERT_TRUE(router.ok()) << router.status();
        BalancePlanner planner(cells, kWorkers);
        const std::vector<NamedAssignment> maps = {
            {"nested", {nested, RaySplit::primaries(nested)}},
            {"nested with replicas",
             {replicated, planner.plan(*router, replicated, split.strategy)}},
            {"scrambled", {shuffled, RaySplit::primaries(shuffled)}}};
        for (const NamedAssignment& map : maps) {
          int rounds[2] = {0, 0};
          for (bool local : {false, true}) {
            const ClusterFrame got = render_cluster(cluster, camera, settings, split.strategy,
                                                    split.overlap, &map.assignment, local);
            const std::string what =
                fmt::format("{} leaves a cell, {}, {} {} {}{}, local continuation {}", leaves,
                            map.name, scene::to_string(settings.traversal),
                            gpu::to_string(settings.schedule), to_string(split.strategy),
                            split.overlap ? "" : " without overlap", local ? "on" : "off");
            expect_same_frame(got, expected, split.strategy, what);
            // Nested leaves pass rays among a worker's own: these go on within the round.
            if (local && leaves > 1 && map.name == "nested" &&
                split.strategy == Strategy::kRayPassing) {
              EXPECT_GT(got.rays_continued, 0u) << what;
            }
            rounds[local] = got.rounds;
          }
          EXPECT_LE(rounds[1], rounds[0]) << leaves << " leaves, " << map.name;
        }
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(LocalCluster, Leaves_, ::testing::Values(1u, 2u, 4u, 8u));

// A camera whose eye is inside a cell, and one looking along the first split plane.
TEST(LocalCluster, EyeInsideACellAndRaysAlongASplitPlane) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  absl::StatusOr<scene::BspTree> tree =
      scene::build_bsp(scene::representative_points(bunny), bunny.bounds(), 2);
  ASSERT_TRUE(tree.ok());
  const scene::BspNode& root = tree->nodes.front();
  const glm::dvec3 centre = bunny.bounds().center();
  Camera inside = scene::orbit_camera(bunny.bounds(), 4, 64, 64);
  inside.eye = centre + 0.1 * (inside.eye - centre);
  Camera along = scene::orbit_camera(bunny.bounds(), 0, 64, 64);
  along.eye[root.axis] = root.plane;
  along.target = centre;
  along.target[root.axis] = root.plane;
  if (root.axis == 1) along.up = glm::dvec3(1.0, 0.0, 0.0);
  const Case c{"bunny (hard cameras)", bunny, {inside, along}};
  expect_exact(c, {2, 3, 5}, kEveryTraversalSinglePass);
}

TEST(Composite, APixelFromTwoCellsIsAnError) {
  FinishedPixels a;
  a.pixels = {3};
  a.primid = {7};
  a.z = {1.0f};
  a.rgb = {glm::vec3(0.5f)};
  const std::vector<FinishedPixels> cells = {a, a};
  Frame frame;
  const absl::Status status = composite(Strategy::kRayPassing, cells, 2, 2, frame);
  EXPECT_EQ(status.code(), absl::StatusCode::kInternal);
  EXPECT_NE(std::string(status.message()).find("pixel (1, 1) came from parts 0 and 1"),
            std::string::npos)
      << status;
}

TEST(Composite, SortLastKeepsTheNearestThenTheLowerId) {
  FinishedPixels a, b;
  a.pixels = {0, 1};
  a.primid = {5, 9};
  a.z = {2.0f, 2.0f};
  a.rgb = {glm::vec3(0.1f), glm::vec3(0.1f)};
  a.t = {2.0f, 2.0f};
  b.pixels = {0, 1};
  b.primid = {6, 4};
  b.z = {1.0f, 2.0f};
  b.rgb = {glm::vec3(0.2f), glm::vec3(0.2f)};
  b.t = {1.0f, 2.0f};
  const std::vector<FinishedPixels> cells = {a, b};
  Frame frame;
  ASSERT_TRUE(composite(Strategy::kSortLast, cells, 2, 1, frame).ok());
  EXPECT_EQ(frame.primid[0], 6u);  // nearer
  EXPECT_EQ(frame.primid[1], 4u);  // a tie: the lower id
}

TEST(CellFrame, ReceivingARayTwiceIsAnError) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const LocalCluster cluster = make_cluster(bunny, 2);
  ASSERT_NE(cluster.cells[1], nullptr);
  const Camera camera = scene::orbit_camera(bunny.bounds(), 0, 16, 16);
  absl::StatusOr<scene::RayRouter> router =
      scene::RayRouter::create(cluster.tree, cluster.cells[1]->origin(), camera);
  ASSERT_TRUE(router.ok());
  const FrameRequest request{camera, {}, Strategy::kRayPassing, true, false};
  CellFrame frame(renderer(), cluster.cells[1].get(), 1, *router, request);
  const std::vector<std::uint32_t> ids = {5, 9};
  EXPECT_TRUE(frame.receive(ids, 0).ok());
  EXPECT_EQ(frame.receive(ids, 0).code(), absl::StatusCode::kInternal);
  const std::vector<std::uint32_t> outside = {256};
  EXPECT_EQ(frame.receive(outside, 0).code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace shardcast::worker
