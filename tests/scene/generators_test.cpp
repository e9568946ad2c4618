#include "scene/generators.h"

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <string>

#include <glm/geometric.hpp>
#include <gtest/gtest.h>

#include "scene/ply.h"
#include "tests/support/scenes.h"

namespace shardcast::scene {
namespace {

using glm::dvec3;

// Same triangles, id by id, corner by corner (vertex numbering may differ).
void expect_same_triangles(const Mesh& made, const Mesh& file) {
  ASSERT_EQ(made.triangle_count(), file.triangle_count());
  for (std::size_t t = 0; t < made.triangle_count(); ++t) {
    const TriangleCorners a = corners(made, t), b = corners(file, t);
    ASSERT_TRUE(a.a == b.a && a.b == b.b && a.c == b.c)
        << "triangle " << t << " differs: made (" << a.a.x << "," << a.a.y << "," << a.a.z
        << ") file (" << b.a.x << "," << b.a.y << "," << b.a.z << ")";
  }
}

// How many times each undirected edge is used; a closed mesh uses every edge exactly twice,
// in opposite directions.
bool is_closed_and_consistently_wound(const Mesh& mesh) {
  std::map<std::pair<std::uint32_t, std::uint32_t>, int> directed;
  for (const glm::uvec3& t : mesh.triangles) {
    for (int k = 0; k < 3; ++k) ++directed[{t[k], t[(k + 1) % 3]}];
  }
  for (const auto& [edge, count] : directed) {
    if (count != 1) return false;
    auto reverse = directed.find({edge.second, edge.first});
    if (reverse == directed.end() || reverse->second != 1) return false;
  }
  return true;
}

TEST(Generators, SphereMatchesTheSharedSizeAndIsOutwardAndClosed) {
  const Mesh sphere = make_uv_sphere(1152, 577, 1.0, true);
  EXPECT_EQ(sphere.triangle_count(), 1'327'104u);
  EXPECT_EQ(sphere.vertex_count(), 663'554u);
  EXPECT_EQ(make_sphere(1'327'104, false).triangle_count(), 1'327'104u);

  const Mesh small = make_uv_sphere(24, 13, 2.0, true);
  EXPECT_TRUE(is_closed_and_consistently_wound(small));
  for (std::size_t t = 0; t < small.triangle_count(); ++t) {
    const TriangleCorners c = corners(small, t);
    const dvec3 normal = glm::cross(c.b - c.a, c.c - c.a);
    EXPECT_GT(glm::dot(normal, c.a + c.b + c.c), 0.0) << "triangle " << t << " faces inward";
  }
  for (std::size_t v = 0; v < small.vertex_count(); ++v) {
    EXPECT_NEAR(glm::length(small.positions[v]), 2.0, 1e-12);
    EXPECT_NEAR(glm::length(small.normals[v]), 1.0f, 1e-6f);
  }
}

TEST(Generators, LatticeSizeAndBeams) {
  EXPECT_EQ(make_lattice(26).triangle_count(), 608'400u);
  const Mesh lattice = make_lattice(3);
  EXPECT_EQ(lattice.triangle_count(), 12u * 3 * 3 * 3 * 2);
  const Bounds3d box = lattice.bounds();
  // x beams (half-width 0.03) set the y and z extremes, y beams (0.025) the x extreme.
  const dvec3 lo(-0.025, -0.03, -0.03), hi(2.025, 2.03, 2.03);
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(box.lo[k], lo[k], 1e-15);
    EXPECT_NEAR(box.hi[k], hi[k], 1e-15);
  }
}

TEST(Generators, SubdivisionIsWatertightAndKeepsIds) {
  const Mesh cube = make_cube();
  absl::StatusOr<Mesh> fine = subdivide(cube, 2);
  ASSERT_TRUE(fine.ok());
  EXPECT_EQ(fine->triangle_count(), 12u * 16);
  EXPECT_TRUE(is_closed_and_consistently_wound(*fine));
  // Child k of parent t is 4t + k: each child lies in its parent's plane with a quarter of its
  // area, and the same winding.
  absl::StatusOr<Mesh> once = subdivide(cube, 1);
  ASSERT_TRUE(once.ok());
  for (std::size_t t = 0; t < cube.triangle_count(); ++t) {
    const TriangleCorners p = corners(cube, t);
    const dvec3 parent_normal = glm::cross(p.b - p.a, p.c - p.a);
    for (std::size_t k = 0; k < 4; ++k) {
      const TriangleCorners c = corners(*once, 4 * t + k);
      const dvec3 child_normal = glm::cross(c.b - c.a, c.c - c.a);
      EXPECT_EQ(child_normal * 4.0, parent_normal) << "child " << k << " of " << t;
      EXPECT_EQ(glm::dot(c.a - p.a, parent_normal), 0.0);
    }
  }
  EXPECT_FALSE(subdivide(cube, 16).ok());
}

TEST(Generators, BunnySubdivisionSizesOfTheSharedReadme) {
  absl::StatusOr<Mesh> bunny = embedded_bunny();
  ASSERT_TRUE(bunny.ok()) << bunny.status();
  EXPECT_EQ(bunny->triangle_count(), 3674u);
  const std::size_t expected[] = {14'696, 58'784, 235'136};
  for (int level = 1; level <= 3; ++level) {
    absl::StatusOr<Mesh> sub = subdivide(*bunny, level);
    ASSERT_TRUE(sub.ok());
    EXPECT_EQ(sub->triangle_count(), expected[level - 1]);
  }
  EXPECT_TRUE(is_closed_and_consistently_wound(*bunny));
  EXPECT_TRUE(is_closed_and_consistently_wound(*subdivide(*bunny, 2)));
}

TEST(Generators, ManuscriptIsAHeightField) {
  const Mesh page = make_manuscript(200);
  EXPECT_EQ(page.triangle_count(), 2u * 200 * 200);
  EXPECT_EQ(page.vertex_count(), 201u * 201);
  const Bounds3d box = page.bounds();
  EXPECT_LT(box.extent().y, 0.05);
  EXPECT_GT(box.extent().x, 1.9);
  // Glyphs are engraved: some vertices sit a glyph depth below their neighbours.
  std::size_t engraved = 0;
  for (std::size_t v = 1; v < page.vertex_count(); ++v)
    engraved += page.positions[v].y < page.positions[v - 1].y - 0.003;
  EXPECT_GT(engraved, 100u);
}

// The streamed page is the file of the page in memory, byte for byte, in float and double.
TEST(Generators, TheManuscriptStreamsTheFileItsMeshWrites) {
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    ("manuscript_stream_" + std::to_string(getpid()));
  std::filesystem::create_directories(dir);
  const auto bytes = [](const std::filesystem::path& path) {
    std::ifstream in(path, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  for (PlyPositionType type : {PlyPositionType::kFloat, PlyPositionType::kDouble}) {
    PlyWriteOptions options;
    options.position_type = type;
    ASSERT_TRUE(write_manuscript(37, dir / "streamed.ply", options).ok());
    ASSERT_TRUE(write_ply(dir / "held.ply", make_manuscript(37), options).ok());
    const std::string streamed = bytes(dir / "streamed.ply");
    EXPECT_GT(streamed.size(), 2u * 37 * 37 * 13);
    EXPECT_EQ(streamed, bytes(dir / "held.ply"));
  }
  std::filesystem::remove_all(dir);
}

TEST(Generators, TurbineIsNearItsSizeAndClosedOnceCoincidentVerticesAreWelded) {
  const Mesh turbine = make_turbine(200'000);
  EXPECT_NEAR(static_cast<double>(turbine.triangle_count()), 200'000.0, 20'000.0);
  const Bounds3d box = turbine.bounds();
  EXPECT_NEAR(box.extent().x, 2.0, 0.05);  // blade tips at radius 1
  EXPECT_LT(box.extent().z, 0.6);           // a disc seen face-on from the orbit's view 0
  // The skins meet at the leading and trailing edges in coincident vertices: welded, every
  // blade and the hub are closed and consistently wound.
  Mesh welded = turbine;
  std::map<std::tuple<double, double, double>, std::uint32_t> first;
  std::vector<std::uint32_t> id(turbine.vertex_count());
  for (std::uint32_t v = 0; v < turbine.vertex_count(); ++v) {
    const dvec3& p = turbine.positions[v];
    id[v] = first.try_emplace({p.x, p.y, p.z}, v).first->second;
  }
  for (glm::uvec3& t : welded.triangles) t = glm::uvec3(id[t.x], id[t.y], id[t.z]);
  // Welding turns the slivers at the edges' ends into repeated-index triangles: drop those.
  std::erase_if(welded.triangles,
                [](const glm::uvec3& t) { return t.x == t.y || t.y == t.z || t.x == t.z; });
  EXPECT_TRUE(is_closed_and_consistently_wound(welded));
}

TEST(Generators, HardCasesEqualTheSharedFiles) {
  SCOPED_TRACE("cube");
  expect_same_triangles(make_cube(), testing::load_scene("hard/cube.ply"));
  SCOPED_TRACE("degenerate");
  expect_same_triangles(make_degenerate(), testing::load_scene("hard/degenerate.ply"));
  SCOPED_TRACE("grid_flat");
  expect_same_triangles(make_flat_grid(), testing::load_scene("hard/grid_flat.ply"));
  SCOPED_TRACE("grid_tilted");
  expect_same_triangles(make_tilted_grid(), testing::load_scene("hard/grid_tilted.ply"));
  SCOPED_TRACE("bunny");

  const Mesh bunny = testing::load_scene("bunny.ply");
  Mesh far = offset_mesh(bunny, dvec3(1e5));
  expect_same_triangles(far, testing::load_scene("hard/bunny_far_double.ply"));
  round_positions_to_float(far);
  expect_same_triangles(far, testing::load_scene("hard/bunny_far.ply"));
  Mesh stadium = make_stadium(bunny);
  round_positions_to_float(stadium);
  expect_same_triangles(stadium, testing::load_scene("hard/stadium.ply"));
  expect_same_triangles(make_duplicates(bunny), testing::load_scene("hard/bunny_dups.ply"));
}

TEST(Generators, EmbeddedBunnyIsTheSharedBunny) {
  absl::StatusOr<Mesh> embedded = embedded_bunny();
  ASSERT_TRUE(embedded.ok());
  expect_same_triangles(*embedded, testing::load_scene("bunny.ply"));
}

}  // namespace
}  // namespace shardcast::scene
