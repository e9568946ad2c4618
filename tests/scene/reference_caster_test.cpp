// Tests of the float64 reference caster: the watertight triangle test, the BVH, the renderer and
// the frame files. Everything here is the oracle for the other casters, so the expectations are
// exact where the conventions make them exact (ids, ties, hits on edges and vertices) and hand
// computed elsewhere.

#include "scene/reference_caster.h"

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <glm/geometric.hpp>
#include <limits>
#include <optional>
#include <random>
#include <vector>

#include "scene/bvh.h"
#include "scene/camera.h"
#include "scene/frame.h"
#include "scene/image/image_io.h"
#include "scene/mesh.h"
#include "scene/ply.h"
#include "tests/support/scenes.h"

namespace shardcast::scene {
namespace {

using shardcast::testing::kScenesDir;
constexpr double kInf = std::numeric_limits<double>::infinity();

Mesh mesh_of(std::vector<glm::dvec3> positions, std::vector<glm::uvec3> triangles) {
  Mesh mesh;
  mesh.positions = std::move(positions);
  mesh.triangles = std::move(triangles);
  return mesh;
}

// hard/cube.ply exactly: [-1,1]^3, vertex i at (bit 0 ? 1 : -1, bit 1 ..., bit 2 ...), faces
// +x,-x,+y,-y,+z,-z with outward winding, quad (v0 v1 v2 v3) fanned to ids 2f, 2f+1.
Mesh cube_mesh() {
  Mesh mesh;
  for (int i = 0; i < 8; ++i) {
    mesh.positions.emplace_back(i & 1 ? 1.0 : -1.0, i & 2 ? 1.0 : -1.0, i & 4 ? 1.0 : -1.0);
  }
  const std::array<std::array<unsigned, 4>, 6> quads{
      {{1, 3, 7, 5}, {0, 4, 6, 2}, {2, 6, 7, 3}, {0, 1, 5, 4}, {4, 5, 7, 6}, {0, 2, 3, 1}}};
  for (const auto& q : quads) {
    mesh.triangles.emplace_back(q[0], q[1], q[2]);
    mesh.triangles.emplace_back(q[0], q[2], q[3]);
  }
  return mesh;
}

// The outward normal of cube face f: id / 2 in cube_mesh, id / (2 n^2) in subdivided_cube_mesh.
glm::dvec3 cube_face_normal(int face) {
  glm::dvec3 n(0.0);
  n[face / 2] = face % 2 == 0 ? 1.0 : -1.0;
  return n;
}

// The same cube with each face an n x n grid of quads (shared vertices, so watertight), each
// quad fanned to two triangles; triangles of face f take ids [2 n^2 f, 2 n^2 (f + 1)).
Mesh subdivided_cube_mesh(int n) {
  Mesh mesh;
  std::vector<std::uint32_t> index_of((n + 1) * (n + 1) * (n + 1), 0);
  auto vertex = [&](int i, int j, int k) {
    std::uint32_t& index = index_of[(i * (n + 1) + j) * (n + 1) + k];
    if (index == 0) {
      mesh.positions.emplace_back(-1.0 + 2.0 * i / n, -1.0 + 2.0 * j / n, -1.0 + 2.0 * k / n);
      index = static_cast<std::uint32_t>(mesh.positions.size());
    }
    return index - 1;
  };
  for (int face = 0; face < 6; ++face) {
    const int axis = face / 2;
    const int side = face % 2 == 0 ? n : 0;
    // (a, b) span the face with a x b along the outward normal.
    const int a = (axis + 1) % 3;
    const int b = (axis + 2) % 3;
    for (int s = 0; s < n; ++s) {
      for (int r = 0; r < n; ++r) {
        std::array<std::uint32_t, 4> q;
        const std::array<std::array<int, 2>, 4> corner{
            {{s, r}, {s + 1, r}, {s + 1, r + 1}, {s, r + 1}}};
        for (int c = 0; c < 4; ++c) {
          std::array<int, 3> ijk;
          ijk[axis] = side;
          ijk[a] = corner[c][0];
          ijk[b] = corner[c][1];
          q[c] = vertex(ijk[0], ijk[1], ijk[2]);
        }
        if (face % 2 == 1) std::swap(q[1], q[3]);  // inward-facing span: reverse the winding
        mesh.triangles.emplace_back(q[0], q[1], q[2]);
        mesh.triangles.emplace_back(q[0], q[2], q[3]);
      }
    }
  }
  return mesh;
}

glm::dvec3 geometric_normal(const Mesh& mesh, std::uint32_t triangle) {
  const TriangleCorners c = corners(mesh, triangle);
  return glm::normalize(glm::cross(c.b - c.a, c.c - c.a));
}

// The nearest hit over every triangle of the mesh, ties to the lower id: what the BVH must
// reproduce bit for bit.
std::optional<RayHit> brute_force(const Mesh& mesh, const Ray& ray) {
  std::optional<RayHit> best;
  for (std::uint32_t t = 0; t < mesh.triangle_count(); ++t) {
    const TriangleCorners c = corners(mesh, t);
    const std::optional<TriangleHit> hit = intersect_triangle(ray, c.a, c.b, c.c);
    if (!hit) continue;
    if (!best || hit->t < best->t || (hit->t == best->t && mesh.id_of(t) < best->id)) {
      best = RayHit{hit->t, mesh.id_of(t), t, hit->barycentric};
    }
  }
  return best;
}

std::filesystem::path temp_path(const std::string& name) {
  return std::filesystem::path(::testing::TempDir()) /
         fmt::format("reference_caster_test_{}_{}", ::getpid(), name);
}

Camera camera_named(const std::filesystem::path& cams, const std::string& name) {
  absl::StatusOr<std::vector<NamedCamera>> cameras = read_cameras(cams);
  EXPECT_TRUE(cameras.ok()) << cameras.status();
  if (cameras.ok()) {
    for (const NamedCamera& named : *cameras) {
      if (named.name == name) return named.camera;
    }
  }
  ADD_FAILURE() << "no camera " << name << " in " << cams;
  return Camera{};
}

Frame render(const Mesh& mesh, const Camera& camera) {
  const Bvh bvh = Bvh::build(mesh);
  absl::StatusOr<Frame> frame = render_reference(mesh, bvh, camera);
  EXPECT_TRUE(frame.ok()) << frame.status();
  return frame.ok() ? *std::move(frame) : Frame();
}

// ---------------------------------------------------------------------------------------------
// The triangle test

TEST(IntersectTriangle, HandComputedPerpendicularHit) {
  const glm::dvec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  const Ray ray{{0.25, 0.5, 2.0}, {0, 0, -1}};
  const std::optional<TriangleHit> hit = intersect_triangle(ray, a, b, c);
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->t, 2.0);
  EXPECT_EQ(hit->barycentric, glm::dvec3(0.25, 0.25, 0.5));  // 0.25 a + 0.25 b + 0.5 c

