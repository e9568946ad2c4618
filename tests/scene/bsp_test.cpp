#include "scene/bsp.h"

#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <unistd.h>

#include <fmt/format.h>
#include <gtest/gtest.h>

#include "scene/generators.h"
#include "scene/overlap.h"
#include "scene/ply.h"
#include "scene/timing.h"
#include "tests/scene/test_meshes.h"

namespace shardcast::scene {
namespace {

using glm::dvec3;

BspTree build(const Mesh& mesh, std::uint32_t cells) {
  const std::vector<dvec3> points = representative_points(mesh);
  absl::StatusOr<BspTree> tree = build_bsp(points, mesh.bounds(), cells);
  EXPECT_TRUE(tree.ok()) << tree.status();
  return *std::move(tree);
}

double volume(const Bounds3d& b) {
  const dvec3 e = b.extent();
  return e.x * e.y * e.z;
}

// Algorithm 3's quotas: with n leaves and N points (all distinct along every axis), the left
// subtree takes floor(N * ceil(n/2) / n) points, recursively.
void expected_quotas(std::size_t points, std::uint32_t leaves, std::vector<std::size_t>& out) {
  if (leaves == 1) {
    out.push_back(points);
    return;
  }
  const std::uint32_t left = (leaves + 1) / 2;
  const std::size_t left_points = points * left / leaves;
  expected_quotas(left_points, left, out);
  expected_quotas(points - left_points, leaves - left, out);
}

class BspCells : public ::testing::TestWithParam<std::uint32_t> {};

TEST_P(BspCells, CellsTileTheRootBox) {
  const Mesh mesh = testing::random_triangles(5000, GetParam());
  const BspTree tree = build(mesh, GetParam());
  ASSERT_EQ(tree.cell_count(), GetParam());
  double total = 0.0;
  for (const Bounds3d& cell : tree.cells) {
    EXPECT_FALSE(cell.empty());
    for (int k = 0; k < 3; ++k) {
      EXPECT_GE(cell.lo[k], tree.root_box.lo[k]);
      EXPECT_LE(cell.hi[k], tree.root_box.hi[k]);
    }
    total += volume(cell);
  }
  EXPECT_NEAR(total, volume(tree.root_box), 1e-9 * volume(tree.root_box));
  // Interiors are disjoint and every point lies in the cell locate() names, in no other's
  // interior.
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int i = 0; i < 20000; ++i) {
    dvec3 p;
    for (int k = 0; k < 3; ++k)
      p[k] = tree.root_box.lo[k] + u(rng) * (tree.root_box.hi[k] - tree.root_box.lo[k]);
    const std::uint32_t cell = tree.locate(p);
    ASSERT_TRUE(tree.cells[cell].contains(p));
    for (std::uint32_t c = 0; c < tree.cell_count(); ++c) {
      if (c == cell) continue;
      const Bounds3d& other = tree.cells[c];
      const bool interior = p.x > other.lo.x && p.x < other.hi.x && p.y > other.lo.y &&
                            p.y < other.hi.y && p.z > other.lo.z && p.z < other.hi.z;
      ASSERT_FALSE(interior) << "point in the interior of cells " << cell << " and " << c;
    }
  }
}

TEST_P(BspCells, EveryTriangleIsInExactlyTheCellsItOverlaps) {
  const Mesh mesh = testing::random_triangles(4000, 100 + GetParam());
  const BspTree tree = build(mesh, GetParam());
  const BspAssignment assignment = assign_triangles(tree, mesh);
  for (std::uint32_t c = 0; c < tree.cell_count(); ++c) {
    std::vector<std::uint32_t> expected;
    for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
      const TriangleCorners tri = corners(mesh, t);
      if (triangle_overlaps_box(tri.a, tri.b, tri.c, tree.cells[c]))
        expected.push_back(static_cast<std::uint32_t>(t));
    }
    EXPECT_EQ(assignment.cell_triangles[c], expected) << "cell " << c;
  }
  const std::size_t crossing = assignment.total_references() - mesh.triangle_count();
  if (GetParam() > 1) {
    EXPECT_GT(crossing, 0u) << "the random scene must have crossing triangles";
  }
  EXPECT_EQ(assignment.duplication_ratio(mesh.triangle_count()),
            static_cast<double>(assignment.total_references()) / 4000.0);
}

