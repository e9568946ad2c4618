// shardcast-scene: generate scenes, and inspect one (counts, bounds, attributes, memory, and a
// preview of its BSP partition over N workers).
//
// Exit codes: 0 success, 1 a scene that cannot be loaded or written (one line naming the file
// and the problem), 2 a rejected command line.

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "scene/bsp.h"
#include "scene/bvh_layout.h"
#include "scene/empty_space.h"
#include "scene/generators.h"
#include "scene/grid.h"
#include "scene/ply.h"
#include "scene/timing.h"

namespace {

using namespace shardcast::scene;
using shardcast::Clock;
using shardcast::peak_rss_bytes;

constexpr int kExitLoadFailure = 1;
constexpr int kExitUsage = 2;

double seconds_since(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

struct GenOptions {
  std::string kind;
  std::filesystem::path output;
  std::filesystem::path input;  // the mesh to derive from; the embedded bunny when empty
  std::uint64_t triangles = 1'327'104;
  std::uint32_t nodes = 26;
  std::uint32_t cells = 1468;
  int levels = 0;
  bool normals = false;
  bool double_positions = false;
};

const std::vector<std::string> kKinds = {
    "bunny",      "sphere",    "lattice",     "manuscript", "subdivide",        "cube",
    "degenerate", "grid-flat", "grid-tilted", "bunny-far",  "bunny-far-double", "bunny-dups",
    "stadium",    "turbine"};

absl::StatusOr<Mesh> load_input(const GenOptions& options) {
  if (options.input.empty()) return embedded_bunny();
  return read_ply(options.input);
}

absl::StatusOr<Mesh> generate(const GenOptions& o) {
  const std::string& k = o.kind;
  if (k == "sphere") return make_sphere(o.triangles, o.normals);
  if (k == "lattice") return make_lattice(o.nodes);
  if (k == "turbine") return make_turbine(o.triangles);
  if (k == "cube") return make_cube();
  if (k == "degenerate") return make_degenerate();
  if (k == "grid-flat") return make_flat_grid();
  if (k == "grid-tilted") return make_tilted_grid();
  absl::StatusOr<Mesh> input = load_input(o);
  if (!input.ok()) return input.status();
  if (k == "bunny" || k == "subdivide") return subdivide(*input, o.levels);
  if (k == "bunny-far" || k == "bunny-far-double") return offset_mesh(*input, glm::dvec3(1e5));
  if (k == "bunny-dups") return make_duplicates(*input);
  if (k == "stadium") return make_stadium(*input);
  return absl::InvalidArgumentError(fmt::format("unknown scene kind '{}'", k));
}

// Peak resident memory of this process, MiB.
double peak_rss_mib() { return static_cast<double>(peak_rss_bytes()) / (1024.0 * 1024.0); }

int run_gen(const GenOptions& options) {
  const auto start = Clock::now();
  PlyWriteOptions write;
  if (options.double_positions || options.kind == "bunny-far-double")
    write.position_type = PlyPositionType::kDouble;
  if (options.kind == "manuscript") {
    // Streamed: a page of any size holds the writer's buffer, never the mesh.
    absl::StatusOr<PlyLayout> written = write_manuscript(options.cells, options.output, write);
    if (!written.ok()) {
      fmt::print(stderr, "shardcast-scene: {}\n", std::string(written.status().message()));
      return kExitLoadFailure;
    }
    spdlog::info(
        "wrote {} ({} triangles, {} vertices) in {:.2f} s, streaming; peak memory {:.1f} MiB",
        options.output.string(), written->faces, written->vertices, seconds_since(start),
        peak_rss_mib());
    return 0;
  }
  absl::StatusOr<Mesh> mesh = generate(options);
  if (!mesh.ok()) {
    fmt::print(stderr, "shardcast-scene: {}\n", std::string(mesh.status().message()));
    return kExitLoadFailure;
  }
  if (absl::Status written = write_ply(options.output, *mesh, write); !written.ok()) {
    fmt::print(stderr, "shardcast-scene: {}\n", std::string(written.message()));
    return kExitLoadFailure;
  }
  spdlog::info("wrote {} ({} triangles, {} vertices) in {:.2f} s; peak memory {:.1f} MiB",
               options.output.string(), mesh->triangle_count(), mesh->vertex_count(),
               seconds_since(start), peak_rss_mib());
  return 0;
}

struct InfoOptions {
  std::filesystem::path input;
  std::uint32_t workers = 0;
  bool json = false;
};

double mebibytes(const nlohmann::json& bytes) {
  return static_cast<double>(bytes.get<std::size_t>()) / (1 << 20);
}

nlohmann::json to_json(const Bounds3d& box) {
  return {{"lo", {box.lo.x, box.lo.y, box.lo.z}}, {"hi", {box.hi.x, box.hi.y, box.hi.z}}};
}

int run_info(const InfoOptions& options) {
  const auto start = Clock::now();
  absl::StatusOr<PlyHeaderInfo> header = read_ply_header(options.input);
  absl::StatusOr<Mesh> mesh = header.ok() ? read_ply(options.input) : header.status();
  if (!mesh.ok()) {
    fmt::print(stderr, "shardcast-scene: {}\n", std::string(mesh.status().message()));
    return kExitLoadFailure;
  }
  const double load_seconds = seconds_since(start);
  const Bounds3d box = mesh->bounds();
  nlohmann::json info = {
      {"file", options.input.string()},
      {"format", header->format == PlyFormat::kAscii                ? "ascii"
                 : header->format == PlyFormat::kBinaryLittleEndian ? "binary_little_endian"
                                                                    : "binary_big_endian"},
      {"vertices", mesh->vertex_count()},
      {"triangles", mesh->triangle_count()},
      {"faces", header->face_count},
      {"bounds", to_json(box)},
      {"attributes",
       {{"normals", mesh->has_normals()},
        {"colors", mesh->has_colors()},
        {"double_positions", header->double_positions}}},
      {"mesh_bytes", mesh->byte_size()},
      {"load_seconds", load_seconds},
  };

  if (options.workers > 0) {
    const auto partition_start = Clock::now();
    absl::StatusOr<BspTree> tree = build_bsp(representative_points(*mesh), box, options.workers);
    if (!tree.ok()) {
      fmt::print(stderr, "shardcast-scene: {}: {}\n", options.input.string(),
                 std::string(tree.status().message()));
      return kExitUsage;
    }
    const BspAssignment assignment = assign_triangles(*tree, *mesh);
    const BspStatistics stats = statistics(assignment, mesh->triangle_count());
    nlohmann::json cells = nlohmann::json::array();
    for (std::uint32_t c = 0; c < tree->cell_count(); ++c) {
      // What the worker of this cell would hold: its part of the mesh and the cell's grid, and
      // for each traversal its empty-space map (one is built per run).
      const Mesh part = extract_triangles(*mesh, assignment.cell_triangles[c]);
      absl::StatusOr<UniformGrid> grid = build_grid(part, tree->cells[c]);
      if (!grid.ok()) {
        fmt::print(stderr, "shardcast-scene: {}: cell {}: {}\n", options.input.string(), c,
                   std::string(grid.status().message()));
        return kExitLoadFailure;
      }
      // The bvh traversal's hierarchy over the part, on its corners re-based to the scene's
      // centre as a worker's are (gpu/upload_plan.h rounds that centre to a float spacing; the
      // worker also leaves zero-area triangles out).
      std::vector<glm::vec3> positions(part.vertex_count());
      for (std::size_t v = 0; v < positions.size(); ++v) {
        positions[v] = glm::vec3(part.positions[v] - box.center());
      }
      std::vector<std::uint32_t> texels;
      texels.reserve(4 * part.triangle_count());
      for (std::uint32_t t = 0; t < part.triangle_count(); ++t) {
        texels.insert(texels.end(),
                      {part.triangles[t].x, part.triangles[t].y, part.triangles[t].z, t});
      }
      const std::vector<std::uint8_t> hittable(part.triangle_count(), 1);
      const std::uint64_t bvh_bytes = build_bvh_layout(positions, texels, hittable).bytes();
      nlohmann::json maps;
      for (Traversal t : {Traversal::kProximityClouds, Traversal::kAnisotropicChessboard,
                          Traversal::kExtendedAnisotropicChessboard}) {
        maps[std::string(to_string(t))] = grid->cell_count() * EmptySpaceMap::bytes_per_cell(t);
      }
      cells.push_back(
          {{"cell", c},
           {"box", to_json(tree->cells[c])},
           {"triangles", part.triangle_count()},
           {"vertices", part.vertex_count()},
           {"mesh_bytes", part.byte_size()},
           {"grid_resolution", {grid->resolution.x, grid->resolution.y, grid->resolution.z}},
           {"grid_bytes", grid->byte_size()},
           {"map_bytes", maps},
           {"bvh_bytes", bvh_bytes},
           {"bytes", part.byte_size() + grid->byte_size()}});
    }
    info["partition"] = {{"workers", options.workers},
                         {"cells", cells},
                         {"duplication_ratio", stats.duplication_ratio},
                         {"imbalance", stats.imbalance},
                         {"seconds", seconds_since(partition_start)}};
  }

  if (options.json) {
    fmt::print("{}\n", info.dump());
    return 0;
  }
  fmt::print("{}\n", options.input.string());
  fmt::print("  format      {}\n", info["format"].get<std::string>());
  fmt::print("  vertices    {}\n", mesh->vertex_count());
  fmt::print("  triangles   {} (from {} faces)\n", mesh->triangle_count(), header->face_count);
  fmt::print("  bounds      ({}, {}, {}) .. ({}, {}, {})\n", box.lo.x, box.lo.y, box.lo.z, box.hi.x,
             box.hi.y, box.hi.z);
  fmt::print("  attributes  normals: {}, colors: {}, positions: {}\n",
             mesh->has_normals() ? "yes" : "no", mesh->has_colors() ? "yes" : "no",
             header->double_positions ? "double" : "float");
  fmt::print("  memory      {:.1f} MiB as loaded ({:.2f} s)\n",
             static_cast<double>(mesh->byte_size()) / (1 << 20), load_seconds);
  if (info.contains("partition")) {
    const auto& p = info["partition"];
    fmt::print("  partition   {} cells, duplication ratio {:.4f}, imbalance (max/mean) {:.4f}\n",
               options.workers, p["duplication_ratio"].get<double>(), p["imbalance"].get<double>());
    for (const auto& cell : p["cells"]) {
      const auto& res = cell["grid_resolution"];
      fmt::print(
          "    cell {:3}  {:>10} triangles  mesh {:7.1f} MiB  grid {}x{}x{} {:7.1f} MiB"
          "  (+ map pc {:.1f} / acd {:.1f} / eacd {:.1f} MiB; bvh {:.1f} MiB)\n",
          cell["cell"].get<int>(), cell["triangles"].get<std::size_t>(),
          mebibytes(cell["mesh_bytes"]), res[0].get<int>(), res[1].get<int>(), res[2].get<int>(),
          mebibytes(cell["grid_bytes"]), mebibytes(cell["map_bytes"]["pc"]),
          mebibytes(cell["map_bytes"]["acd"]), mebibytes(cell["map_bytes"]["eacd"]),
          mebibytes(cell["bvh_bytes"]));
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  spdlog::set_pattern("[%H:%M:%S.%e] %v");
  CLI::App app{"shardcast-scene: generate and inspect triangle-mesh scenes"};
  app.require_subcommand(1);

  GenOptions gen;
  CLI::App* gen_cmd = app.add_subcommand("gen", "Generate a scene and write it as binary PLY");
  gen_cmd->add_option("kind", gen.kind, "What to generate")
      ->required()
      ->check(CLI::IsMember(kKinds));
  gen_cmd->add_option("-o,--output", gen.output, "The PLY file to write")->required();
  gen_cmd
      ->add_option("--input", gen.input,
                   "The mesh to derive from (bunny*, subdivide, stadium); default: the "
                   "embedded bunny")
      ->check(CLI::ExistingFile);
  gen_cmd->add_option("--levels", gen.levels, "Subdivision levels (bunny, subdivide)")
      ->check(CLI::Range(0, 15));
  gen_cmd->add_option("--triangles", gen.triangles, "Triangle count (sphere, turbine)")
      ->check(CLI::Range(std::uint64_t{8}, std::uint64_t{4'000'000'000}));
  gen_cmd->add_option("--nodes", gen.nodes, "Nodes per axis (lattice)")
      ->check(CLI::Range(2u, 200u));
  gen_cmd->add_option("--cells", gen.cells, "Cells per side (manuscript)")
      ->check(CLI::Range(1u, 20000u));
  gen_cmd->add_flag("--normals", gen.normals, "Per-vertex normals (sphere)");
  gen_cmd->add_flag("--double", gen.double_positions, "Write x,y,z as double");

  InfoOptions info;
  CLI::App* info_cmd = app.add_subcommand("info", "Counts, bounds, memory and a partition preview");
  info_cmd->add_option("file", info.input, "A PLY file")->required();
  info_cmd->add_option("--workers", info.workers, "Preview the BSP partition over N workers")
      ->check(CLI::Range(1u, 4096u));
  info_cmd->add_flag("--json", info.json, "Print one JSON object");

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    return code == 0 ? 0 : kExitUsage;
  }
  if (*gen_cmd) return run_gen(gen);
  return run_info(info);
}
