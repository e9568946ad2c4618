#include "scene/ray_routing.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include "scene/generators.h"

namespace shardcast::scene {
namespace {

using glm::dvec3;

struct RoutingScene {
  std::string name;
  Mesh mesh;
};

std::vector<RoutingScene> routing_scenes() {
  std::vector<RoutingScene> scenes;
  // The lattice puts faces and vertices on round coordinates a split plane may take; the far
  // sphere makes the re-basing origin matter.
  scenes.push_back({"lattice", make_lattice(4)});
  scenes.push_back({"sphere", make_sphere(3000, false)});
  scenes.push_back({"far_sphere", offset_mesh(make_sphere(3000, false), dvec3(1e5, -3e4, 2e5))});
  return scenes;
}

// The exact clip a worker does for a cell, from [0, far] on re-based coordinates.
struct Interval {
  bool hit = false;
  double t0 = 0.0, t1 = kClipFarAway;
};
Interval clip(const dvec3& rebased_eye, const dvec3& d, const Bounds3d& box, const dvec3& origin) {
  Interval interval;
  interval.hit = clip_to_box(rebased_eye, d, box.lo - origin, box.hi - origin, interval.t0,
                             interval.t1);
  return interval;
}

// Whether the ray meets the open box, by position on axes it runs parallel to (on the others
// a positive-length clip says it).
bool parallel_axes_inside(const dvec3& rebased_eye, const dvec3& d, const Bounds3d& box,
                          const dvec3& origin) {
  for (int k = 0; k < 3; ++k) {
    if (std::abs(d[k]) > kClipParallelEpsilon) continue;
    if (!(rebased_eye[k] > box.lo[k] - origin[k] && rebased_eye[k] < box.hi[k] - origin[k]))
      return false;
  }
  return true;
}

class RayRouting : public ::testing::TestWithParam<std::uint32_t> {
 protected:
  struct Checked {
    std::size_t pixels_in_scene = 0;
    std::size_t cells_visited = 0;
  };