  // The same triangle given in another order: the weights follow their corners.
  const std::optional<TriangleHit> rotated = intersect_triangle(ray, c, a, b);
  ASSERT_TRUE(rotated);
  EXPECT_EQ(rotated->t, 2.0);
  EXPECT_EQ(rotated->barycentric, glm::dvec3(0.5, 0.25, 0.25));

  // From behind: back faces count.
  const std::optional<TriangleHit> back =
      intersect_triangle({{0.25, 0.5, -3.0}, {0, 0, 1}}, a, b, c);
  ASSERT_TRUE(back);
  EXPECT_EQ(back->t, 3.0);
  EXPECT_EQ(back->barycentric, glm::dvec3(0.25, 0.25, 0.5));
}

TEST(IntersectTriangle, HandComputedObliqueHit) {
  const glm::dvec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  const glm::dvec3 origin(0.0, 0.0, 1.0);
  const glm::dvec3 target(0.2, 0.3, 0.0);  // = 0.5 a + 0.2 b + 0.3 c
  const Ray ray{origin, glm::normalize(target - origin)};
  const std::optional<TriangleHit> hit = intersect_triangle(ray, a, b, c);
  ASSERT_TRUE(hit);
  EXPECT_NEAR(hit->t, std::sqrt(0.04 + 0.09 + 1.0), 1e-15);
  EXPECT_NEAR(hit->barycentric.x, 0.5, 1e-15);
  EXPECT_NEAR(hit->barycentric.y, 0.2, 1e-15);
  EXPECT_NEAR(hit->barycentric.z, 0.3, 1e-15);
}

TEST(IntersectTriangle, MissesOutsideBehindAtTheOriginAndInPlane) {
  const glm::dvec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  EXPECT_FALSE(intersect_triangle({{0.6, 0.6, 1.0}, {0, 0, -1}}, a, b, c));    // outside
  EXPECT_FALSE(intersect_triangle({{0.25, 0.25, 1.0}, {0, 0, 1}}, a, b, c));   // behind
  EXPECT_FALSE(intersect_triangle({{0.25, 0.25, 0.0}, {0, 0, -1}}, a, b, c));  // t = 0 excluded
  EXPECT_FALSE(intersect_triangle({{-1.0, 0.25, 0.0}, {1, 0, 0}}, a, b, c));   // in its plane
  EXPECT_FALSE(intersect_triangle({{0.25, 0.25, 1.0}, {0, 0, 0}}, a, b, c));   // no direction
  EXPECT_FALSE(intersect_triangle({{0.25, 0.25, 1.0}, {0, 0, -kInf}}, a, b, c));
}

TEST(IntersectTriangle, EdgesAndVerticesAreInside) {
  const glm::dvec3 a(0, 0, 0), b(1, 0, 0), c(0, 1, 0);
  for (const glm::dvec3& p :
       {a, b, c, glm::dvec3(0.5, 0, 0), glm::dvec3(0, 0.5, 0), glm::dvec3(0.5, 0.5, 0)}) {
    const std::optional<TriangleHit> hit =
        intersect_triangle({p + glm::dvec3(0, 0, 1), {0, 0, -1}}, a, b, c);
    ASSERT_TRUE(hit) << p.x << "," << p.y;
    EXPECT_EQ(hit->t, 1.0);
  }
}

TEST(IntersectTriangle, ZeroAreaTrianglesAreNeverHit) {
  const glm::dvec3 p(0.3, 0.3, 0.0), q(1.0, 0.5, 0.0), r(-1.0, -0.5, 0.0);
  const std::vector<std::array<glm::dvec3, 3>> degenerate{
      {p, p, q},  // repeated corner
      {p, p, p},  // a point
      {glm::dvec3(-1.5, 0.25, 0.25), glm::dvec3(0, 0.25, 0.25), glm::dvec3(1.5, 0.25, 0.25)},
      {glm::dvec3(-1, -1, 0.5), glm::dvec3(0, 0, 0.5), glm::dvec3(1, 1, 0.5)},  // diagonal
      {r, glm::dvec3(0.0), q + q},  // collinear through the origin
  };
  for (const auto& tri : degenerate) {
    EXPECT_TRUE(has_zero_area(tri[0], tri[1], tri[2]));
    // Rays straight at each corner and at the middle, from several directions.
    for (const glm::dvec3& target : {tri[0], tri[1], tri[2], (tri[0] + tri[1] + tri[2]) / 3.0}) {
      for (const glm::dvec3& from :
           {glm::dvec3(0, 0, 5), glm::dvec3(3, 4, 5), glm::dvec3(-2, 1, -3)}) {
        EXPECT_FALSE(intersect_triangle({from, target - from}, tri[0], tri[1], tri[2]));
      }
    }
  }
  EXPECT_FALSE(has_zero_area(glm::dvec3(0, 0, 0), glm::dvec3(1, 0, 0), glm::dvec3(0, 1e-300, 0)));
}

// With e = 2^-52: (1 + e)^2 rounds to 1 + 2e, so a cross product term of that kind rounds to 0
// although its exact value is e^2. The exact fallback must see the difference.
constexpr double kEps = 0x1p-52;

TEST(IntersectTriangle, AreaBelowRoundingIsNotZero) {
  const glm::dvec3 a(0, 0, 0), b(1 + kEps, 1, 0), c(1 + 2 * kEps, 1 + kEps, 0);
  EXPECT_FALSE(has_zero_area(a, b, c));
  EXPECT_EQ(area_normal(a, b, c), glm::dvec3(0, 0, kEps * kEps));
  EXPECT_EQ(area_normal(a, c, b), glm::dvec3(0, 0, -kEps * kEps));
}

// An edge that passes 2^-104 (relative) beside the ray: its edge function rounds to 0 in double,
// which alone would let both triangles of the edge claim the ray. The exact fallback gives the
// ray to exactly one of them, the same one in the BVH.
TEST(IntersectTriangle, EdgeFunctionBelowRoundingDecidesTheSide) {
  const Ray ray{{0, 0, 1}, {0, 0, -1}};
  const glm::dvec3 p(1, 1 + kEps, 0), q(-(1 + kEps), -(1 + 2 * kEps), 0);
  const glm::dvec3 r1(1, -1, 0), r2(-1, 1, 0);
  const bool hits_first = intersect_triangle(ray, p, q, r1).has_value();
  const bool hits_second = intersect_triangle(ray, q, p, r2).has_value();
  EXPECT_NE(hits_first, hits_second);
  // The exact side: cross(q - p, o - p) = (2 + e)(1 + e) - (2 + 3e) = e^2 > 0, as for r1.
  EXPECT_TRUE(hits_first);
  // The triangle that owns the ray gets the higher id, so a tie would show.
  const Mesh mesh = mesh_of({p, q, r1, r2}, {{1, 0, 3}, {0, 1, 2}});
  const std::optional<RayHit> hit = Bvh::build(mesh).intersect(ray);
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->id, 1u);
}