TEST_P(BspCells, PointsAreBalancedAsAlgorithm3Says) {
  // Points distinct along every axis, so the quotas are exact.
  std::mt19937 rng(200 + GetParam());
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Mesh mesh;
  for (std::uint32_t t = 0; t < 7919; ++t) {
    for (int v = 0; v < 3; ++v) mesh.positions.emplace_back(u(rng), u(rng), u(rng));
    mesh.triangles.emplace_back(3 * t, 3 * t + 1, 3 * t + 2);
  }
  const BspTree tree = build(mesh, GetParam());
  std::vector<std::size_t> counts(tree.cell_count(), 0);
  for (const dvec3& p : representative_points(mesh)) ++counts[tree.locate(p)];
  std::vector<std::size_t> expected;
  expected_quotas(mesh.triangle_count(), GetParam(), expected);
  EXPECT_EQ(counts, expected);
}

TEST_P(BspCells, Deterministic) {
  const Mesh mesh = testing::random_triangles(3000, 300 + GetParam());
  const BspTree a = build(mesh, GetParam());
  const BspTree b = build(mesh, GetParam());
  ASSERT_EQ(a.cells.size(), b.cells.size());
  for (std::size_t c = 0; c < a.cells.size(); ++c) EXPECT_EQ(a.cells[c], b.cells[c]);
}

INSTANTIATE_TEST_SUITE_P(LeafCounts, BspCells, ::testing::Values(1u, 2u, 3u, 4u, 5u, 7u, 8u, 9u));

TEST(Bsp, LatticeWithPlanesThroughVertices) {
  // The lattice has thousands of triangles with a vertex exactly on any split plane at a node
  // coordinate, and faces lying in such planes: the closed-box rule must keep each in both.
  const Mesh mesh = make_lattice(5);
  for (std::uint32_t cells : {2u, 3u, 5u}) {
    const BspTree tree = build(mesh, cells);
    const BspAssignment assignment = assign_triangles(tree, mesh);
    for (std::uint32_t c = 0; c < cells; ++c) {
      std::size_t expected = 0;
      for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
        const TriangleCorners tri = corners(mesh, t);
        expected += triangle_overlaps_box(tri.a, tri.b, tri.c, tree.cells[c]);
      }
      EXPECT_EQ(assignment.cell_triangles[c].size(), expected);
    }
    EXPECT_LT(assignment.imbalance(), 1.5) << cells << " cells";
  }
}

TEST(Bsp, AWorkerReadingItsCellByBoxGetsExactlyTheMastersPart) {
  // The cluster's split of the load: the master builds the tree, each worker reads only its
  // cell from the file. Both sides must agree on every triangle, vertex and id.
  const std::string path = std::string(SHARDCAST_SCENES_DIR) + "/bunny.ply";
  absl::StatusOr<Mesh> mesh = read_ply(path);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  for (std::uint32_t cells : {2u, 3u, 5u}) {
    const BspTree tree = build(*mesh, cells);
    const BspAssignment assignment = assign_triangles(tree, *mesh);
    for (std::uint32_t c = 0; c < cells; ++c) {
      const Mesh expected = extract_triangles(*mesh, assignment.cell_triangles[c]);
      absl::StatusOr<Mesh> part = read_ply_in_box(path, tree.cells[c]);
      ASSERT_TRUE(part.ok()) << part.status();
      EXPECT_EQ(part->triangle_ids, expected.triangle_ids) << cells << " cells, cell " << c;
      EXPECT_EQ(part->triangles, expected.triangles);
      EXPECT_EQ(part->positions, expected.positions);
    }
  }
}