  // Checks (a) the first cell and (b) the route of every pixel of `camera` against a brute
  // force over all cells.
  static void check_camera(const BspTree& tree, const dvec3& origin, const Camera& camera,
                           const std::string& what, Checked& checked) {
    absl::StatusOr<RayRouter> router = RayRouter::create(tree, origin, camera);
    ASSERT_TRUE(router.ok()) << router.status();
    const dvec3 extent = tree.root_box.extent();
    const double scene_size = std::max({extent.x, extent.y, extent.z});
    const dvec3 rebased_eye = camera.eye - origin;
    for (std::uint32_t y = 0; y < camera.height; ++y) {
      for (std::uint32_t x = 0; x < camera.width; ++x) {
        const std::string pixel = what + " pixel " + std::to_string(x) + "," + std::to_string(y);
        const dvec3 d = ray_direction(basis(camera), camera, x, y);
        ASSERT_EQ(router->direction(x, y), d);
        const Interval scene = clip(rebased_eye, d, tree.root_box, origin);
        const std::optional<std::uint32_t> first = router->first_cell(x, y);
        if (!scene.hit) {
          EXPECT_FALSE(first.has_value()) << pixel;
          for (std::uint32_t c = 0; c < tree.cell_count(); ++c)
            EXPECT_FALSE(router->crosses_cell(x, y, c)) << pixel;
          continue;
        }
        ++checked.pixels_in_scene;
        ASSERT_TRUE(first.has_value()) << pixel;
        const double tolerance = 1e-9 * (scene_size + scene.t1);

        // (a) The first cell's box holds the entry point and the ray runs on into it.
        const Interval entered = clip(rebased_eye, d, tree.cells[*first], origin);
        ASSERT_TRUE(entered.hit) << pixel << ": first cell " << *first << " not on the ray";
        EXPECT_LE(entered.t0, scene.t0 + tolerance) << pixel;
        EXPECT_GE(entered.t1, scene.t0) << pixel;
        if (scene.t1 - scene.t0 > tolerance) {
          EXPECT_GT(entered.t1, scene.t0) << pixel;
        }

        // (b) The route: strictly later exits, no cell twice, no gap, to the scene's exit.
        std::vector<std::uint32_t> route{*first};
        double previous_exit = entered.t1;
        for (;;) {
          const std::optional<std::uint32_t> next = router->next_cell(x, y, route.back());
          if (!next) break;
          ASSERT_LT(route.size(), tree.cell_count()) << pixel << ": the route does not end";
          ASSERT_EQ(std::count(route.begin(), route.end(), *next), 0) << pixel << ": repeats";
          const Interval in_next = clip(rebased_eye, d, tree.cells[*next], origin);
          ASSERT_TRUE(in_next.hit) << pixel;
          EXPECT_GT(in_next.t1, previous_exit) << pixel;
          EXPECT_LE(in_next.t0, previous_exit + tolerance) << pixel << ": a gap before " << *next;
          previous_exit = in_next.t1;
          route.push_back(*next);
        }
        EXPECT_GE(previous_exit, scene.t1 - tolerance) << pixel << ": ends inside the scene";
        checked.cells_visited += route.size();


        // Brute force: every cell whose interior the segment crosses with positive length is
        // visited; every visited cell's closed box meets the segment (crosses_cell).
        for (std::uint32_t c = 0; c < tree.cell_count(); ++c) {
          Interval segment = scene;
          const Bounds3d& box = tree.cells[c];
          segment.hit = clip_to_box(rebased_eye, d, box.lo - origin, box.hi - origin, segment.t0,
                                    segment.t1);
          EXPECT_EQ(router->crosses_cell(x, y, c), segment.hit) << pixel << " cell " << c;
          const bool visited = std::count(route.begin(), route.end(), c) != 0;
          const bool required = segment.hit && segment.t1 - segment.t0 > tolerance &&
                                parallel_axes_inside(rebased_eye, d, box, origin);
          if (required) {
            EXPECT_TRUE(visited) << pixel << ": cell " << c << " skipped";
          }
          if (visited) {
            EXPECT_TRUE(segment.hit) << pixel << ": cell " << c << " not crossed";
          }
        }
      }
    }
  }
};

TEST_P(RayRouting, OrbitCamerasRouteEveryRayThroughTheCellsItCrosses) {
  for (const RoutingScene& scene : routing_scenes()) {
    const std::vector<dvec3> points = representative_points(scene.mesh);
    absl::StatusOr<BspTree> tree = build_bsp(points, scene.mesh.bounds(), GetParam());
    ASSERT_TRUE(tree.ok()) << tree.status();
    const dvec3 origin = tree->root_box.center();
    std::size_t in_scene = 0, visited = 0;
    for (int view : {0, 4, 9, 13, 22, 31}) {
      const Camera camera = orbit_camera(tree->root_box, view, 48, 36);
      Checked checked;
      check_camera(*tree, origin, camera, scene.name + " view " + std::to_string(view), checked);
      in_scene += checked.pixels_in_scene;
      visited += checked.cells_visited;
    }
    EXPECT_GT(in_scene, 0u) << scene.name;
    if (GetParam() > 2) {
      EXPECT_GT(visited, in_scene) << scene.name << ": no ray passed on";
    }
  }
}

TEST_P(RayRouting, HardCameras) {
  for (const RoutingScene& scene : routing_scenes()) {
    const std::vector<dvec3> points = representative_points(scene.mesh);
    absl::StatusOr<BspTree> tree = build_bsp(points, scene.mesh.bounds(), GetParam());
    ASSERT_TRUE(tree.ok()) << tree.status();
    const Bounds3d& root = tree->root_box;
    const dvec3 origin = root.center();
    const dvec3 extent = root.extent();
    std::vector<std::pair<std::string, Camera>> cameras;
    auto add = [&](std::string name, const dvec3& eye, const dvec3& target, const dvec3& up) {
      // Odd sizes: the middle column and row have px = 0 and py = 0 exactly.
      cameras.emplace_back(scene.name + " " + name, Camera{eye, target, up, 60.0, 33, 25});
    };
    // Eye inside the scene, inside a cell, looking across several.
    add("eye inside", root.lo + 0.3 * extent, root.hi - 0.1 * extent, dvec3(0.0, 1.0, 0.0));
    add("eye inside backwards", root.lo + 0.7 * extent, root.lo, dvec3(0.0, 1.0, 0.0));
    // Axis-parallel rays (the middle pixel, and the middle row parallel to a plane), from
    // outside and from inside.
    const dvec3 c = root.center();
    add("down -z", dvec3(c.x, c.y, root.hi.z + extent.z), c, dvec3(0.0, 1.0, 0.0));
    add("down +x", dvec3(root.lo.x - extent.x, c.y, c.z), c, dvec3(0.0, 0.0, 1.0));
    add("down -y inside", c, dvec3(c.x, root.lo.y - 1.0, c.z), dvec3(1.0, 0.0, 0.0));
    // Eye and target on split planes (every face a cell has inside the root box), up along the
    // plane's axis: the middle row runs exactly in the plane.
    for (std::uint32_t cell = 0; cell < tree->cell_count(); ++cell) {
      for (int a = 0; a < 3; ++a) {
        const double plane = tree->cells[cell].lo[a];
        if (plane == root.lo[a]) continue;
        const int b = (a + 1) % 3;
        dvec3 eye = c, target = tree->cells[cell].center(), up(0.0);
        eye[a] = target[a] = plane;
        eye[b] = root.lo[b] - 0.5 * extent[b];
        up[a] = 1.0;
        add("on plane " + std::to_string(a) + "=" + std::to_string(plane), eye, target, up);
        // And along an axis inside the plane, from inside the scene.
        dvec3 inside_eye = tree->cells[cell].center(), inside_target = inside_eye;
        inside_eye[a] = inside_target[a] = plane;
        inside_target[b] = root.hi[b] + extent[b];
        add("in plane from inside " + std::to_string(a), inside_eye, inside_target, up);
      }
    }
    for (const auto& [name, camera] : cameras) {
      ASSERT_TRUE(validate(camera).ok()) << name;
      Checked checked;
      check_camera(*tree, origin, camera, name, checked);
      EXPECT_GT(checked.pixels_in_scene, 0u) << name;
    }
  }
}

TEST_P(RayRouting, BatchesEqualSinglePixels) {
  const Mesh mesh = make_sphere(3000, false);
  const std::vector<dvec3> points = representative_points(mesh);
  absl::StatusOr<BspTree> tree = build_bsp(points, mesh.bounds(), GetParam());
  ASSERT_TRUE(tree.ok()) << tree.status();
  const Camera camera = orbit_camera(tree->root_box, 7, 97, 61);
  absl::StatusOr<RayRouter> router = RayRouter::create(*tree, tree->root_box.center(), camera);
  ASSERT_TRUE(router.ok()) << router.status();

  const std::vector<std::uint16_t> first = router->first_cells();
  ASSERT_EQ(first.size(), std::size_t{97} * 61);
  EXPECT_EQ(router->first_cells(1), first);
  EXPECT_EQ(router->first_cells(5), first);
  EXPECT_EQ(router->first_cells(0), first);
  std::vector<std::vector<std::uint32_t>> rays_of_cell(tree->cell_count());
  for (std::uint32_t y = 0; y < camera.height; ++y) {
    for (std::uint32_t x = 0; x < camera.width; ++x) {
      const std::uint32_t id = y * camera.width + x;
      const std::optional<std::uint32_t> cell = router->first_cell(x, y);
      ASSERT_EQ(first[id], cell ? *cell : kNoCell) << x << "," << y;
      if (cell) rays_of_cell[*cell].push_back(id);
    }
  }
  for (std::uint32_t cell = 0; cell < tree->cell_count(); ++cell) {
    std::vector<std::uint32_t> ids = rays_of_cell[cell];
    ids.push_back(router->pixel_count());  // not a pixel: no cell
    const std::vector<std::uint16_t> next = router->next_cells(ids, cell);
    ASSERT_EQ(next.size(), ids.size());
    EXPECT_EQ(router->next_cells(ids, cell, 3), next);
    for (std::size_t i = 0; i + 1 < ids.size(); ++i) {
      const std::optional<std::uint32_t> expected =
          router->next_cell(ids[i] % camera.width, ids[i] / camera.width, cell);
      EXPECT_EQ(next[i], expected ? *expected : kNoCell) << "pixel " << ids[i];
    }
    EXPECT_EQ(next.back(), kNoCell);
  }
}

INSTANTIATE_TEST_SUITE_P(CellCounts, RayRouting, ::testing::Values(1u, 2u, 3u, 5u, 8u));

// A camera comes checked (the service's and the batch's refusals of NaN and degenerate
// cameras are tested where they enter: service_test, cluster_test); the tree is the router's.
TEST(RayRouter, RefusesTreesItCannotRoute) {
  const Mesh mesh = make_sphere(200, false);
  const std::vector<dvec3> points = representative_points(mesh);
  absl::StatusOr<BspTree> tree = build_bsp(points, mesh.bounds(), 2);
  ASSERT_TRUE(tree.ok()) << tree.status();
  const Camera camera = orbit_camera(tree->root_box, 0, 8, 8);
  EXPECT_TRUE(RayRouter::create(*tree, dvec3(0.0), camera).ok());
  const BspTree empty;
  EXPECT_EQ(RayRouter::create(empty, dvec3(0.0), orbit_camera(tree->root_box, 0, 8, 8))
                .status()
                .code(),
            absl::StatusCode::kInvalidArgument);
}

TEST(ClipToBox, MatchesTheKernelsRules) {
  // Parallel axes are tested by position, closed: a ray in a face meets the box.
  double t0 = 0.0, t1 = kClipFarAway;
  EXPECT_TRUE(clip_to_box(dvec3(0.0, 1.0, -5.0), dvec3(0.0, 0.0, 1.0), dvec3(-1.0), dvec3(1.0),
                          t0, t1));
  EXPECT_EQ(t0, 4.0);
  EXPECT_EQ(t1, 6.0);
  t0 = 0.0, t1 = kClipFarAway;
  EXPECT_FALSE(clip_to_box(dvec3(0.0, 1.5, -5.0), dvec3(0.0, 0.0, 1.0), dvec3(-1.0), dvec3(1.0),
                           t0, t1));
  // Behind the eye: nothing left of [0, far].
  t0 = 0.0, t1 = kClipFarAway;
  EXPECT_FALSE(clip_to_box(dvec3(0.0, 0.0, 5.0), dvec3(0.0, 0.0, 1.0), dvec3(-1.0), dvec3(1.0),
                           t0, t1));
  // Inside: from the eye.
  t0 = 0.0, t1 = kClipFarAway;
  EXPECT_TRUE(clip_to_box(dvec3(0.5, 0.0, 0.0), dvec3(-1.0, 0.0, 0.0), dvec3(-1.0), dvec3(1.0),
                          t0, t1));
  EXPECT_EQ(t0, 0.0);
  EXPECT_EQ(t1, 1.5);
}

}  // namespace
}  // namespace shardcast::scene