// ---------------------------------------------------------------------------------------------
// The BVH

TEST(Bvh, SingleTriangleReportsGlobalIdLocalIndexAndMeshCorners) {
  // Corners listed so that the canonical order differs from the mesh's.
  Mesh mesh = mesh_of({{1, 0, 0}, {0, 1, 0}, {0, 0, 0}}, {{1, 2, 0}});
  mesh.triangle_ids = {42};
  const Bvh bvh = Bvh::build(mesh);
  const std::optional<RayHit> hit = bvh.intersect({{0.25, 0.5, 2.0}, {0, 0, -1}});
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->t, 2.0);
  EXPECT_EQ(hit->id, 42u);
  EXPECT_EQ(hit->triangle, 0u);
  // mesh corners x,y,z are positions 1 = (0,1,0), 2 = (0,0,0), 0 = (1,0,0).
  EXPECT_EQ(hit->barycentric, glm::dvec3(0.5, 0.25, 0.25));
  EXPECT_FALSE(bvh.intersect({{0.75, 0.75, 2.0}, {0, 0, -1}}));
}

TEST(Bvh, ZeroAreaTrianglesAreLeftOutAndNeverHit) {
  const Mesh only_degenerate =
      mesh_of({{0, 0, 0}, {1, 1, 1}, {2, 2, 2}}, {{0, 1, 2}, {0, 0, 1}, {2, 2, 2}});
  const Bvh empty = Bvh::build(only_degenerate);
  EXPECT_TRUE(empty.triangles().empty());
  EXPECT_EQ(empty.mesh_triangle_count(), 3u);
  EXPECT_FALSE(empty.intersect({{1, 1, 5}, {0, 0, -1}}));

  // A zero-area triangle in front of a real one: the real one is hit.
  const Mesh mixed =
      mesh_of({{-1, -1, 1}, {0, 0, 1}, {1, 1, 1}, {-2, -2, 0}, {2, -2, 0}, {0, 2, 0}},
              {{0, 1, 2}, {3, 4, 5}});
  const std::optional<RayHit> hit = Bvh::build(mixed).intersect({{0, 0, 3}, {0, 0, -1}});
  ASSERT_TRUE(hit);
  EXPECT_EQ(hit->id, 1u);
  EXPECT_EQ(hit->t, 3.0);
}

