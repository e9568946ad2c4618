// The GPU caster against the float64 reference (scene/reference_caster.h): the bunny orbit and
// every hard case of shared/scenes/README.md, every traversal, the re-basing of far scenes, and
// the refusals (memory budget, bad cameras).
//
// Bounds (the issue's): no pixel where one caster hits and the other misses on the closed cube
// and the bunny; primid mismatches below 1e-4 of the pixels; Z relative error p99 below 1e-5;
// all traversals give identical primid buffers.

#include <fmt/format.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <glm/vec2.hpp>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <span>
#include <string>
#include <vector>

#include "gpu/kernels/layout.h"
#include "gpu/renderer.h"
#include "gpu/upload_plan.h"
#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/generators.h"
#include "scene/grid.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "scene/reference_caster.h"
#include "tests/support/scenes.h"
#include "tests/support/shared_renderer.h"

namespace shardcast::gpu {
namespace {

using scene::Camera;
using scene::Frame;
using scene::Mesh;
using scene::Traversal;

using shardcast::testing::kScenesDir;
constexpr double kPrimidMismatchBound = 1e-4;
constexpr double kZErrorP99Bound = 1e-5;

Renderer& renderer() { return testing::shared_renderer(); }

std::unique_ptr<GpuScene> upload(const Mesh& mesh, SceneUploadOptions options = {}) {
  absl::StatusOr<std::unique_ptr<GpuScene>> scene = renderer().upload(mesh, options);
  EXPECT_TRUE(scene.ok()) << scene.status();
  return scene.ok() ? *std::move(scene) : nullptr;
}

Frame render(GpuScene& scene, const Camera& camera, Traversal traversal,
             Schedule schedule = Schedule::kSinglePass) {
  absl::StatusOr<RenderResult> result = renderer().render(scene, camera, {traversal, schedule});
  EXPECT_TRUE(result.ok()) << result.status();
  return result.ok() ? std::move(result->frame) : Frame(camera.width, camera.height);
}

Frame reference(const Mesh& mesh, const scene::Bvh& bvh, const Camera& camera) {
  absl::StatusOr<Frame> frame = scene::render_reference(mesh, bvh, camera);
  EXPECT_TRUE(frame.ok()) << frame.status();
  return frame.ok() ? *std::move(frame) : Frame(camera.width, camera.height);
}

// Totals over a set of frames, so bounds apply to a scene's cameras together.
struct Tally {
  std::size_t pixels = 0;
  std::size_t primid_mismatches = 0;
  std::size_t hit_miss_mismatches = 0;
  double worst_z_p99 = 0.0;

  void add(const scene::FrameDifference& d) {
    pixels += d.pixels;
    primid_mismatches += d.primid_mismatches;
    hit_miss_mismatches += d.hit_miss_mismatches;
    worst_z_p99 = std::max(worst_z_p99, d.z_relative_error_p99);
  }
  double mismatch_fraction() const {
    return pixels == 0 ? 0.0 : static_cast<double>(primid_mismatches) / static_cast<double>(pixels);
  }
};

std::string describe(const scene::FrameDifference& d) {
  return fmt::format("{} primid mismatches, {} hit/miss, Z p99 {:.3g} max {:.3g} over {} px",
                     d.primid_mismatches, d.hit_miss_mismatches, d.z_relative_error_p99,
                     d.z_relative_error_max, d.pixels);
}

void expect_identical_primids(const Frame& expected, const Frame& actual, const std::string& what) {
  const scene::FrameDifference d = scene::compare(expected, actual);
  EXPECT_EQ(d.primid_mismatches, 0u) << what << ": " << describe(d);
}

constexpr std::uint32_t kScheduleCheckSide = 128;

// The camera with its longer side at most `side` pixels, the aspect kept.
Camera reduced(Camera camera, std::uint32_t side) {
  const std::uint32_t longer = std::max(camera.width, camera.height);
  if (longer <= side) return camera;
  camera.width = std::max<std::uint32_t>(1, camera.width * side / longer);
  camera.height = std::max<std::uint32_t>(1, camera.height * side / longer);
  return camera;
}

// The same frame exactly: primid, Z and RGB (the multi-pass schedule's and the single-pass
// one's, the hierarchy's and DDA's).
void expect_identical_frames(const Frame& expected, const Frame& actual, const std::string& what) {
  EXPECT_EQ(expected.primid, actual.primid) << what;
  EXPECT_EQ(expected.z, actual.z) << what;
  EXPECT_EQ(expected.rgb, actual.rgb) << what;
}

// Renders every camera with DDA and checks it against the reference, then the other grid
// traversals against DDA, primid for primid, the hierarchy's against DDA to the bit (primid, Z
// and RGB: the same hit is the same frame), and every traversal through the multi-pass
// schedule against the single-pass one. Returns the DDA tally.
Tally check_scene(const std::string& name, const Mesh& mesh,
                  const std::vector<scene::NamedCamera>& cameras, bool watertight) {
  const scene::Bvh bvh = scene::Bvh::build(mesh);
  SceneUploadOptions every_traversal;
  every_traversal.traversals = scene::kAllTraversals;
  const std::unique_ptr<GpuScene> gpu_scene = upload(mesh, every_traversal);
  // The hierarchy uploaded alone builds no grid: its coverage proxies come from the triangles.
  SceneUploadOptions hierarchy_only;
  hierarchy_only.traversals = {Traversal::kBvh};
  const std::unique_ptr<GpuScene> bvh_scene = upload(mesh, hierarchy_only);
  Tally tally;
  if (gpu_scene == nullptr || bvh_scene == nullptr) return tally;
  for (const scene::NamedCamera& named : cameras) {
    const Frame expected = reference(mesh, bvh, named.camera);
    const Frame dda = render(*gpu_scene, named.camera, Traversal::kDda);
    const scene::FrameDifference d = scene::compare(dda, expected);
    tally.add(d);
    std::printf("  %s %s: %s\n", name.c_str(), named.name.c_str(), describe(d).c_str());
    if (watertight) {
      EXPECT_EQ(d.hit_miss_mismatches, 0u) << name << " " << named.name;
    }
    EXPECT_LT(d.z_relative_error_p99, kZErrorP99Bound) << name << " " << named.name;
    for (Traversal t : {Traversal::kProximityClouds, Traversal::kAnisotropicChessboard,
                        Traversal::kExtendedAnisotropicChessboard}) {
      expect_identical_primids(dda, render(*gpu_scene, named.camera, t),
                               fmt::format("{} {} {}", name, named.name, scene::to_string(t)));
    }
    expect_identical_frames(dda, render(*gpu_scene, named.camera, Traversal::kBvh),
                            fmt::format("{} {} bvh", name, named.name));
    expect_identical_frames(dda, render(*bvh_scene, named.camera, Traversal::kBvh),
                            fmt::format("{} {} bvh uploaded alone", name, named.name));
    // Both schedules, every traversal, at a reduced size (the suite's time): the same frame.
    const Camera small = reduced(named.camera, kScheduleCheckSide);
    for (Traversal t : scene::kAllTraversals) {
      expect_identical_frames(render(*gpu_scene, small, t, Schedule::kSinglePass),
                              render(*gpu_scene, small, t, Schedule::kMultiPass),
                              fmt::format("{} {} {} at {}x{}", name, named.name,
                                          scene::to_string(t), small.width, small.height));
    }
  }
  EXPECT_LT(tally.mismatch_fraction(), kPrimidMismatchBound)
      << name << ": " << tally.primid_mismatches << " of " << tally.pixels << " pixels";
  return tally;
}

std::vector<scene::NamedCamera> cameras_of(const std::string& relative) {
  absl::StatusOr<std::vector<scene::NamedCamera>> cameras =
      scene::read_cameras(kScenesDir / relative);
  EXPECT_TRUE(cameras.ok()) << cameras.status();
  return cameras.ok() ? *std::move(cameras) : std::vector<scene::NamedCamera>();
}

std::vector<scene::NamedCamera> orbit(const Mesh& mesh, std::vector<int> views,
                                      std::uint32_t size) {
  std::vector<scene::NamedCamera> cameras;
  for (int k : views) {
    cameras.push_back(
        {fmt::format("view_{:02d}", k), scene::orbit_camera(mesh.bounds(), k, size, size)});
  }
  return cameras;
}

std::vector<int> all_views() {
  std::vector<int> views;
  for (int k = 0; k < scene::kOrbitViews; ++k) views.push_back(k);
  return views;
}

TEST(Device, ReportsWhatItRunsOn) {
  const DeviceInfo& info = renderer().device();
  EXPECT_FALSE(info.renderer.empty());
  EXPECT_FALSE(info.egl_platform.empty());
  EXPECT_GE(info.max_shader_storage_block_size, std::int64_t{1} << 24);
  std::printf("  %s: %s / %s\n", info.egl_platform.c_str(), info.renderer.c_str(),
              info.version.c_str());
}

TEST(Reference, BunnyOrbitAt256) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok()) << bunny.status();
  check_scene("bunny", *bunny, orbit(*bunny, all_views(), 256), /*watertight=*/true);
}