TEST(Bsp, LocateWithDirectionOnASplitPlane) {
  const Mesh mesh = testing::random_triangles(1000, 5);
  const BspTree tree = build(mesh, 2);
  const BspNode& root = tree.nodes[0];
  ASSERT_FALSE(root.is_leaf());
  dvec3 p = tree.root_box.center();
  p[root.axis] = root.plane;
  dvec3 forward(0.0), backward(0.0);
  forward[root.axis] = 1.0;
  backward[root.axis] = -1.0;
  EXPECT_EQ(tree.locate(p, forward), tree.nodes[root.right].cell);
  EXPECT_EQ(tree.locate(p, backward), tree.nodes[root.left].cell);
  EXPECT_EQ(tree.locate(p), tree.nodes[root.right].cell);
}

TEST(Bsp, RefusesImpossibleCounts) {
  const Mesh mesh = testing::random_triangles(3, 1);
  const std::vector<dvec3> points = representative_points(mesh);
  EXPECT_EQ(build_bsp(points, mesh.bounds(), 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(build_bsp(points, mesh.bounds(), 4).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(build_bsp(points, mesh.bounds(), 3).ok());
}

// Leaves nested in cells: cell w's K leaves are the K consecutive ones from w x K, and they are
// the leaves a tree of K leaves over cell w's points alone, in cell w's box, would cut: they tile
// that box and balance its triangles. K = 1 is the tree of N cells.
TEST(Bsp, LeavesNestInTheCellsOfTheWorkers) {
  const Mesh mesh = testing::random_triangles(6000, 17);
  const std::vector<dvec3> points = representative_points(mesh);
  for (std::uint32_t cells : {1u, 3u, 4u, 5u}) {
    const BspTree by_cells = build(mesh, cells);
    absl::StatusOr<BspTree> one = build_bsp(points, mesh.bounds(), cells, 1);
    ASSERT_TRUE(one.ok()) << one.status();
    EXPECT_EQ(one->cells, by_cells.cells) << cells;
    for (std::uint32_t leaves : {2u, 3u, 4u, 8u}) {
      const std::string what = fmt::format("{} cells of {} leaves", cells, leaves);
      absl::StatusOr<BspTree> nested = build_bsp(points, mesh.bounds(), cells, leaves);
      ASSERT_TRUE(nested.ok()) << what << ": " << nested.status();
      ASSERT_EQ(nested->cell_count(), cells * leaves) << what;
      for (std::uint32_t w = 0; w < cells; ++w) {
        const Bounds3d& cell = by_cells.cells[w];
        std::vector<dvec3> in_cell;  // in their order, so that ties break alike
        for (const dvec3& p : points) {
          if (by_cells.locate(p) == w) in_cell.push_back(p);
        }
        absl::StatusOr<BspTree> alone = build_bsp(in_cell, cell, leaves);
        ASSERT_TRUE(alone.ok()) << what << ": " << alone.status();
        double leaf_volume = 0.0;
        for (std::uint32_t k = 0; k < leaves; ++k) {
          const Bounds3d& leaf = nested->cells[w * leaves + k];
          EXPECT_EQ(leaf, alone->cells[k]) << what << " cell " << w << " leaf " << k;
          leaf_volume += volume(leaf);
        }
        EXPECT_NEAR(leaf_volume, volume(cell), 1e-9 * volume(cell)) << what << " cell " << w;
      }
    }
  }
}

TEST(Bsp, RefusesImpossibleLeaves) {
  const Mesh mesh = testing::random_triangles(40, 3);
  const std::vector<dvec3> points = representative_points(mesh);
  EXPECT_EQ(build_bsp(points, mesh.bounds(), 2, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(build_bsp(points, mesh.bounds(), 1, kMostLeavesPerCell + 1).status().code(),
            absl::StatusCode::kInvalidArgument);
  const absl::StatusOr<BspTree> too_many = build_bsp(points, mesh.bounds(), 6, 7);
  EXPECT_EQ(too_many.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(too_many.status().message().find("42 cells"), std::string_view::npos)
      << too_many.status();
  EXPECT_TRUE(build_bsp(points, mesh.bounds(), 5, 8).ok());
  // A plane move's weighted cut has one leaf a cell.
  EXPECT_EQ(build_weighted_bsp(points, std::vector<double>(points.size(), 1.0), mesh.bounds(), 2,
                               std::numeric_limits<std::uint64_t>::max(), 2)
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

// A PLY of `mesh` in the test's temporary folder, removed with the object.
class TemporaryPly {
 public:
  TemporaryPly(const Mesh& mesh, const std::string& name)
      : path_(std::filesystem::temp_directory_path() /
              ("shardcast_bsp_" + std::to_string(::getpid()) + "_" + name + ".ply")) {
    const absl::Status written = write_ply(path_, mesh, {PlyPositionType::kDouble});
    EXPECT_TRUE(written.ok()) << written;
  }
  ~TemporaryPly() {
    std::error_code ignored;
    std::filesystem::remove(path_, ignored);
  }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

void expect_same_tree(const BspTree& a, const BspTree& b) {
  EXPECT_EQ(a.root_box, b.root_box);
  EXPECT_EQ(a.cells, b.cells);
  ASSERT_EQ(a.nodes.size(), b.nodes.size());
  for (std::size_t n = 0; n < a.nodes.size(); ++n) {
    EXPECT_EQ(a.nodes[n].axis, b.nodes[n].axis) << "node " << n;
    EXPECT_EQ(a.nodes[n].plane, b.nodes[n].plane) << "node " << n;
    EXPECT_EQ(a.nodes[n].left, b.nodes[n].left) << "node " << n;
    EXPECT_EQ(a.nodes[n].right, b.nodes[n].right) << "node " << n;
    EXPECT_EQ(a.nodes[n].cell, b.nodes[n].cell) << "node " << n;
  }
}

// A plane move's cut (build_weighted_bsp): equal weights give build_bsp's tree; weight on one
// side draws the planes toward it until the weights, not the points, are balanced; a cap on a
// cell's points holds the planes back where it binds; bad weights are refused.
TEST(WeightedBsp, PlanesFollowTheWeightsWithinTheCap) {
  std::mt19937 random(7);
  std::uniform_real_distribution<double> coordinate(-1.0, 1.0);
  std::vector<dvec3> points(4000);
  for (dvec3& p : points) p = {2.0 * coordinate(random), coordinate(random), coordinate(random)};
  const Bounds3d box(dvec3(-2.0, -1.0, -1.0), dvec3(2.0, 1.0, 1.0));
  for (std::uint32_t cells : {2u, 3u, 5u}) {
    absl::StatusOr<BspTree> plain = build_bsp(points, box, cells);
    absl::StatusOr<BspTree> equal =
        build_weighted_bsp(points, std::vector<double>(points.size(), 2.5), box, cells);
    ASSERT_TRUE(plain.ok() && equal.ok());
    expect_same_tree(*plain, *equal);
  }

  // Points with x < 0 cost 4 times as much: the plane (on x, the longest axis) moves below 0,
  // and each side's weight is within a point's of half.
  std::vector<double> weights(points.size());
  for (std::size_t i = 0; i < points.size(); ++i) weights[i] = points[i].x < 0.0 ? 4.0 : 1.0;
  const auto side_weights = [&](const BspTree& tree) {
    std::vector<double> w(tree.cell_count(), 0.0);
    std::vector<std::uint64_t> n(tree.cell_count(), 0);
    for (std::size_t i = 0; i < points.size(); ++i) {
      w[tree.locate(points[i])] += weights[i];
      ++n[tree.locate(points[i])];
    }
    return std::pair(w, n);
  };
  absl::StatusOr<BspTree> moved = build_weighted_bsp(points, weights, box, 2);
  ASSERT_TRUE(moved.ok()) << moved.status();
  EXPECT_EQ(moved->nodes[0].axis, 0);
  EXPECT_LT(moved->nodes[0].plane, -0.5);
  const auto [w, n] = side_weights(*moved);
  EXPECT_NEAR(w[0], w[1], 2 * 4.0);
  EXPECT_LT(n[0], n[1]);

  // A cap of 55 % of the points a cell: the light side takes no more, and the plane stops there.
  const std::uint64_t cap = points.size() * 55 / 100;
  absl::StatusOr<BspTree> capped = build_weighted_bsp(points, weights, box, 2, cap);
  ASSERT_TRUE(capped.ok()) << capped.status();
  const auto [cw, cn] = side_weights(*capped);
  EXPECT_EQ(cn[1], cap);
  EXPECT_GT(cw[0], cw[1] + 4.0) << "the cap did not bind";
  EXPECT_GT(capped->nodes[0].plane, moved->nodes[0].plane);
  // And over five cells every cell keeps to it.
  const std::uint64_t fifth_cap = points.size() / 5 * 13 / 10;
  absl::StatusOr<BspTree> five = build_weighted_bsp(points, weights, box, 5, fifth_cap);
  ASSERT_TRUE(five.ok()) << five.status();
  for (std::uint64_t count : side_weights(*five).second) EXPECT_LE(count, fifth_cap);

  std::vector<double> negative = weights;
  negative[3] = -1.0;
  EXPECT_EQ(build_weighted_bsp(points, negative, box, 2).status().code(),
            absl::StatusCode::kInvalidArgument);
  negative[3] = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(build_weighted_bsp(points, negative, box, 2).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(build_weighted_bsp(points, std::vector<double>(3, 1.0), box, 2).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(BspFromPly, AllPointsGiveTheTreeOfTheLoadedMesh) {
  const Mesh mesh = testing::random_triangles(3000, 41);
  const TemporaryPly file(mesh, "all");
  for (std::uint32_t cells : {1u, 2u, 5u, 8u}) {
    for (std::uint64_t max_points : {std::uint64_t{3000}, std::uint64_t{1} << 24}) {
      absl::StatusOr<StreamedBsp> streamed = build_bsp_from_ply(file.path(), cells, max_points);
      ASSERT_TRUE(streamed.ok()) << streamed.status();
      EXPECT_EQ(streamed->triangle_count, 3000u);
      EXPECT_EQ(streamed->points_used, 3000u);
      expect_same_tree(streamed->tree, build(mesh, cells));
    }
  }
}

TEST(BspFromPly, SampledPointsAreEveryKthTriangleAndStillTileTheBox) {
  const Mesh mesh = testing::random_triangles(3001, 42);
  const TemporaryPly file(mesh, "sampled");
  const std::vector<dvec3> all = representative_points(mesh);
  for (std::uint64_t max_points : {1000u, 999u, 64u, 8u}) {
    absl::StatusOr<StreamedBsp> streamed = build_bsp_from_ply(file.path(), 8, max_points);
    ASSERT_TRUE(streamed.ok()) << streamed.status();
    const std::uint64_t stride = (3001 + max_points - 1) / max_points;
    std::vector<dvec3> sample;
    for (std::size_t t = 0; t < all.size(); t += stride) sample.push_back(all[t]);
    EXPECT_EQ(streamed->triangle_count, 3001u);
    EXPECT_EQ(streamed->points_used, sample.size());
    EXPECT_LE(streamed->points_used, max_points);
    absl::StatusOr<BspTree> expected = build_bsp(sample, mesh.bounds(), 8);
    ASSERT_TRUE(expected.ok()) << expected.status();
    expect_same_tree(streamed->tree, *expected);
    ASSERT_EQ(streamed->tree.cell_count(), 8u);
    double total = 0.0;
    for (const Bounds3d& cell : streamed->tree.cells) total += volume(cell);
    EXPECT_NEAR(total, volume(streamed->tree.root_box), 1e-9 * volume(streamed->tree.root_box));
  }
}

// The master's pass holds its sample and nothing sized by the file beyond the file's own mapped
// pages: it held every vertex position (24 bytes each) until the 100M-triangle manuscript made
// that 1.2 GB of the master's 3.48 GB.
TEST(BspFromPly, ThePassHoldsItsSampleNotTheVertices) {
  const std::filesystem::path path = std::filesystem::temp_directory_path() /
                                     ("shardcast_bsp_" + std::to_string(::getpid()) + "_big.ply");
  absl::StatusOr<PlyLayout> layout = write_manuscript(1414, path);  // 4M triangles, 2M vertices
  ASSERT_TRUE(layout.ok()) << layout.status();
  const std::uint64_t file_bytes = std::filesystem::file_size(path);
  // "5" resets the peak to the present (Linux 4.0 and later), so that what the pass adds is
  // read off, whatever the tests before it took.
  if (!std::ofstream("/proc/self/clear_refs").write("5", 1)) {
    std::filesystem::remove(path);
    GTEST_SKIP() << "/proc/self/clear_refs cannot reset the resident peak here";
  }
  const std::uint64_t before = proc_status_bytes("VmRSS");
  absl::StatusOr<StreamedBsp> streamed = build_bsp_from_ply(path, 8, 4096);
  const std::uint64_t peak = proc_status_bytes("VmHWM");
  std::filesystem::remove(path);
  ASSERT_TRUE(streamed.ok()) << streamed.status();
  EXPECT_EQ(streamed->triangle_count, layout->faces);
  EXPECT_GT(before, 0u);
  // The file's pages are mapped and count as resident; beyond them the sample (98 KiB) and
  // slack. The vertices' positions would be 48 MB more.
  const std::uint64_t vertex_positions = layout->vertices * sizeof(dvec3);
  EXPECT_LT(peak - before, file_bytes + vertex_positions / 3)
      << "file " << file_bytes << " B, the vertices' positions " << vertex_positions << " B";
}

TEST(BspFromPly, PolygonsCountAsTheirTriangles) {
  // A file of quads has twice the triangles its header counts as faces: the stride guessed
  // from the header is too small, and a second pass takes the right one.
  const std::filesystem::path path = std::filesystem::temp_directory_path() /
                                     ("shardcast_bsp_" + std::to_string(::getpid()) + "_quads.ply");
  constexpr int kSide = 6;
  {
    std::ofstream out(path);
    out << "ply\nformat ascii 1.0\nelement vertex " << (kSide + 1) * (kSide + 1)
        << "\nproperty double x\nproperty double y\nproperty double z\nelement face "
        << kSide * kSide << "\nproperty list uchar int vertex_indices\nend_header\n";
    for (int j = 0; j <= kSide; ++j)
      for (int i = 0; i <= kSide; ++i) out << i << " " << j << " " << (i * j) % 3 << "\n";
    for (int j = 0; j < kSide; ++j) {
      for (int i = 0; i < kSide; ++i) {
        const int v = j * (kSide + 1) + i;
        out << "4 " << v << " " << v + 1 << " " << v + kSide + 2 << " " << v + kSide + 1 << "\n";
      }
    }
  }
  absl::StatusOr<Mesh> mesh = read_ply(path);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  ASSERT_EQ(mesh->triangle_count(), 2u * kSide * kSide);
  const std::vector<dvec3> all = representative_points(*mesh);
  for (std::uint64_t max_points = 1; max_points <= all.size() + 1; ++max_points) {
    const std::uint32_t cells = max_points >= 4 ? 4 : 1;
    absl::StatusOr<StreamedBsp> streamed = build_bsp_from_ply(path, cells, max_points);
    ASSERT_TRUE(streamed.ok()) << streamed.status();
    EXPECT_EQ(streamed->triangle_count, all.size());
    const std::uint64_t stride = (all.size() + max_points - 1) / max_points;
    std::vector<dvec3> sample;
    for (std::size_t t = 0; t < all.size(); t += stride) sample.push_back(all[t]);
    EXPECT_EQ(streamed->points_used, sample.size()) << max_points;
    absl::StatusOr<BspTree> expected = build_bsp(sample, mesh->bounds(), cells);
    ASSERT_TRUE(expected.ok()) << expected.status();
    expect_same_tree(streamed->tree, *expected);
  }
  std::filesystem::remove(path);
}

TEST(BspFromPly, RefusesBadFilesAndCounts) {
  EXPECT_FALSE(build_bsp_from_ply("/nonexistent/scene.ply", 2).ok());
  const Mesh mesh = testing::random_triangles(10, 43);
  const TemporaryPly file(mesh, "counts");
  EXPECT_EQ(build_bsp_from_ply(file.path(), 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(build_bsp_from_ply(file.path(), 11).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(build_bsp_from_ply(file.path(), 2, 0).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(build_bsp_from_ply(file.path(), 10).ok());
}

}  // namespace
}  // namespace shardcast::scene