// Ties at the same t go to the lower id whatever the mesh order, the BVH's order, or how the
// duplicate lists its corners (identical, rotated, reversed, or from distinct coincident
// vertices).
TEST(Bvh, TiesGoToTheLowerId) {
  const std::vector<glm::dvec3> corners{{-1, -1, 0.5}, {1.5, -0.75, 0.25}, {0.1, 1.3, -0.5}};
  const std::vector<glm::uvec3> duplicates{{0, 1, 2}, {1, 2, 0}, {2, 1, 0}, {3, 4, 5}};
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  for (const glm::uvec3& duplicate : duplicates) {
    for (bool duplicate_first : {false, true}) {
      for (bool explicit_ids : {false, true}) {
        Mesh mesh;
        mesh.positions = corners;
        mesh.positions.insert(mesh.positions.end(), corners.begin(), corners.end());
        // Clutter so that the pair does not sit alone in one leaf.
        for (int k = 0; k < 50; ++k) {
          const glm::dvec3 centre(4.0 * unit(rng), 4.0 * unit(rng), 4.0 + unit(rng));
          const auto base = static_cast<std::uint32_t>(mesh.positions.size());
          for (int c = 0; c < 3; ++c) {
            mesh.positions.push_back(centre + 0.3 * glm::dvec3(unit(rng), unit(rng), unit(rng)));
          }
          mesh.triangles.emplace_back(base, base + 1, base + 2);
        }
        const glm::uvec3 original(0, 1, 2);
        mesh.triangles.insert(mesh.triangles.begin() + 17, duplicate_first ? duplicate : original);
        mesh.triangles.insert(mesh.triangles.begin() + 33, duplicate_first ? original : duplicate);
        if (explicit_ids) {
          for (std::uint32_t t = 0; t < mesh.triangle_count(); ++t)
            mesh.triangle_ids.push_back(1000 - 3 * t);
        }
        const TriangleId expected = std::min(mesh.id_of(17), mesh.id_of(33));
        const Bvh bvh = Bvh::build(mesh);
        int hits = 0;
        for (int k = 0; k < 400; ++k) {
          const glm::dvec3 origin(0.3 * unit(rng), 0.3 * unit(rng), -5.0);
          const glm::dvec3 target(unit(rng), unit(rng), 0.0);
          const std::optional<RayHit> hit = bvh.intersect({origin, target - origin});
          if (!hit) continue;
          // The clutter lies behind z = 3; anything nearer is the pair.
          if (hit->t * glm::length(target - origin) > 6.0) continue;
          ++hits;
          ASSERT_EQ(hit->id, expected) << "duplicate " << duplicate.x << duplicate.y << duplicate.z;
        }
        EXPECT_GT(hits, 100);
      }
    }
  }
}

// Random soup with duplicates, slivers, zero-area and axis-aligned triangles: the BVH finds
// exactly the brute-force answer (same id, same t to the bit), so its shape never matters.
TEST(Bvh, MatchesBruteForceExactly) {
  std::mt19937_64 rng(1234);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::uniform_int_distribution<int> kind(0, 9);
  Mesh mesh;
  for (int t = 0; t < 3000; ++t) {
    const glm::dvec3 centre(unit(rng), unit(rng), unit(rng));
    const double size = std::pow(10.0, -2.5 + 2.5 * (0.5 + 0.5 * unit(rng)));
    std::array<glm::dvec3, 3> p;
    for (glm::dvec3& v : p) v = centre + size * glm::dvec3(unit(rng), unit(rng), unit(rng));
    const int k = kind(rng);
    if (k == 0) {
      for (glm::dvec3& v : p) v.z = std::round(centre.z * 4.0) / 4.0;  // shared axis planes
    } else if (k == 1) {
      p[2] = p[1];  // zero area
    } else if (k == 2 && t > 0) {
      // A duplicate of an earlier triangle, corners rotated.
      const glm::uvec3 earlier = mesh.triangles[static_cast<std::size_t>(t) / 2];
      p = {mesh.positions[earlier.y], mesh.positions[earlier.z], mesh.positions[earlier.x]};
    }
    const auto base = static_cast<std::uint32_t>(mesh.positions.size());
    for (const glm::dvec3& v : p) mesh.positions.push_back(v);
    mesh.triangles.emplace_back(base, base + 1, base + 2);
  }
  const Bvh bvh = Bvh::build(mesh);
  EXPECT_LT(bvh.triangles().size(), mesh.triangle_count());  // the zero-area ones left out
  int hits = 0;
  for (int k = 0; k < 4000; ++k) {
    const glm::dvec3 origin = 2.0 * glm::dvec3(unit(rng), unit(rng), unit(rng));
    const glm::dvec3 target(0.5 * unit(rng), 0.5 * unit(rng), 0.5 * unit(rng));
    const Ray ray{origin, glm::normalize(target - origin)};
    const std::optional<RayHit> expected = brute_force(mesh, ray);
    const std::optional<RayHit> actual = bvh.intersect(ray);
    ASSERT_EQ(actual.has_value(), expected.has_value()) << "ray " << k;
    if (!expected) continue;
    ++hits;
    ASSERT_EQ(actual->id, expected->id) << "ray " << k;
    ASSERT_EQ(actual->t, expected->t) << "ray " << k;
    ASSERT_EQ(actual->barycentric, expected->barycentric) << "ray " << k;
  }
  EXPECT_GT(hits, 2000);
}

TEST(Bvh, BuildDoesNotDependOnThreads) {
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  Mesh mesh;
  for (int t = 0; t < 100000; ++t) {
    const glm::dvec3 centre(unit(rng), unit(rng), unit(rng));
    const auto base = static_cast<std::uint32_t>(mesh.positions.size());
    for (int c = 0; c < 3; ++c) {
      mesh.positions.push_back(centre + 0.01 * glm::dvec3(unit(rng), unit(rng), unit(rng)));
    }
    mesh.triangles.emplace_back(base, base + 1, base + 2);
  }
  const Bvh one = Bvh::build(mesh, {.threads = 1});
  const Bvh four = Bvh::build(mesh, {.threads = 4});
  ASSERT_EQ(one.nodes().size(), four.nodes().size());
  EXPECT_EQ(one.depth(), four.depth());
  for (std::size_t i = 0; i < one.nodes().size(); ++i) {
    ASSERT_EQ(one.nodes()[i].bounds, four.nodes()[i].bounds) << i;
    ASSERT_EQ(one.nodes()[i].offset, four.nodes()[i].offset) << i;
    ASSERT_EQ(one.nodes()[i].triangle_count, four.nodes()[i].triangle_count) << i;
  }
  for (std::size_t i = 0; i < one.triangles().size(); ++i) {
    ASSERT_EQ(one.triangles()[i].id, four.triangles()[i].id) << i;
  }
  EXPECT_LE(one.depth(), 96);
}

// ---------------------------------------------------------------------------------------------
// Watertightness on the closed cube (shared/scenes/README.md, hard/cube.*)