TEST(Reference, CubeHardCases) {
  const Mesh cube = testing::load_scene("hard/cube.ply");
  std::vector<scene::NamedCamera> cameras = cameras_of("hard/cube.cams");
  for (const scene::NamedCamera& c : orbit(cube, {0, 4, 13}, 255)) cameras.push_back(c);
  check_scene("cube", cube, cameras, /*watertight=*/true);

  // The README's answers at the centres.
  const std::unique_ptr<GpuScene> gpu_scene = upload(cube);
  ASSERT_NE(gpu_scene, nullptr);
  for (const scene::NamedCamera& named : cameras) {
    const Frame frame = render(*gpu_scene, named.camera, Traversal::kDda);
    const std::uint32_t cx = frame.width / 2, cy = frame.height / 2;
    if (named.name == "cube_face_diag") {
      EXPECT_EQ(frame.primid[frame.index(cx, cy)], 8u);
      EXPECT_EQ(frame.z[frame.index(cx, cy)], 4.0f);
    } else if (named.name == "cube_edge" || named.name == "cube_edge_tele") {
      for (std::uint32_t x = 0; x < frame.width; ++x) {
        const std::uint32_t id = frame.primid[frame.index(x, cy)];
        if (id != scene::kNoTriangle) {
          EXPECT_EQ(id, 0u) << named.name << " x " << x;
        }
      }
    } else if (named.name == "cube_vertex" || named.name == "cube_vertex_tele") {
      EXPECT_EQ(frame.primid[frame.index(cx, cy)], 0u) << named.name;
    }
  }
}

TEST(Reference, CubeFilesInOtherFormatsRenderAlike) {
  const std::vector<scene::NamedCamera> cameras = cameras_of("hard/cube.cams");
  const std::unique_ptr<GpuScene> cube = upload(testing::load_scene("hard/cube.ply"));
  ASSERT_NE(cube, nullptr);
  for (const char* other : {"hard/cube_ascii.ply", "hard/cube_be_double.ply"}) {
    const std::unique_ptr<GpuScene> gpu_scene = upload(testing::load_scene(other));
    ASSERT_NE(gpu_scene, nullptr);
    for (const scene::NamedCamera& named : cameras) {
      const Frame a = render(*cube, named.camera, Traversal::kDda);
      const Frame b = render(*gpu_scene, named.camera, Traversal::kDda);
      EXPECT_EQ(a.primid, b.primid) << other << " " << named.name;
      EXPECT_EQ(a.z, b.z) << other << " " << named.name;
    }
  }
}

TEST(Reference, FlatAndTiltedGrids) {
  check_scene("grid_flat", testing::load_scene("hard/grid_flat.ply"),
              cameras_of("hard/grid_flat.cams"),
              /*watertight=*/false);
  check_scene("grid_tilted", testing::load_scene("hard/grid_tilted.ply"),
              cameras_of("hard/grid_tilted.cams"),
              /*watertight=*/false);
}

