// Grid, empty-space map and hierarchy (the bvh traversal's) build times on a ~1M-triangle mesh,
// and the CPU reference traversal's steps per ray with each map. Run by hand:
//   build/tests/bench/grid_bench --benchmark_counters_tabular=true
#include <benchmark/benchmark.h>

#include <cmath>
#include <cstdint>
#include <glm/geometric.hpp>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "scene/bvh_layout.h"
#include "scene/empty_space.h"
#include "scene/grid.h"
#include "scene/mesh.h"

namespace shardcast::scene {
namespace {

// A bumpy UV sphere of 2 * 1000 * 500 = 1,000,000 triangles (the rows at the poles are
// degenerate slivers, as a real scanned mesh has a few): surface cells on a shell, large empty
// regions inside and around, like the thesis's scanned models.
const Mesh& bumpy_sphere() {
  static const Mesh mesh = [] {
    Mesh m;
    const int slices = 1000, stacks = 500;
    for (int j = 0; j <= stacks; ++j) {
      for (int i = 0; i < slices; ++i) {
        const double theta = std::numbers::pi * j / stacks;
        const double phi = 2.0 * std::numbers::pi * i / slices;
        const double r = 1.0 + 0.05 * std::sin(12.0 * phi) * std::sin(9.0 * theta);
        m.positions.emplace_back(r * std::sin(theta) * std::cos(phi), r * std::cos(theta),
                                 r * std::sin(theta) * std::sin(phi));
      }
    }
    auto v = [&](int j, int i) { return static_cast<std::uint32_t>(j * slices + i % slices); };
    for (int j = 0; j < stacks; ++j) {
      for (int i = 0; i < slices; ++i) {
        m.triangles.emplace_back(v(j, i), v(j + 1, i), v(j + 1, i + 1));
        m.triangles.emplace_back(v(j, i), v(j + 1, i + 1), v(j, i + 1));
      }
    }
    return m;
  }();
  return mesh;
}

void report_grid(benchmark::State& state, const UniformGrid& grid, std::size_t triangles) {
  state.counters["triangles"] = static_cast<double>(triangles);
  state.counters["cells"] = static_cast<double>(grid.cell_count());
  state.counters["refs_per_tri"] =
      static_cast<double>(grid.reference_count()) / static_cast<double>(triangles);
  state.counters["grid_MiB"] = static_cast<double>(grid.byte_size()) / (1 << 20);
  state.SetLabel(std::to_string(grid.resolution.x) + "x" + std::to_string(grid.resolution.y) + "x" +
                 std::to_string(grid.resolution.z));
}

// Arguments: density in tenths, threads.
void BM_BuildGrid(benchmark::State& state) {
  const Mesh& mesh = bumpy_sphere();
  GridOptions options;
  options.density = static_cast<double>(state.range(0)) / 10.0;
  options.threads = static_cast<int>(state.range(1));
  const Bounds3d box = mesh.bounds();
  UniformGrid grid;
  for (auto _ : state) {
    absl::StatusOr<UniformGrid> built = build_grid(mesh, box, options);
    if (!built.ok()) {
      state.SkipWithError(built.status().ToString().c_str());
      return;
    }
    grid = *std::move(built);
    benchmark::DoNotOptimize(grid.cell_triangles.data());
  }
  report_grid(state, grid, mesh.triangle_count());
}
BENCHMARK(BM_BuildGrid)
    ->ArgNames({"density10", "threads"})
    ->Args({10, 2})
    ->Args({20, 1})
    ->Args({20, 2})
    ->Args({40, 2})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// The kernels' hierarchy over the same mesh, as a worker builds it beside (or instead of) the
// grid: float corners, every triangle hittable. Argument: threads.
void BM_BuildBvhLayout(benchmark::State& state) {
  const Mesh& mesh = bumpy_sphere();
  std::vector<glm::vec3> positions(mesh.positions.begin(), mesh.positions.end());
  std::vector<std::uint32_t> texels;
  for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
    const glm::uvec3& tri = mesh.triangles[t];
    texels.insert(texels.end(), {tri.x, tri.y, tri.z, static_cast<std::uint32_t>(t)});
  }
  const std::vector<std::uint8_t> hittable(mesh.triangle_count(), 1);
  BvhLayout layout;
  for (auto _ : state) {
    layout = build_bvh_layout(positions, texels, hittable, static_cast<int>(state.range(0)));
    benchmark::DoNotOptimize(layout.nodes.data());
  }
  state.counters["positions_per_tri"] =
      static_cast<double>(layout.node_count()) / static_cast<double>(mesh.triangle_count());
  state.counters["bvh_MiB"] = static_cast<double>(layout.bytes()) / (1 << 20);
}
BENCHMARK(BM_BuildBvhLayout)
    ->ArgNames({"threads"})
    ->Arg(1)
    ->Arg(2)
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

const UniformGrid& sphere_grid() {
  static const UniformGrid grid = *build_grid(bumpy_sphere(), bumpy_sphere().bounds());
  return grid;
}

// Argument: the Traversal.
void BM_BuildMap(benchmark::State& state) {
  const UniformGrid& grid = sphere_grid();
  const auto traversal = static_cast<Traversal>(state.range(0));
  EmptySpaceMap map;
  for (auto _ : state) {
    map = build_empty_space_map(grid, traversal);
    benchmark::DoNotOptimize(map.values.data());
  }
  state.counters["cells"] = static_cast<double>(grid.cell_count());
  state.counters["map_MiB"] = static_cast<double>(map.byte_size()) / (1 << 20);
  state.SetLabel(std::string(to_string(traversal)));
}
BENCHMARK(BM_BuildMap)
    ->DenseRange(static_cast<int>(Traversal::kProximityClouds),
                 static_cast<int>(Traversal::kExtendedAnisotropicChessboard))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Primary rays of a 256^2 pinhole view from outside the sphere, each walked to its first
// non-empty cell (where a caster would start intersecting): steps per ray show what the maps
// skip. Argument: the Traversal.
void BM_FirstNonEmptyCell(benchmark::State& state) {
  const UniformGrid& grid = sphere_grid();
  const auto traversal = static_cast<Traversal>(state.range(0));
  const EmptySpaceMap map = build_empty_space_map(grid, traversal);
  const glm::dvec3 eye(0.6, 0.9, 3.5);
  const glm::dvec3 forward = glm::normalize(-eye);
  const glm::dvec3 right = glm::normalize(glm::cross(forward, glm::dvec3(0, 1, 0)));
  const glm::dvec3 up = glm::cross(right, forward);
  constexpr int kSize = 256;
  std::uint64_t steps = 0, rays = 0;
  for (auto _ : state) {
    for (int y = 0; y < kSize; ++y) {
      for (int x = 0; x < kSize; ++x) {
        const double px = (2.0 * (x + 0.5) / kSize - 1.0) * 0.4;
        const double py = (1.0 - 2.0 * (y + 0.5) / kSize) * 0.4;
        const glm::dvec3 dir = glm::normalize(forward + px * right + py * up);
        steps += traverse(grid, map, eye, dir, 0.0, INFINITY, [](const CellVisit&) {
                   return false;
                 }).steps;
        ++rays;
      }
    }
  }
  state.counters["steps_per_ray"] = static_cast<double>(steps) / static_cast<double>(rays);
  state.counters["Mrays_per_s"] =
      benchmark::Counter(static_cast<double>(rays) / 1e6, benchmark::Counter::kIsRate);
  state.SetLabel(std::string(to_string(traversal)));
}
BENCHMARK(BM_FirstNonEmptyCell)
    ->DenseRange(static_cast<int>(Traversal::kDda),
                 static_cast<int>(Traversal::kExtendedAnisotropicChessboard))
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

}  // namespace
}  // namespace shardcast::scene

BENCHMARK_MAIN();