TEST(Cube, ReadmeAnswersAtTheCentres) {
  const Mesh cube = cube_mesh();
  const std::filesystem::path cams = kScenesDir / "hard" / "cube.cams";

  const Frame diag = render(cube, camera_named(cams, "cube_face_diag"));
  ASSERT_EQ(diag.width, 513u);
  EXPECT_EQ(diag.primid[diag.index(256, 256)], 8u);
  EXPECT_EQ(diag.z[diag.index(256, 256)], 4.0f);

  const Frame vertex = render(cube, camera_named(cams, "cube_vertex"));
  EXPECT_EQ(vertex.primid[vertex.index(256, 256)], 0u);
  EXPECT_FLOAT_EQ(vertex.z[vertex.index(256, 256)], static_cast<float>(4.0 * std::sqrt(3.0)));

  const Frame vertex_tele = render(cube, camera_named(cams, "cube_vertex_tele"));
  EXPECT_EQ(vertex_tele.primid[vertex_tele.index(256, 256)], 0u);
  EXPECT_FLOAT_EQ(vertex_tele.z[vertex_tele.index(256, 256)],
                  static_cast<float>(49.0 * std::sqrt(3.0)));

  // Every ray of the centre row runs in the plane x = y, so it meets the edge x = y = 1 (or
  // nothing): triangles 0 (+x) and 5 (+y) tie there, and 0 wins, also at the edge's ends.
  for (const char* name : {"cube_edge", "cube_edge_tele"}) {
    SCOPED_TRACE(name);
    const Frame edge = render(cube, camera_named(cams, name));
    int hits = 0;
    for (std::uint32_t x = 0; x < edge.width; ++x) {
      const TriangleId id = edge.primid[edge.index(x, 256)];
      if (id == kNoTriangle) continue;
      ++hits;
      ASSERT_EQ(id, 0u) << "x " << x;
    }
    EXPECT_EQ(edge.primid[edge.index(256, 256)], 0u);
    EXPECT_GT(hits, 50);
  }
}

// Every pixel of every hard/cube.cams camera: a ray through the box's inside hits, a ray clear
// of it misses, Z is the distance to the box, and the first hit is a front face unless a front
// face ties it at the same t (a ray that only grazes the silhouette edge).
TEST(Cube, NoHolesNoPhantomHitsNoBackFacesThroughCracks) {
  const Mesh cube = cube_mesh();
  absl::StatusOr<std::vector<NamedCamera>> cameras =
      read_cameras(kScenesDir / "hard" / "cube.cams");
  ASSERT_TRUE(cameras.ok()) << cameras.status();
  ASSERT_EQ(cameras->size(), 5u);
  for (const NamedCamera& named : *cameras) {
    SCOPED_TRACE(named.name);
    const Camera& camera = named.camera;
    const Frame frame = render(cube, camera);
    const CameraBasis camera_basis = basis(camera);
    std::size_t hits = 0;
    for (std::uint32_t y = 0; y < camera.height; ++y) {
      for (std::uint32_t x = 0; x < camera.width; ++x) {
        const glm::dvec3 dir = ray_direction(camera_basis, camera, x, y);
        double t_enter = -kInf, t_exit = kInf;
        for (int axis = 0; axis < 3; ++axis) {
          if (dir[axis] == 0.0) continue;  // no eye of these cameras lies inside a slab's plane
          double t0 = (-1.0 - camera.eye[axis]) / dir[axis];
          double t1 = (1.0 - camera.eye[axis]) / dir[axis];
          if (t0 > t1) std::swap(t0, t1);
          t_enter = std::max(t_enter, t0);
          t_exit = std::min(t_exit, t1);
        }
        const std::size_t i = frame.index(x, y);
        const TriangleId id = frame.primid[i];
        const double margin = 1e-9 * t_enter;
        if (t_exit - t_enter > margin) {
          ASSERT_NE(id, kNoTriangle) << "hole at " << x << "," << y;
        } else if (t_exit - t_enter < -margin) {
          ASSERT_EQ(id, kNoTriangle) << "phantom hit at " << x << "," << y;
        }
        if (id == kNoTriangle) continue;
        ++hits;
        EXPECT_NEAR(frame.z[i], t_enter, 1e-6 * t_enter) << x << "," << y;
        if (glm::dot(dir, cube_face_normal(static_cast<int>(id / 2))) < 0.0) continue;
        // A back face: only where a front face is hit at exactly the same t.
        const double t_hit = brute_force(cube, {camera.eye, dir})->t;
        bool front_ties = false;
        for (std::uint32_t t = 0; t < cube.triangle_count(); ++t) {
          const TriangleCorners c = corners(cube, t);
          const std::optional<TriangleHit> h = intersect_triangle({camera.eye, dir}, c.a, c.b, c.c);
          front_ties |=
              h && h->t == t_hit && glm::dot(dir, cube_face_normal(static_cast<int>(t / 2))) < 0.0;
        }
        ASSERT_TRUE(front_ties) << "back face " << id << " through a crack at " << x << "," << y;
      }
    }
    EXPECT_GT(hits, 1000u);
  }
}