// Rays from random eyes, inside the scene's box and outside it, through a soup of random
// triangles that cross one another: the hierarchy's frames are DDA's to the bit, and both find
// what a brute-force test of every triangle finds (the reference's watertight test in double,
// the nearest t > 0, ties to the lower id), within the reference's bounds.
TEST(Bvh, RandomRaysFindWhatABruteForceTestFinds) {
  std::mt19937 random(20261224);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const auto point = [&] { return glm::dvec3(unit(random), unit(random), unit(random)); };
  Mesh soup;
  constexpr std::uint32_t kTriangles = 1500;
  for (std::uint32_t t = 0; t < kTriangles; ++t) {
    const glm::dvec3 centre = point();
    const double size = 0.02 + 0.2 * unit(random);
    for (int k = 0; k < 3; ++k) {
      soup.positions.push_back(glm::dvec3(glm::vec3(centre + size * (point() - 0.5))));
    }
    soup.triangles.push_back({3 * t, 3 * t + 1, 3 * t + 2});
  }
  SceneUploadOptions every_traversal;
  every_traversal.traversals = scene::kAllTraversals;
  const std::unique_ptr<GpuScene> gpu_scene = upload(soup, every_traversal);
  ASSERT_NE(gpu_scene, nullptr);
  Tally tally;
  for (int c = 0; c < 8; ++c) {
    Camera camera;
    camera.eye = -0.5 + 2.0 * point();  // a third of them inside the unit box
    camera.target = point();
    camera.fov_y_deg = 20.0 + 70.0 * unit(random);
    camera.width = 64;
    camera.height = 48;
    if (!scene::validate(camera).ok()) continue;
    const Frame bvh = render(*gpu_scene, camera, Traversal::kBvh);
    expect_identical_frames(render(*gpu_scene, camera, Traversal::kDda), bvh,
                            fmt::format("camera {}", c));
    Frame expected(camera.width, camera.height);
    const scene::CameraBasis basis = scene::basis(camera);
    for (std::uint32_t y = 0; y < camera.height; ++y) {
      for (std::uint32_t x = 0; x < camera.width; ++x) {
        const scene::Ray ray{camera.eye, scene::ray_direction(basis, camera, x, y)};
        double best_t = std::numeric_limits<double>::infinity();
        std::uint32_t best_id = scene::kNoTriangle;
        for (std::uint32_t t = 0; t < kTriangles; ++t) {
          const glm::uvec3 tri = soup.triangles[t];
          const std::optional<scene::TriangleHit> hit = scene::intersect_triangle(
              ray, soup.positions[tri.x], soup.positions[tri.y], soup.positions[tri.z]);
          if (hit && (hit->t < best_t || (hit->t == best_t && t < best_id))) {
            best_t = hit->t;
            best_id = t;
          }
        }
        expected.primid[expected.index(x, y)] = best_id;
        expected.z[expected.index(x, y)] = static_cast<float>(best_t);
      }
    }
    const scene::FrameDifference d = scene::compare(bvh, expected);
    std::printf("  soup camera %d: %s\n", c, describe(d).c_str());
    EXPECT_EQ(d.hit_miss_mismatches, 0u) << "camera " << c;
    EXPECT_LT(d.z_relative_error_p99, kZErrorP99Bound) << "camera " << c;
    tally.add(d);
  }
  EXPECT_GT(tally.pixels, 0u);
  EXPECT_LT(tally.mismatch_fraction(), kPrimidMismatchBound)
      << tally.primid_mismatches << " of " << tally.pixels << " pixels";
}

// A square camera 2 above (x, y, 0), looking straight down at it.
Camera looking_down_at(glm::dvec2 at, std::uint32_t side, double fov_y_deg) {
  Camera camera;
  camera.eye = {at.x, at.y, 2.0};
  camera.target = {at.x, at.y, 0.0};
  camera.fov_y_deg = fov_y_deg;
  camera.width = side;
  camera.height = side;
  return camera;
}

// Slivers along the square's two diagonals, stacked in depth: every box is the whole square, so
// a ray that misses them all walks the whole hierarchy, more loop iterations than llvmpipe gives
// one shader invocation. The single-pass kernel reports those walks and the frame is cast again
// in passes: it is the multi-pass frame to the bit, and what a float64 reference finds.
TEST(Bvh, AWalkTheDriverCutsShortIsCastAgainInPasses) {
  constexpr std::uint32_t kSlivers = 36000;
  Mesh slivers;
  for (std::uint32_t i = 0; i < kSlivers; ++i) {
    const double z = 0.1 * static_cast<double>(i) / kSlivers;
    const double along = static_cast<double>(i % 997) / 997.0;
    const double width = 1e-3;
    if (i % 2 == 0) {
      slivers.positions.insert(slivers.positions.end(),
                               {{0.0, 0.0, z}, {1.0, 1.0, z}, {along, along + width, z}});
    } else {
      slivers.positions.insert(slivers.positions.end(),
                               {{0.0, 1.0, z}, {1.0, 0.0, z}, {along, 1.0 - along + width, z}});
    }
    slivers.triangles.push_back({3 * i, 3 * i + 1, 3 * i + 2});
  }
  SceneUploadOptions bvh_only;
  bvh_only.traversals = {Traversal::kBvh};
  bvh_only.grid.max_resolution = 4;  // every sliver crosses a fine grid's diagonal cells
  const std::unique_ptr<GpuScene> gpu_scene = upload(slivers, bvh_only);
  ASSERT_NE(gpu_scene, nullptr);
  const Camera camera = looking_down_at({0.5, 0.5}, 8, 30.0);
  absl::StatusOr<RenderResult> single =
      renderer().render(*gpu_scene, camera, {Traversal::kBvh, Schedule::kSinglePass});
  ASSERT_TRUE(single.ok()) << single.status();
  EXPECT_GT(single->stats.walks_cut_short, 0u);
  const Frame passes = render(*gpu_scene, camera, Traversal::kBvh, Schedule::kMultiPass);
  expect_identical_frames(passes, single->frame, "single-pass, cast again, against passes");
  const scene::FrameDifference d =
      scene::compare(single->frame, reference(slivers, scene::Bvh::build(slivers), camera));
  std::printf("  slivers: %s, %llu walks cut short\n", describe(d).c_str(),
              static_cast<unsigned long long>(single->stats.walks_cut_short));
  EXPECT_EQ(d.hit_miss_mismatches, 0u);
  EXPECT_EQ(d.primid_mismatches, 0u);
}

// The compute entry point runs the single-pass kernel's steps from a compute shader: the same
// frames as the fragment kernel, to the bit, for every traversal, with the coverage pass (the
// bunny's orbit) and where it stands aside (the stadium's eyes inside its walls), and the same
// count of hits.
TEST(ComputeEntry, FramesAreTheFragmentKernels) {
  SceneUploadOptions every_traversal;
  every_traversal.traversals = scene::kAllTraversals;
  const Mesh bunny = testing::load_scene("bunny.ply");
  const std::unique_ptr<GpuScene> gpu_scene = upload(bunny, every_traversal);
  ASSERT_NE(gpu_scene, nullptr);
  const Mesh stadium = testing::load_scene("hard/stadium.ply");
  const std::unique_ptr<GpuScene> stadium_scene = upload(stadium, every_traversal);
  ASSERT_NE(stadium_scene, nullptr);
  std::vector<std::pair<GpuScene*, Camera>> views;
  views.push_back({gpu_scene.get(), scene::orbit_camera(bunny.bounds(), 13, 96, 64)});
  // An eye inside the walls (no coverage pass) and the telephoto view.
  const std::vector<scene::NamedCamera> stadium_cameras = cameras_of("hard/stadium.cams");
  ASSERT_GE(stadium_cameras.size(), 2u);
  views.push_back({stadium_scene.get(), reduced(stadium_cameras.front().camera, 96)});
  views.push_back({stadium_scene.get(), reduced(stadium_cameras.back().camera, 96)});
  // A traversal at a time: llvmpipe holds about two single-pass kernels JIT-compiled.
  for (Traversal t : scene::kAllTraversals) {
    for (const auto& [gpu, camera] : views) {
      const Frame fragment = render(*gpu, camera, t);
      renderer().set_entry(gpu::Entry::kCompute);
      absl::StatusOr<RenderResult> compute =
          renderer().render(*gpu, camera, {t, Schedule::kSinglePass});
      renderer().set_entry(gpu::Entry::kFragment);
      ASSERT_TRUE(compute.ok()) << compute.status();
      const std::string what =
          fmt::format("{} at {}x{}", scene::to_string(t), camera.width, camera.height);
      expect_identical_frames(fragment, compute->frame, what);
      std::size_t hits = 0;
      for (std::uint32_t id : fragment.primid) hits += id != scene::kNoTriangle;
      EXPECT_EQ(compute->stats.hits, hits) << what;
    }
  }
  EXPECT_FALSE(gpu::parse_entry("vertex").ok());
}

// The counting kernel (Renderer::count_walks) leaves the frame's primid and Z as they are, and
// counts what each walk does: over one triangle, the hierarchy is a leaf alone, so every ray
// that walks visits one leaf and tests one triangle, and takes no step down.
TEST(Counters, CountingLeavesTheFrameAndCountsWhatEachWalkDoes) {
  SceneUploadOptions every_traversal;
  every_traversal.traversals = scene::kAllTraversals;
  Mesh triangle;
  triangle.positions = {{0.0, 0.0, 0.0}, {1.0, 0.0, 0.0}, {0.0, 1.0, 0.0}};
  triangle.triangles = {{0, 1, 2}};
  const std::unique_ptr<GpuScene> one = upload(triangle, every_traversal);
  ASSERT_NE(one, nullptr);
  const Camera camera = looking_down_at({0.3, 0.3}, 16, 45.0);
  Frame counted;
  absl::StatusOr<gpu::WalkCounts> leaf =
      renderer().count_walks(*one, camera, Traversal::kBvh, counted);
  ASSERT_TRUE(leaf.ok()) << leaf.status();
  EXPECT_GT(leaf->rays, 0u);
  EXPECT_EQ(leaf->steps, 0.0);
  EXPECT_EQ(leaf->visits, 1.0);
  EXPECT_EQ(leaf->tests, 1.0);
  EXPECT_EQ(leaf->tests_block_max_over_mean, 1.0);

  const Mesh bunny = testing::load_scene("bunny.ply");
  const std::unique_ptr<GpuScene> gpu_scene = upload(bunny, every_traversal);
  ASSERT_NE(gpu_scene, nullptr);
  const Camera view = scene::orbit_camera(bunny.bounds(), 5, 64, 64);
  for (Traversal t : {Traversal::kDda, Traversal::kBvh}) {
    const Frame frame = render(*gpu_scene, view, t);
    absl::StatusOr<gpu::WalkCounts> c = renderer().count_walks(*gpu_scene, view, t, counted);
    ASSERT_TRUE(c.ok()) << c.status();
    const std::string what(scene::to_string(t));
    EXPECT_EQ(counted.primid, frame.primid) << what;
    EXPECT_EQ(counted.z, frame.z) << what;
    EXPECT_GT(c->rays, 0u) << what;
    EXPECT_LE(c->rays, std::uint64_t{view.width} * view.height) << what;
    EXPECT_GT(c->steps, 0.0) << what;
    EXPECT_GT(c->visits, 0.0) << what;
    EXPECT_GT(c->tests, c->visits) << what;  // a leaf or listed cell holds a triangle at least
    EXPECT_GE(c->steps_block_max_over_mean, 1.0) << what;
    EXPECT_GE(c->tests_block_max_over_mean, 1.0) << what;
    std::printf("  bunny view 5 %s: %llu rays, %.1f steps, %.2f visits, %.1f tests a ray\n",
                what.c_str(), static_cast<unsigned long long>(c->rays), c->steps, c->visits,
                c->tests);
  }
}

TEST(Reference, FarBunnies) {
  for (const char* file : {"hard/bunny_far.ply", "hard/bunny_far_double.ply"}) {
    const Mesh mesh = testing::load_scene(file);
    std::vector<scene::NamedCamera> cameras = cameras_of("hard/bunny_far.cams");
    for (const scene::NamedCamera& c : orbit(mesh, {0, 9, 21}, 256)) cameras.push_back(c);
    check_scene(file, mesh, cameras, /*watertight=*/true);
  }
}