// Rays aimed exactly at edges and vertices (where two, three or six triangles meet) from many
// directions: where every face around the aimed-at point faces the eye, the ray must hit a front
// face at the point's distance.
TEST(Cube, RaysAimedAtEdgesAndVerticesNeverMiss) {
  std::mt19937_64 rng(2024);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> radius(2.5, 60.0);
  std::uniform_int_distribution<int> sixteenth(1, 15);
  for (int n : {1, 4}) {
    SCOPED_TRACE(fmt::format("{0}x{0} quads a face", n));
    const Mesh mesh = subdivided_cube_mesh(n);
    const Bvh bvh = Bvh::build(mesh);
    // Targets: every vertex, and points on every edge at the midpoint and a random sixteenth.
    std::vector<glm::dvec3> targets = mesh.positions;
    for (const glm::uvec3& tri : mesh.triangles) {
      for (int e = 0; e < 3; ++e) {
        const glm::dvec3 p = mesh.positions[tri[e]];
        const glm::dvec3 q = mesh.positions[tri[(e + 1) % 3]];
        targets.push_back(0.5 * (p + q));
        targets.push_back(p + (sixteenth(rng) / 16.0) * (q - p));
      }
    }
    int rays = 0;
    for (int k = 0; k < 150; ++k) {
      const glm::dvec3 eye =
          radius(rng) * glm::normalize(glm::dvec3(normal(rng), normal(rng), normal(rng)));
      for (const glm::dvec3& target : targets) {
        // Every face through the target must face the eye.
        bool visible = true;
        for (int axis = 0; axis < 3; ++axis) {
          if (std::abs(target[axis]) == 1.0) visible &= eye[axis] * target[axis] > 1.0;
        }
        if (!visible) continue;
        ++rays;
        const glm::dvec3 dir = glm::normalize(target - eye);
        const std::optional<RayHit> hit = bvh.intersect({eye, dir});
        ASSERT_TRUE(hit) << "eye " << eye.x << "," << eye.y << "," << eye.z << " target "
                         << target.x << "," << target.y << "," << target.z;
        EXPECT_NEAR(hit->t, glm::length(target - eye), 1e-12 * hit->t);
        EXPECT_LT(glm::dot(dir, geometric_normal(mesh, hit->triangle)), 0.0);
        EXPECT_EQ(glm::dot(geometric_normal(mesh, hit->triangle),
                           cube_face_normal(static_cast<int>(hit->id / (2 * n * n)))),
                  1.0);
      }
    }
    EXPECT_GT(rays, 1000);
  }
}

// ---------------------------------------------------------------------------------------------
// Rendering and shading

// 1x1 images: the one ray is the camera's forward axis exactly.
Camera one_pixel_camera(const glm::dvec3& eye, const glm::dvec3& target) {
  Camera camera;
  camera.eye = eye;
  camera.target = target;
  camera.up = glm::dvec3(0.0, 1.0, 0.0);
  camera.fov_y_deg = 45.0;
  camera.width = 1;
  camera.height = 1;
  return camera;
}

TEST(Render, ShadingMatchesAHandComputation) {
  // The hit (0,0,0) is 5/8 a + 1/8 b + 1/4 c: distinct weights, so a corner mix-up shows.
  Mesh mesh = mesh_of({{-1, -1, 0}, {7, -1, 0}, {-1, 3, 0}}, {{0, 1, 2}});
  mesh.colors = {{255, 0, 0}, {0, 255, 0}, {0, 0, 255}};
  mesh.normals = {{0, 0, 1}, {1, 0, 0}, {0, 1, 0}};
  const glm::dvec3 albedo(5.0 / 8.0, 1.0 / 8.0, 1.0 / 4.0);
  // n = (1/8, 1/4, 5/8) / |.|, v = (0, 0, 1): dot(n, v) = 5 / sqrt(30).
  const double k = 5.0 / std::sqrt(30.0);
  const glm::dvec3 expected = albedo * (0.1 + 0.7 * k) + 0.2 * std::pow(k, 32.0);

  // From the front and from behind (the normal turns to face the viewer): the same color.
  for (const double side : {1.0, -1.0}) {
    SCOPED_TRACE(side);
    const Frame frame = render(mesh, one_pixel_camera({0, 0, 5 * side}, {0, 0, 0}));
    ASSERT_EQ(frame.primid[0], 0u);
    EXPECT_EQ(frame.z[0], 5.0f);
    for (int c = 0; c < 3; ++c) EXPECT_NEAR(frame.rgb[0][c], expected[c], 1e-6) << c;
  }

  // Without normals or colors: the face normal and 0.8 grey. Head on, dot = 1.
  const Mesh plain = mesh_of(mesh.positions, mesh.triangles);
  const Frame head_on = render(plain, one_pixel_camera({0, 0, 5}, {0, 0, 0}));
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(head_on.rgb[0][c], 0.8 * 0.8 + 0.2, 1e-6);
  // From (0, 3, 4): dot(n, v) = 4/5.
  const Frame oblique = render(plain, one_pixel_camera({0, 3, 4}, {0, 0, 0}));
  EXPECT_EQ(oblique.z[0], 5.0f);
  const double oblique_expected = 0.8 * (0.1 + 0.7 * 0.8) + 0.2 * std::pow(0.8, 32.0);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(oblique.rgb[0][c], oblique_expected, 1e-6);

  // A miss reports the background.
  const Frame miss = render(plain, one_pixel_camera({20, 0, 5}, {20, 1, 0}));
  EXPECT_EQ(miss.primid[0], kNoTriangle);
  EXPECT_EQ(miss.z[0], std::numeric_limits<float>::infinity());
  EXPECT_EQ(miss.rgb[0], glm::vec3(0.0f));
}

TEST(Render, RejectsInvalidCamerasAndMismatchedBvh) {
  const Mesh cube = cube_mesh();
  const Bvh bvh = Bvh::build(cube);
  Camera camera = one_pixel_camera({0, 0, 5}, {0, 0, 5});
  EXPECT_EQ(render_reference(cube, bvh, camera).status().code(),
            absl::StatusCode::kInvalidArgument);
  camera = one_pixel_camera({0, 0, 5}, {0, 0, 0});
  const Bvh other = Bvh::build(subdivided_cube_mesh(2));
  EXPECT_EQ(render_reference(cube, other, camera).status().code(),
            absl::StatusCode::kFailedPrecondition);
}