TEST(Reference, DegenerateDuplicatesAndStadium) {
  const Mesh degenerate = testing::load_scene("hard/degenerate.ply");
  check_scene("degenerate", degenerate, orbit(degenerate, {0, 3, 9, 18}, 256),
              /*watertight=*/false);
  const Mesh dups = testing::load_scene("hard/bunny_dups.ply");
  check_scene("bunny_dups", dups, orbit(dups, {0, 8, 20, 21, 28}, 256), /*watertight=*/true);
  // A uniform grid's worst case: the whole bunny lies in one of 19^3 cells, so every ray near
  // it tests 3,674 triangles. The views keep their geometry at a quarter of their pixels (the
  // telephoto one at half its side, still 6.8e-7 rad per pixel).
  const Mesh stadium = testing::load_scene("hard/stadium.ply");
  std::vector<scene::NamedCamera> cameras = cameras_of("hard/stadium.cams");
  for (scene::NamedCamera& c : cameras) {
    const std::uint32_t side = c.name == "stadium_tele" ? 256 : 128;
    c.camera.width = side;
    c.camera.height = side;
  }
  for (const scene::NamedCamera& c : orbit(stadium, {0, 5}, 256)) cameras.push_back(c);
  check_scene("stadium", stadium, cameras, /*watertight=*/false);

  // Zero-area faces (ids 10..15) are never reported, duplicates never win.
  const std::unique_ptr<GpuScene> gpu_scene = upload(degenerate);
  ASSERT_NE(gpu_scene, nullptr);
  const Frame front =
      render(*gpu_scene, scene::orbit_camera(degenerate.bounds(), 0, 128, 128), Traversal::kDda);
  for (std::uint32_t id : front.primid) {
    if (id == scene::kNoTriangle) continue;
    EXPECT_TRUE(id == 0 || id == 1 || id == 2 || id == 6 || id == 7) << "id " << id;
  }
}

TEST(Rebasing, FarDoubleBunnyRendersAsTheBunny) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok()) << bunny.status();
  const Mesh far = testing::load_scene("hard/bunny_far_double.ply");
  const glm::dvec3 offset(1e5);
  const std::unique_ptr<GpuScene> near_scene = upload(*bunny);
  const std::unique_ptr<GpuScene> far_scene = upload(far);
  // The same far scene uploaded without re-basing (origin at the world's): what a caster that
  // rounds world coordinates to float sees.
  SceneUploadOptions unbased;
  unbased.origin = glm::dvec3(0.0);
  const std::unique_ptr<GpuScene> unbased_scene = upload(far, unbased);
  ASSERT_TRUE(near_scene && far_scene && unbased_scene);

  Tally rebased_tally, unbased_tally;
  for (int view : {0, 7, 14, 21, 28, 35}) {
    const Camera near_camera = scene::orbit_camera(bunny->bounds(), view, 256, 256);
    Camera far_camera = near_camera;
    far_camera.eye += offset;
    far_camera.target += offset;
    const Frame expected = render(*near_scene, near_camera, Traversal::kDda);
    rebased_tally.add(scene::compare(render(*far_scene, far_camera, Traversal::kDda), expected));
    unbased_tally.add(
        scene::compare(render(*unbased_scene, far_camera, Traversal::kDda), expected));
  }
  std::printf("  re-based: %zu of %zu pixels differ; not re-based: %zu\n",
              rebased_tally.primid_mismatches, rebased_tally.pixels,
              unbased_tally.primid_mismatches);
  EXPECT_LT(rebased_tally.mismatch_fraction(), 1e-5);
  EXPECT_GT(unbased_tally.mismatch_fraction(), 1e-5) << "the test no longer sees re-basing";
}

TEST(Refusals, SceneOverTheMemoryBudget) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok());
  SceneUploadOptions options;
  options.memory_budget = 64 << 10;
  absl::StatusOr<std::unique_ptr<GpuScene>> refused = renderer().upload(*bunny, options);
  ASSERT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted) << refused.status();
  const std::string message(refused.status().message());
  EXPECT_NE(message.find("over the budget of 64.0 KiB"), std::string::npos) << message;
  EXPECT_NE(message.find("would not fit"), std::string::npos) << message;
  EXPECT_NE(message.find("eacd map"), std::string::npos) << message;

  // A scene that fits, with a frame whose targets do not.
  options.memory_budget = 1 << 20;
  options.traversals = {Traversal::kDda};
  const std::unique_ptr<GpuScene> fits = upload(*bunny, options);
  ASSERT_NE(fits, nullptr);
  absl::StatusOr<RenderResult> too_big = renderer().render(
      *fits, scene::orbit_camera(bunny->bounds(), 0, 1024, 1024), {Traversal::kDda});
  EXPECT_EQ(too_big.status().code(), absl::StatusCode::kResourceExhausted) << too_big.status();
  // And a traversal it was uploaded without.
  absl::StatusOr<RenderResult> no_map = renderer().render(
      *fits, scene::orbit_camera(bunny->bounds(), 0, 8, 8), {Traversal::kProximityClouds});
  EXPECT_EQ(no_map.status().code(), absl::StatusCode::kFailedPrecondition) << no_map.status();
}