TEST(Render, FrameDoesNotDependOnThreads) {
  const Mesh mesh = subdivided_cube_mesh(3);
  const Bvh bvh = Bvh::build(mesh);
  Camera camera = one_pixel_camera({3, 2.5, 4}, {0, 0, 0});
  camera.width = 96;
  camera.height = 64;
  absl::StatusOr<Frame> one = render_reference(mesh, bvh, camera, {.threads = 1});
  absl::StatusOr<Frame> three = render_reference(mesh, bvh, camera, {.threads = 3});
  ASSERT_TRUE(one.ok() && three.ok());
  EXPECT_EQ(one->primid, three->primid);
  EXPECT_EQ(one->z, three->z);
  EXPECT_EQ(one->rgb, three->rgb);
}

// ---------------------------------------------------------------------------------------------
// Scenes from files (hard/*.ply)

TEST(Scenes, CubePlyIsTheCubeOfTheReadme) {
  const Mesh file = testing::load_scene(kScenesDir / "hard" / "cube.ply");
  const Mesh expected = cube_mesh();
  EXPECT_EQ(file.positions, expected.positions);
  EXPECT_EQ(file.triangles, expected.triangles);
}

// bunny_dups.ply = bunny.ply + a duplicate of every face (identical, rotated, reversed) + zero
// area faces: every frame must be the bunny's, ties going to the original, lower ids.
TEST(Scenes, BunnyDuplicatesRenderAsTheBunny) {
  const Mesh bunny = testing::load_scene(kScenesDir / "bunny.ply");
  const Mesh dups = testing::load_scene(kScenesDir / "hard" / "bunny_dups.ply");
  ASSERT_EQ(bunny.triangle_count(), 3674u);
  ASSERT_EQ(dups.triangle_count(), 8923u);
  const Bvh bunny_bvh = Bvh::build(bunny);
  const Bvh dups_bvh = Bvh::build(dups);
  for (int view : {0, 8, 20, 28}) {
    SCOPED_TRACE(view);
    const Camera camera = orbit_camera(bunny.bounds(), view, 96, 96);
    ASSERT_EQ(orbit_camera(dups.bounds(), view, 96, 96).eye, camera.eye);
    absl::StatusOr<Frame> expected = render_reference(bunny, bunny_bvh, camera);
    absl::StatusOr<Frame> actual = render_reference(dups, dups_bvh, camera);
    ASSERT_TRUE(expected.ok() && actual.ok());
    const FrameDifference difference = compare(*actual, *expected);
    EXPECT_EQ(difference.primid_mismatches, 0u);
    EXPECT_EQ(actual->z, expected->z);
  }
}

// hard/degenerate.ply from the front (view 0): where triangle 0 (inside square S0, coplanar with
// it) is hit it wins the tie; the rest of S0 is 1 or 2, S1 behind it 6 or 7; the duplicates
// (3, 4, 5, 8, 9) and the zero-area triangles (10..15) are never reported.
TEST(Scenes, DegenerateFromTheFront) {
  const Mesh mesh = testing::load_scene(kScenesDir / "hard" / "degenerate.ply");
  ASSERT_EQ(mesh.triangle_count(), 16u);
  const Camera camera = orbit_camera(mesh.bounds(), 0, 128, 128);
  const Frame frame = render(mesh, camera);
  const CameraBasis camera_basis = basis(camera);
  std::array<int, 16> count{};
  for (std::uint32_t y = 0; y < camera.height; ++y) {
    for (std::uint32_t x = 0; x < camera.width; ++x) {
      const TriangleId id = frame.primid[frame.index(x, y)];
      const Ray ray{camera.eye, ray_direction(camera_basis, camera, x, y)};
      std::array<bool, 16> hit{};
      for (std::uint32_t t = 0; t < 16; ++t) {
        const TriangleCorners c = corners(mesh, t);
        hit[t] = intersect_triangle(ray, c.a, c.b, c.c).has_value();
      }
      if (hit[0]) {
        ASSERT_EQ(id, 0u) << x << "," << y;
      } else if (hit[1] || hit[2]) {
        ASSERT_TRUE(id == 1 || id == 2) << id << " at " << x << "," << y;
      } else if (hit[6] || hit[7]) {
        ASSERT_TRUE(id == 6 || id == 7) << id << " at " << x << "," << y;
      } else {
        ASSERT_EQ(id, kNoTriangle) << x << "," << y;
      }
      if (id != kNoTriangle) ++count[id];
    }
  }
  EXPECT_GT(count[0], 100);
  EXPECT_GT(count[1] + count[2], 100);
  EXPECT_GT(count[6] + count[7], 100);
}