// The hierarchy uploaded without a grid traversal holds no grid, within what the plan counts
// for it and below the footprint of both, and casts the same frames in both schedules.
TEST(Hierarchy, UploadedAloneHoldsNoGrid) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok());
  SceneUploadOptions both;
  both.traversals = {Traversal::kDda, Traversal::kBvh};
  SceneUploadOptions alone;
  alone.traversals = {Traversal::kBvh};
  const std::unique_ptr<GpuScene> with_grid = upload(*bunny, both);
  const std::unique_ptr<GpuScene> hierarchy = upload(*bunny, alone);
  ASSERT_NE(with_grid, nullptr);
  ASSERT_NE(hierarchy, nullptr);
  EXPECT_TRUE(with_grid->walks_a_grid());
  EXPECT_FALSE(hierarchy->walks_a_grid());
  for (const gpu::GpuAllocation& a : hierarchy->allocations()) {
    EXPECT_FALSE(a.name.starts_with("grid")) << a.name;
  }
  EXPECT_EQ(hierarchy->grid_resolution(), glm::ivec3(0));
  EXPECT_LT(hierarchy->uploaded_bytes(), with_grid->uploaded_bytes());
  EXPECT_LE(
      hierarchy->uploaded_bytes(),
      gpu::estimate_upload_bytes(bunny->triangle_count(), bunny->vertex_count(), alone.traversals));
  EXPECT_LE(
      with_grid->uploaded_bytes(),
      gpu::estimate_upload_bytes(bunny->triangle_count(), bunny->vertex_count(), both.traversals));
  EXPECT_GT(hierarchy->coverage_box_count(), 0u);
  EXPECT_GT(hierarchy->coverage_margin(), 0.0);
  for (int view : {0, 9, 22}) {
    const Camera camera = scene::orbit_camera(bunny->bounds(), view, 96, 96);
    const Frame dda = render(*with_grid, camera, Traversal::kDda);
    for (Schedule schedule : {Schedule::kSinglePass, Schedule::kMultiPass}) {
      expect_identical_frames(dda, render(*hierarchy, camera, Traversal::kBvh, schedule),
                              fmt::format("view {} {}", view, gpu::to_string(schedule)));
    }
  }
  // A grid traversal is refused, as for any traversal not uploaded.
  absl::StatusOr<RenderResult> dda = renderer().render(
      *hierarchy, scene::orbit_camera(bunny->bounds(), 0, 8, 8), {Traversal::kDda});
  EXPECT_EQ(dda.status().code(), absl::StatusCode::kFailedPrecondition) << dda.status();
}

// Maps are built when a frame first asks for their traversal and held within the widest one's
// bytes, the least recently used freed first; the footprint (what the upload checked against
// the budget) never changes, and every traversal's frame stays the same.
TEST(Maps, BuiltOnFirstUseWithinTheFootprint) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok());
  const Camera camera = scene::orbit_camera(bunny->bounds(), 5, 96, 96);
  SceneUploadOptions options;
  {
    // A budget of exactly the footprint and one frame's targets: every traversal runs in it.
    const std::unique_ptr<GpuScene> probe = upload(*bunny);
    ASSERT_NE(probe, nullptr);
    options.memory_budget = probe->footprint_bytes() +
                            gpu::frame_bytes(camera.width, camera.height, Schedule::kSinglePass);
  }
  const std::unique_ptr<GpuScene> gpu_scene = upload(*bunny, options);
  ASSERT_NE(gpu_scene, nullptr);
  const auto held_maps = [&] {
    std::vector<std::string> names;
    for (const gpu::GpuAllocation& a : gpu_scene->allocations()) {
      if (a.name.ends_with(" map")) names.push_back(a.name);
    }
    return names;
  };
  const std::uint64_t base = gpu_scene->uploaded_bytes();
  const std::uint64_t footprint = gpu_scene->footprint_bytes();
  EXPECT_TRUE(held_maps().empty());
  EXPECT_EQ(footprint - base, gpu_scene->map_bytes(Traversal::kExtendedAnisotropicChessboard));
  EXPECT_EQ(gpu_scene->map_bytes(Traversal::kExtendedAnisotropicChessboard),
            32 * gpu_scene->map_bytes(Traversal::kProximityClouds));

  const Frame dda = render(*gpu_scene, camera, Traversal::kDda);
  EXPECT_TRUE(held_maps().empty());
  const auto expect = [&](Traversal t, std::vector<std::string> maps) {
    expect_identical_primids(dda, render(*gpu_scene, camera, t), std::string(scene::to_string(t)));
    EXPECT_EQ(held_maps(), maps) << "after " << scene::to_string(t);
    std::uint64_t bytes = base;
    for (Traversal m : scene::kGridTraversals) {
      if (gpu_scene->holds_map(m)) bytes += gpu_scene->map_bytes(m);
    }
    EXPECT_EQ(gpu_scene->uploaded_bytes(), bytes);
    EXPECT_LE(gpu_scene->uploaded_bytes(), footprint);
    EXPECT_EQ(gpu_scene->footprint_bytes(), footprint);
  };
  expect(Traversal::kProximityClouds, {"pc map"});
  expect(Traversal::kAnisotropicChessboard, {"pc map", "acd map"});
  expect(Traversal::kAnisotropicChessboard, {"pc map", "acd map"});
  // EACD needs all the room: both others go.
  expect(Traversal::kExtendedAnisotropicChessboard, {"eacd map"});
  expect(Traversal::kProximityClouds, {"pc map"});
  expect(Traversal::kAnisotropicChessboard, {"pc map", "acd map"});
  // DDA needs no map and frees none.
  expect(Traversal::kDda, {"pc map", "acd map"});
  EXPECT_GT(gpu_scene->map_ms(), 0.0);

  // Where ACD's map (8 bytes a cell) is the widest, PC's and ACD's together (9) outgrow it: the
  // one used less recently, PC's, goes.
  SceneUploadOptions no_eacd = options;
  no_eacd.traversals = {Traversal::kDda, Traversal::kProximityClouds,
                        Traversal::kAnisotropicChessboard};
  const std::unique_ptr<GpuScene> narrower = upload(*bunny, no_eacd);
  ASSERT_NE(narrower, nullptr);
  EXPECT_EQ(narrower->footprint_bytes() - narrower->uploaded_bytes(),
            narrower->map_bytes(Traversal::kAnisotropicChessboard));
  render(*narrower, camera, Traversal::kProximityClouds);
  EXPECT_TRUE(narrower->holds_map(Traversal::kProximityClouds));
  render(*narrower, camera, Traversal::kAnisotropicChessboard);
  EXPECT_FALSE(narrower->holds_map(Traversal::kProximityClouds));
  EXPECT_TRUE(narrower->holds_map(Traversal::kAnisotropicChessboard));
  EXPECT_LE(narrower->uploaded_bytes(), narrower->footprint_bytes());
}

TEST(Refusals, NanAndDegenerateCameras) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok());
  const std::unique_ptr<GpuScene> gpu_scene = upload(*bunny);
  ASSERT_NE(gpu_scene, nullptr);
  const Camera good = scene::orbit_camera(bunny->bounds(), 0, 16, 16);
  std::vector<Camera> bad(4, good);
  bad[0].eye.x = std::numeric_limits<double>::quiet_NaN();
  bad[1].target = bad[1].eye;
  bad[2].up = bad[2].target - bad[2].eye;
  bad[3].fov_y_deg = 180.0;
  for (const Camera& camera : bad) {
    absl::StatusOr<RenderResult> refused = renderer().render(*gpu_scene, camera, {});
    EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument) << refused.status();
  }
}

TEST(Output, NoNanAndMissesAreTheConventionsValues) {
  const Mesh flat = testing::load_scene("hard/grid_flat.ply");
  const std::unique_ptr<GpuScene> gpu_scene = upload(flat);
  ASSERT_NE(gpu_scene, nullptr);
  for (const scene::NamedCamera& named : cameras_of("hard/grid_flat.cams")) {
    const Frame frame = render(*gpu_scene, named.camera, Traversal::kExtendedAnisotropicChessboard);
    for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
      ASSERT_FALSE(std::isnan(frame.z[i])) << named.name << " pixel " << i;
      for (int c = 0; c < 3; ++c) ASSERT_FALSE(std::isnan(frame.rgb[i][c])) << named.name;
      if (frame.primid[i] == scene::kNoTriangle) {
        ASSERT_EQ(frame.z[i], std::numeric_limits<float>::infinity()) << named.name;
        ASSERT_EQ(frame.rgb[i], glm::vec3(0.0f)) << named.name;
      }
    }
  }
}

// Interpolated normals and colors weigh the hit's corners by its barycentric weights, which the
// kernels form only for the chosen hit (hit_weights in gpu/kernels/intersect.glsl): the colour
// of every pixel where both casters hit the same triangle matches the reference's, in both
// schedules. A coarse sphere's vertex normals are 15 degrees apart and every vertex has its own
// colour, so weights that were off, or another corner's, would move the colour by far more.
TEST(Output, InterpolatedShadingMatchesTheReference) {
  Mesh sphere = scene::make_uv_sphere(24, 12, 1.0, true);
  sphere.colors.resize(sphere.positions.size());
  for (std::size_t v = 0; v < sphere.colors.size(); ++v) {
    sphere.colors[v] = glm::u8vec3(40 + (v * 37) % 200, 40 + (v * 91) % 200, 40 + (v * 53) % 200);
  }
  const std::unique_ptr<GpuScene> gpu_scene = upload(sphere);
  ASSERT_NE(gpu_scene, nullptr);
  const scene::Bvh bvh = scene::Bvh::build(sphere);
  for (int view : {0, 7, 20}) {
    const Camera camera = scene::orbit_camera(sphere.bounds(), view, 96, 96);
    const Frame expected = reference(sphere, bvh, camera);
    for (Schedule schedule : {Schedule::kSinglePass, Schedule::kMultiPass}) {
      const Frame frame = render(*gpu_scene, camera, Traversal::kAnisotropicChessboard, schedule);
      std::size_t compared = 0;
      float worst = 0.0f;
      for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
        if (frame.primid[i] == scene::kNoTriangle || frame.primid[i] != expected.primid[i]) {
          continue;
        }
        ++compared;
        for (int c = 0; c < 3; ++c) {
          worst = std::max(worst, std::abs(frame.rgb[i][c] - expected.rgb[i][c]));
        }
      }
      EXPECT_GT(compared, frame.pixel_count() / 8) << "view " << view;
      EXPECT_LT(worst, 1e-3f) << "view " << view << ", " << compared << " pixels compared";
    }
  }
}

// Pixels whose ray meets `box` (the kernels' own clip, scene/ray_routing.h).
std::uint64_t rays_meeting(const Camera& camera, const scene::Bounds3d& box) {
  const scene::CameraBasis basis = scene::basis(camera);
  std::uint64_t count = 0;
  for (std::uint32_t y = 0; y < camera.height; ++y) {
    for (std::uint32_t x = 0; x < camera.width; ++x) {
      double t0 = 0.0;
      double t1 = scene::kClipFarAway;
      if (scene::clip_to_box(camera.eye, scene::ray_direction(basis, camera, x, y), box.lo, box.hi,
                             t0, t1)) {
        ++count;
      }
    }
  }
  return count;
}

bool has_stage(const FrameStats& stats, const std::string& name) {
  return std::any_of(stats.stages.begin(), stats.stages.end(),
                     [&](const StageTiming& stage) { return stage.name == name; });
}

// The coverage pass casts the rays of the pixels its proxy boxes cover, which include every
// hit (the reference tests above check the frames), and fewer than the rays that meet the
// scene's box. It stands aside where it could not be sure: an eye inside the scene (a box
// behind the eye would be clipped), and cells narrower than half a pixel.
TEST(Coverage, CastsEveryHitAndFewerRaysThanTheBoxAndStandsAsideWhereUnsure) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const std::unique_ptr<GpuScene> gpu_scene = upload(bunny);
  ASSERT_NE(gpu_scene, nullptr);
  ASSERT_GT(gpu_scene->coverage_box_count(), 0u);
  for (Schedule schedule : {Schedule::kSinglePass, Schedule::kMultiPass}) {
    for (int view : {0, 9, 27}) {
      const Camera camera = scene::orbit_camera(bunny.bounds(), view, 128, 128);
      Frame frame;
      const FrameSettings settings{Traversal::kAnisotropicChessboard, schedule};
      absl::StatusOr<FrameStats> stats = renderer().render(*gpu_scene, camera, settings, frame);
      ASSERT_TRUE(stats.ok()) << stats.status();
      EXPECT_TRUE(has_stage(*stats, "coverage")) << "view " << view;
      const std::uint64_t box_rays = rays_meeting(camera, bunny.bounds());
      std::printf("  view %d: %llu hits, %llu rays cast, %llu meet the box\n", view,
                  static_cast<unsigned long long>(stats->hits),
                  static_cast<unsigned long long>(stats->rays_cast),
                  static_cast<unsigned long long>(box_rays));
      EXPECT_GE(stats->rays_cast, stats->hits) << "view " << view;
      EXPECT_LT(stats->rays_cast, box_rays) << "view " << view;
    }
  }

  // The eye at the scene's centre: every pixel's ray is cast.
  Camera inside = scene::orbit_camera(bunny.bounds(), 0, 64, 64);
  inside.eye = bunny.bounds().center();
  inside.target = inside.eye + glm::dvec3(0.0, 0.0, -1.0);
  Frame inside_frame;
  absl::StatusOr<FrameStats> stats = renderer().render(*gpu_scene, inside, {}, inside_frame);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_FALSE(has_stage(*stats, "coverage"));
  EXPECT_EQ(stats->rays_cast, stats->pixels);

  // From 10 times as far the bunny spans a few pixels and a cell less than half of one: no
  // coverage pass, and still hits.
  Camera far = scene::orbit_camera(bunny.bounds(), 0, 64, 64);
  far.eye = far.target + 10.0 * (far.eye - far.target);
  Frame far_frame;
  stats = renderer().render(*gpu_scene, far, {}, far_frame);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_FALSE(has_stage(*stats, "coverage"));
  EXPECT_GT(stats->hits, 0u);
}