// hard/grid_flat.ply: 256 x 256 cells in the plane y = 0. Every ray that comes down onto the grid
// hits it at the plane's distance, also along the shared cell diagonals (`graze_diag`'s centre
// column) and at grazing angles; with the eye in the plane (`edge_on`) nothing is hit.
TEST(Scenes, FlatGridHasNoHolesAndEdgeOnRaysMiss) {
  const Mesh grid = testing::load_scene(kScenesDir / "hard" / "grid_flat.ply");
  ASSERT_EQ(grid.triangle_count(), 131072u);
  const Bvh bvh = Bvh::build(grid);
  const std::filesystem::path cams = kScenesDir / "hard" / "grid_flat.cams";
  for (const char* name : {"grid_flat_graze", "grid_flat_graze_diag", "grid_flat_graze_ultra"}) {
    SCOPED_TRACE(name);
    const Camera camera = camera_named(cams, name);
    absl::StatusOr<Frame> frame = render_reference(grid, bvh, camera);
    ASSERT_TRUE(frame.ok()) << frame.status();
    const CameraBasis camera_basis = basis(camera);
    std::size_t hits = 0;
    for (std::uint32_t y = 0; y < camera.height; ++y) {
      for (std::uint32_t x = 0; x < camera.width; ++x) {
        const glm::dvec3 dir = ray_direction(camera_basis, camera, x, y);
        const std::size_t i = frame->index(x, y);
        const double t = -camera.eye.y / dir.y;
        const glm::dvec3 p = camera.eye + t * dir;
        if (!(t > 0.0) || std::abs(p.x) > 256.0 || std::abs(p.z) > 256.0) {
          ASSERT_EQ(frame->primid[i], kNoTriangle) << x << "," << y;
          continue;
        }
        if (std::abs(p.x) > 255.999 || std::abs(p.z) > 255.999) continue;  // the rim
        ASSERT_NE(frame->primid[i], kNoTriangle) << "hole at " << x << "," << y;
        ASSERT_NEAR(frame->z[i], t, 1e-6 * t) << x << "," << y;
        ++hits;
      }
    }
    EXPECT_GT(hits, 500u);  // graze_ultra, 0.001 above the plane, sees the grid only far away
  }
  const Camera diag = camera_named(cams, "grid_flat_graze_diag");
  absl::StatusOr<Frame> frame = render_reference(grid, bvh, diag);
  ASSERT_TRUE(frame.ok());
  EXPECT_NE(frame->primid[frame->index(256, 256)], kNoTriangle);  // the vertex of 6 triangles
  EXPECT_FLOAT_EQ(frame->z[frame->index(256, 256)],
                  static_cast<float>(glm::length(diag.target - diag.eye)));

  absl::StatusOr<Frame> edge_on =
      render_reference(grid, bvh, camera_named(cams, "grid_flat_edge_on"));
  ASSERT_TRUE(edge_on.ok());
  EXPECT_EQ(std::count(edge_on->primid.begin(), edge_on->primid.end(), kNoTriangle),
            static_cast<std::ptrdiff_t>(edge_on->pixel_count()));
}

// ---------------------------------------------------------------------------------------------
// Frame files

TEST(ImageIo, SrgbEncoding) {
  EXPECT_EQ(encode_srgb8(0.0f), 0);
  EXPECT_EQ(encode_srgb8(1.0f), 255);
  EXPECT_EQ(encode_srgb8(0.5f), 188);       // 187.516
  EXPECT_EQ(encode_srgb8(0.0031308f), 10);  // 10.31, the end of the linear segment
  EXPECT_EQ(encode_srgb8(0.2f), 124);       // 123.555
  EXPECT_EQ(encode_srgb8(0.9f), 243);       // 243.445
  EXPECT_EQ(encode_srgb8(-1.0f), 0);
  EXPECT_EQ(encode_srgb8(2.0f), 255);
  EXPECT_EQ(encode_srgb8(std::numeric_limits<float>::quiet_NaN()), 0);
}

// A small rendered frame whose rows and columns all differ, with a marked top row.
Frame test_frame() {
  Camera camera = one_pixel_camera({3, 2.5, 4}, {0, 0, 0});
  camera.width = 40;
  camera.height = 24;
  Frame frame = render(subdivided_cube_mesh(2), camera);
  for (std::uint32_t x = 0; x < frame.width; ++x) {
    frame.primid[frame.index(x, 0)] = 1000 + x;
    frame.rgb[frame.index(x, 0)] = glm::vec3(static_cast<float>(x) / 40.0f, 1.0f, 0.0f);
  }
  return frame;
}

TEST(ImageIo, ExrRoundTripIsBitExact) {
  const Frame frame = test_frame();
  ASSERT_NE(std::count(frame.primid.begin(), frame.primid.end(), kNoTriangle), 0);
  const std::filesystem::path path = temp_path("frame.exr");
  ASSERT_TRUE(write_exr(path, frame).ok());
  absl::StatusOr<Frame> back = read_exr(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->width, frame.width);
  EXPECT_EQ(back->height, frame.height);
  EXPECT_EQ(back->primid, frame.primid);
  ASSERT_EQ(back->z.size(), frame.z.size());
  EXPECT_EQ(std::memcmp(back->z.data(), frame.z.data(), frame.z.size() * sizeof(float)), 0);
  EXPECT_EQ(back->rgb, frame.rgb);
  EXPECT_EQ(back->primid[back->index(7, 0)], 1007u);  // row 0 is the top row
  std::filesystem::remove(path);
}

TEST(ImageIo, PngRoundTrip) {
  const Frame frame = test_frame();
  const std::filesystem::path path = temp_path("frame.png");
  ASSERT_TRUE(write_png(path, frame).ok());
  absl::StatusOr<Rgb8Image> back = read_png(path);
  ASSERT_TRUE(back.ok()) << back.status();
  const Rgb8Image expected = to_srgb8(frame);
  EXPECT_EQ(back->width, frame.width);
  EXPECT_EQ(back->height, frame.height);
  EXPECT_EQ(back->rgb, expected.rgb);
  EXPECT_EQ(back->rgb[3 * 20 + 1], 255);  // the marked top row: green 1.0
  EXPECT_EQ(back->rgb[3 * 20 + 0], encode_srgb8(0.5f));

  // A PNG is not a data frame: read_exr names the file and the missing channel.
  const absl::StatusOr<Frame> not_exr = read_exr(path);
  EXPECT_EQ(not_exr.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(std::string(not_exr.status().message()).find(path.string()), std::string::npos);
  std::filesystem::remove(path);
}

TEST(ImageIo, ErrorsNameTheFile) {
  const std::filesystem::path missing = temp_path("does_not_exist.exr");
  const absl::StatusOr<Frame> frame = read_exr(missing);
  EXPECT_EQ(frame.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(std::string(frame.status().message()).find(missing.string()), std::string::npos);
  const std::filesystem::path unwritable = temp_path("no_such_dir") / "frame.png";
  const absl::Status written = write_png(unwritable, test_frame());
  EXPECT_FALSE(written.ok());
  EXPECT_NE(std::string(written.message()).find(unwritable.string()), std::string::npos);
}

}  // namespace
}  // namespace shardcast::scene