// A reused frame keeps nothing of the frame before it: not its size, hits or misses.
TEST(Output, AReusedFrameEqualsAFreshOne) {
  const Mesh bunny = testing::load_scene("bunny.ply");
  const std::unique_ptr<GpuScene> gpu_scene = upload(bunny);
  ASSERT_NE(gpu_scene, nullptr);
  Frame reused;
  for (const auto& [view, size] : {std::pair{0, 96u}, std::pair{9, 64u}, std::pair{20, 80u}}) {
    const Camera camera = scene::orbit_camera(bunny.bounds(), view, size, size);
    absl::StatusOr<FrameStats> stats = renderer().render(*gpu_scene, camera, {}, reused);
    ASSERT_TRUE(stats.ok()) << stats.status();
    const Frame fresh = render(*gpu_scene, camera, Traversal::kDda);
    ASSERT_EQ(reused.width, size);
    ASSERT_EQ(reused.primid.size(), fresh.primid.size());
    EXPECT_EQ(reused.primid, fresh.primid) << "view " << view;
    EXPECT_EQ(reused.z, fresh.z) << "view " << view;
    EXPECT_EQ(reused.rgb, fresh.rgb) << "view " << view;
  }
}

// The host half of the split lists (SC_IMAGE_CELL_SPLITS): each cell's list is a permutation of
// the grid's, and each part holds what the kernel assumes of it, against the float midplane
// the kernel computes.
TEST(CellSplits, EachPartHoldsOnlyWhatItsHalfCanMeet) {
  absl::StatusOr<Mesh> bunny = scene::embedded_bunny();
  ASSERT_TRUE(bunny.ok()) << bunny.status();
  const absl::StatusOr<Mesh> mesh = scene::subdivide(*bunny, 2);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  std::vector<glm::vec3> positions;
  Mesh rebased = *mesh;
  for (glm::dvec3& p : rebased.positions) {
    positions.push_back(glm::vec3(p));
    p = glm::dvec3(positions.back());
  }
  absl::StatusOr<scene::UniformGrid> grid = scene::build_grid(rebased, rebased.bounds(), {});
  ASSERT_TRUE(grid.ok()) << grid.status();
  const scene::UniformGrid original = *grid;
  const std::vector<std::uint32_t> splits = split_cell_lists(*grid, positions, mesh->triangles);
  ASSERT_EQ(splits.size(), grid->cell_count());
  ASSERT_EQ(grid->cell_offsets, original.cell_offsets);
  std::size_t split_cells = 0, tests_saved = 0;
  for (std::size_t c = 0; c < grid->cell_count(); ++c) {
    const std::span<const std::uint32_t> list = grid->triangles_in(c);
    std::vector<std::uint32_t> sorted(list.begin(), list.end());
    std::sort(sorted.begin(), sorted.end());
    const std::span<const std::uint32_t> before = original.triangles_in(c);
    ASSERT_TRUE(std::equal(sorted.begin(), sorted.end(), before.begin(), before.end()))
        << "cell " << c;
    const std::uint32_t axis = SC_SPLIT_AXIS(splits[c]);
    if (axis == SC_SPLIT_NONE) {
      EXPECT_TRUE(std::equal(list.begin(), list.end(), before.begin(), before.end()));
      continue;
    }
    const std::size_t below = SC_SPLIT_BELOW(splits[c]);
    const std::size_t both = SC_SPLIT_BOTH(splits[c]);
    ASSERT_LE(below + both, list.size()) << "cell " << c;
    const glm::ivec3 cell = grid->cell_coords(c);
    const int k = static_cast<int>(axis);
    const float mid = 0.5f * (static_cast<float>(grid->plane(k, cell[k])) +
                              static_cast<float>(grid->plane(k, cell[k] + 1)));
    for (std::size_t r = 0; r < list.size(); ++r) {
      const glm::uvec3 tri = mesh->triangles[list[r]];
      const float lo = std::min({positions[tri.x][k], positions[tri.y][k], positions[tri.z][k]});
      const float hi = std::max({positions[tri.x][k], positions[tri.y][k], positions[tri.z][k]});
      if (r < below) {
        EXPECT_LT(hi, mid) << "cell " << c << " entry " << r << " is listed below";
      } else if (r >= below + both) {
        EXPECT_GT(lo, mid) << "cell " << c << " entry " << r << " is listed above";
      }
    }
    const std::size_t above = list.size() - below - both;
    EXPECT_LT(std::max(below, above) + both, list.size()) << "cell " << c << " split for nothing";
    ++split_cells;
    tests_saved += list.size() - (std::max(below, above) + both);
  }
  // The subdivided bunny's surface cells hold ~10 triangles at the default density: most split.
  EXPECT_GT(split_cells, grid->cell_count() / 100);
  EXPECT_GT(tests_saved, grid->reference_count() / 10);
}

}  // namespace
}  // namespace shardcast::gpu
