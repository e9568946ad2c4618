#include "scene/generators.h"

#include "scene/ply.h"

#include <cmath>
#include <limits>
#include <numbers>
#include <unordered_map>

#include <fmt/format.h>
#include <glm/geometric.hpp>

namespace shardcast::scene {
namespace embedded {
std::span<const std::byte> bunny_ply();  // generated from data/bunny.ply
}  // namespace embedded

namespace {

using glm::dvec3;
using glm::uvec3;

// The 12 triangles of a box whose 8 corners are numbered x + 2y + 4z (bit set = high side):
// faces +x, -x, +y, -y, +z, -z, each quad fanned into two, outward winding. This is the
// numbering and order of hard/cube.ply.
constexpr std::uint32_t kBoxTriangles[12][3] = {
    {1, 3, 7}, {1, 7, 5}, {0, 4, 6}, {0, 6, 2}, {2, 6, 7}, {2, 7, 3},
    {0, 1, 5}, {0, 5, 4}, {4, 5, 7}, {4, 7, 6}, {0, 2, 3}, {0, 3, 1}};

void append_box(Mesh& mesh, const dvec3& lo, const dvec3& hi) {
  const auto base = static_cast<std::uint32_t>(mesh.positions.size());
  for (std::uint32_t v = 0; v < 8; ++v) {
    mesh.positions.emplace_back((v & 1) ? hi.x : lo.x, (v & 2) ? hi.y : lo.y,
                                (v & 4) ? hi.z : lo.z);
  }
  for (const auto& t : kBoxTriangles) mesh.triangles.emplace_back(base + t[0], base + t[1], base + t[2]);
}

// Two triangles per cell of a (cells+1)^2 vertex lattice numbered x fastest, sharing the
// diagonal that runs along +x+z: the layout of hard/grid_flat.ply, and of the manuscript.
void append_grid_triangles(Mesh& mesh, std::uint32_t cells) {
  const std::uint32_t side = cells + 1;
  mesh.triangles.reserve(mesh.triangles.size() + 2 * std::size_t{cells} * cells);
  for (std::uint32_t j = 0; j < cells; ++j) {
    for (std::uint32_t i = 0; i < cells; ++i) {
      const std::uint32_t v0 = i + j * side;
      mesh.triangles.emplace_back(v0, v0 + side, v0 + side + 1);
      mesh.triangles.emplace_back(v0, v0 + side + 1, v0 + 1);
    }
  }
}

// A grid of (cells+1)^2 vertices in the plane y = 0, x fastest, cells of cell_size.
Mesh make_plane_grid(std::uint32_t cells, double cell_size) {
  Mesh mesh;
  const std::uint32_t side = cells + 1;
  const double half = 0.5 * cells * cell_size;
  mesh.positions.reserve(std::size_t{side} * side);
  for (std::uint32_t j = 0; j < side; ++j)
    for (std::uint32_t i = 0; i < side; ++i)
      mesh.positions.emplace_back(-half + cell_size * i, 0.0, -half + cell_size * j);
  append_grid_triangles(mesh, cells);
  return mesh;
}

// 32-bit integer hash (Wang/Jenkins mix): deterministic pseudo-randomness without state.
std::uint32_t hash32(std::uint32_t x) {
  x = (x ^ 61u) ^ (x >> 16);
  x *= 9u;
  x ^= x >> 4;
  x *= 0x27d4eb2du;
  x ^= x >> 15;
  return x;
}

}  // namespace

Mesh make_uv_sphere(std::uint32_t slices, std::uint32_t stacks, double radius, bool normals) {
  Mesh mesh;
  const std::size_t vertex_count = 2 + std::size_t{stacks - 1} * slices;
  mesh.positions.reserve(vertex_count);
  mesh.positions.emplace_back(0.0, radius, 0.0);
  for (std::uint32_t i = 1; i < stacks; ++i) {
    const double phi = std::numbers::pi * i / stacks;
    for (std::uint32_t j = 0; j < slices; ++j) {
      const double theta = 2.0 * std::numbers::pi * j / slices;
      mesh.positions.emplace_back(radius * std::sin(phi) * std::cos(theta),
                                  radius * std::cos(phi),
                                  radius * std::sin(phi) * std::sin(theta));
    }
  }
  mesh.positions.emplace_back(0.0, -radius, 0.0);
  const auto south = static_cast<std::uint32_t>(vertex_count - 1);
  auto ring = [slices](std::uint32_t i, std::uint32_t j) { return 1 + (i - 1) * slices + j % slices; };

  mesh.triangles.reserve(2 * std::size_t{slices} * (stacks - 1));
  for (std::uint32_t j = 0; j < slices; ++j) mesh.triangles.emplace_back(0, ring(1, j + 1), ring(1, j));
  for (std::uint32_t i = 1; i + 1 < stacks; ++i) {
    for (std::uint32_t j = 0; j < slices; ++j) {
      mesh.triangles.emplace_back(ring(i, j), ring(i, j + 1), ring(i + 1, j + 1));
      mesh.triangles.emplace_back(ring(i, j), ring(i + 1, j + 1), ring(i + 1, j));
    }
  }
  for (std::uint32_t j = 0; j < slices; ++j)
    mesh.triangles.emplace_back(south, ring(stacks - 1, j), ring(stacks - 1, j + 1));

  if (normals) {
    mesh.normals.reserve(vertex_count);
    for (const dvec3& p : mesh.positions) mesh.normals.emplace_back(glm::normalize(p));
  }
  return mesh;
}

Mesh make_sphere(std::uint64_t triangles, bool normals) {
  // 2 * slices * (stacks - 1) with slices = 2 (stacks - 1) is slices^2.
  const auto slices = std::max<std::uint32_t>(
      4, 2 * static_cast<std::uint32_t>(std::lround(std::sqrt(static_cast<double>(triangles)) / 2)));
  return make_uv_sphere(slices, slices / 2 + 1, 1.0, normals);
}

Mesh make_turbine(std::uint64_t triangles) {
  constexpr int kBlades = 24;
  constexpr double kHubRadius = 0.3, kHubHeight = 0.5, kTipRadius = 1.0;
  // Each blade's skins are span x chord quads on two sides; the hub takes a blade's share.
  const auto per_part = static_cast<double>(triangles) / (kBlades + 1);
  const auto chord = std::max<std::uint32_t>(2, static_cast<std::uint32_t>(std::sqrt(per_part / 12.0)));
  const auto span = std::max<std::uint32_t>(2, 3 * chord);
  Mesh mesh;
  auto add_quad = [&](std::uint32_t a, std::uint32_t b, std::uint32_t c, std::uint32_t d) {
    mesh.triangles.emplace_back(a, b, c);
    mesh.triangles.emplace_back(a, c, d);
  };
  // The hub: a closed cylinder, side rings of `hub_slices` vertices and a centre on each end.
  const auto hub_slices = std::max<std::uint32_t>(8, static_cast<std::uint32_t>(std::sqrt(per_part)));
  const std::uint32_t hub_rings = std::max<std::uint32_t>(2, hub_slices / 4);
  for (std::uint32_t i = 0; i < hub_rings; ++i) {
    const double y = kHubHeight * (static_cast<double>(i) / (hub_rings - 1) - 0.5);
    for (std::uint32_t j = 0; j < hub_slices; ++j) {
      const double a = 2.0 * std::numbers::pi * j / hub_slices;
      mesh.positions.emplace_back(kHubRadius * std::cos(a), kHubRadius * std::sin(a), y);
    }
  }
  for (std::uint32_t i = 0; i + 1 < hub_rings; ++i) {
    for (std::uint32_t j = 0; j < hub_slices; ++j) {
      const std::uint32_t k = (j + 1) % hub_slices;
      add_quad(i * hub_slices + j, (i + 1) * hub_slices + j, (i + 1) * hub_slices + k,
               i * hub_slices + k);
    }
  }
  const auto bottom = static_cast<std::uint32_t>(mesh.positions.size());
  mesh.positions.emplace_back(0.0, 0.0, -0.5 * kHubHeight);
  mesh.positions.emplace_back(0.0, 0.0, 0.5 * kHubHeight);
  const std::uint32_t top_ring = (hub_rings - 1) * hub_slices;
  for (std::uint32_t j = 0; j < hub_slices; ++j) {
    const std::uint32_t k = (j + 1) % hub_slices;
    mesh.triangles.emplace_back(bottom, j, k);
    mesh.triangles.emplace_back(bottom + 1, top_ring + k, top_ring + j);
  }
  // A blade: at radius r (span s in [0, 1]) an airfoil-like section of chord c(s), twisted by
  // up to 60 degrees from root to tip; side 0 the upper skin, side 1 the lower.
  for (int blade = 0; blade < kBlades; ++blade) {
    const double base_angle = 2.0 * std::numbers::pi * blade / kBlades;
    const auto first = static_cast<std::uint32_t>(mesh.positions.size());
    for (int side = 0; side < 2; ++side) {
      for (std::uint32_t i = 0; i <= span; ++i) {
        const double s = static_cast<double>(i) / span;
        const double r = kHubRadius * 0.98 + s * (kTipRadius - kHubRadius * 0.98);
        const double twist = 0.35 + 1.05 * s;
        const double c = 0.32 * (1.0 - 0.45 * s);
        for (std::uint32_t j = 0; j <= chord; ++j) {
          const double u = static_cast<double>(j) / chord;  // leading to trailing edge
          // Exactly 0 at both edges (sin(pi) is not), so the two skins meet in one position.
          const double thickness =
              j == 0 || j == chord ? 0.0 : 0.012 * (1.0 - 0.6 * s) * std::sin(std::numbers::pi * u);
          const double camber = 0.03 * c * std::sin(std::numbers::pi * u) / 0.32;
          const double x = c * (u - 0.5);
          const double y = camber + (side == 0 ? thickness : -thickness);
          // The section's plane turned by the twist about the blade's radial axis.
          const double along = x * std::cos(twist) - y * std::sin(twist);
          const double height = x * std::sin(twist) + y * std::cos(twist);
          mesh.positions.emplace_back(r * std::cos(base_angle) - along * std::sin(base_angle),
                                      r * std::sin(base_angle) + along * std::cos(base_angle),
                                      height * 0.8);
        }
      }
    }
    const std::uint32_t row = chord + 1, sheet = (span + 1) * row;
    auto at = [&](int side, std::uint32_t i, std::uint32_t j) {
      return first + static_cast<std::uint32_t>(side) * sheet + i * row + j;
    };
    for (std::uint32_t i = 0; i < span; ++i) {
      for (std::uint32_t j = 0; j < chord; ++j) {
        add_quad(at(0, i, j), at(0, i, j + 1), at(0, i + 1, j + 1), at(0, i + 1, j));
        add_quad(at(1, i, j), at(1, i + 1, j), at(1, i + 1, j + 1), at(1, i, j + 1));
      }
    }
    // Root and tip caps join the skins (their edge vertices coincide at u = 0 and 1, where the
    // thickness is 0, so the shell is closed up to those zero-area slivers).
    for (std::uint32_t j = 0; j < chord; ++j) {
      add_quad(at(0, 0, j), at(1, 0, j), at(1, 0, j + 1), at(0, 0, j + 1));
      add_quad(at(0, span, j), at(0, span, j + 1), at(1, span, j + 1), at(1, span, j));
    }
  }
  return mesh;
}

Mesh make_lattice(std::uint32_t nodes) {
  Mesh mesh;
  const double half_width[3] = {0.03, 0.025, 0.02};
  const std::size_t segments = 3 * std::size_t{nodes} * nodes * (nodes - 1);
  mesh.positions.reserve(8 * segments);
  mesh.triangles.reserve(12 * segments);
  for (int axis = 0; axis < 3; ++axis) {
    const double w = half_width[axis];
    // Loop order: the segment index along the beam fastest, then the two cross coordinates.
    for (std::uint32_t b = 0; b < nodes; ++b) {
      for (std::uint32_t a = 0; a < nodes; ++a) {
        for (std::uint32_t s = 0; s + 1 < nodes; ++s) {
          dvec3 lo, hi;
          const int u = (axis + 1) % 3, v = (axis + 2) % 3;
          lo[axis] = s;
          hi[axis] = s + 1.0;
          lo[u] = a - w;
          hi[u] = a + w;
          lo[v] = b - w;
          hi[v] = b + w;
          append_box(mesh, lo, hi);
        }
      }
    }
  }
  return mesh;
}

absl::StatusOr<Mesh> subdivide(const Mesh& input, int levels) {
  if (levels < 0) return absl::InvalidArgumentError("subdivision levels must be >= 0");
  const std::uint64_t result_triangles = static_cast<std::uint64_t>(input.triangle_count())
                                         << (2 * levels);
  if (levels > 15 || result_triangles >= std::uint64_t{kNoTriangle}) {
    return absl::InvalidArgumentError(fmt::format(
        "{} levels of subdivision of {} triangles exceed 2^32 - 1 triangles", levels,
        input.triangle_count()));
  }
  Mesh mesh = input;
  mesh.triangle_ids.clear();  // ids of a subdivided part are not defined; the whole mesh is
  for (int level = 0; level < levels; ++level) {
    Mesh next;
    const std::size_t n = mesh.triangle_count();
    next.positions = std::move(mesh.positions);
    next.normals = std::move(mesh.normals);
    next.colors = std::move(mesh.colors);
    next.positions.reserve(next.positions.size() + 3 * n / 2 + 16);
    next.triangles.reserve(4 * n);
    std::unordered_map<std::uint64_t, std::uint32_t> midpoint_of_edge;
    midpoint_of_edge.reserve(3 * n / 2 + 16);
    auto midpoint = [&](std::uint32_t a, std::uint32_t b) {
      const std::uint64_t key = (std::uint64_t{std::min(a, b)} << 32) | std::max(a, b);
      auto [it, inserted] =
          midpoint_of_edge.try_emplace(key, static_cast<std::uint32_t>(next.positions.size()));
      if (inserted) {
        next.positions.push_back(0.5 * (next.positions[a] + next.positions[b]));
        if (!next.normals.empty()) {
          const glm::vec3 sum = next.normals[a] + next.normals[b];
          const float length = glm::length(sum);
          next.normals.push_back(length > 0.0f ? sum / length : next.normals[a]);
        }
        if (!next.colors.empty()) {
          const glm::uvec3 sum = glm::uvec3(next.colors[a]) + glm::uvec3(next.colors[b]) + 1u;
          next.colors.push_back(glm::u8vec3(sum / 2u));
        }
      }
      return it->second;
    };
    for (std::size_t t = 0; t < n; ++t) {
      const uvec3 tri = mesh.triangles[t];
      const std::uint32_t ab = midpoint(tri.x, tri.y);
      const std::uint32_t bc = midpoint(tri.y, tri.z);
      const std::uint32_t ca = midpoint(tri.z, tri.x);
      next.triangles.emplace_back(tri.x, ab, ca);
      next.triangles.emplace_back(ab, tri.y, bc);
      next.triangles.emplace_back(ca, bc, tri.z);
      next.triangles.emplace_back(ab, bc, ca);
    }
    mesh = std::move(next);
  }
  return mesh;
}

namespace {

// Vertex (i, j) of the manuscript of `cells` x `cells`: a 2 x 2.8 page in the xz-plane, relief
// along +y: a gentle curl of the sheet plus glyphs engraved 0.004 deep, 40 lines of 56 glyphs,
// each glyph a 5 x 7 bitmap from a hash. A function of (i, j) alone, so that the page can be
// written row by row.
dvec3 manuscript_vertex(std::uint32_t i, std::uint32_t j, std::uint32_t cells) {
  constexpr double kWidth = 2.0, kHeight = 2.8, kDepth = 0.004;
  constexpr int kLines = 40, kGlyphsPerLine = 56;
  const double x = kWidth * (static_cast<double>(i) / cells - 0.5);
  const double z = kHeight * (static_cast<double>(j) / cells - 0.5);
  const double u = x / kWidth + 0.5, v = z / kHeight + 0.5;  // page coordinates in [0, 1]
  double y = 0.03 * std::sin(std::numbers::pi * u) + 0.01 * std::cos(3.0 * v);
  const double margin = 0.08;
  if (u > margin && u < 1 - margin && v > margin && v < 1 - margin) {
    const double lu = (u - margin) / (1 - 2 * margin) * kGlyphsPerLine;
    const double lv = (v - margin) / (1 - 2 * margin) * kLines;
    const auto column = static_cast<std::uint32_t>(lu), line = static_cast<std::uint32_t>(lv);
    // A glyph takes 5 x 7 of a 6 x 9 slot: spacing between glyphs and between lines.
    const auto gx = static_cast<int>((lu - column) * 6), gy = static_cast<int>((lv - line) * 9);
    if (gx < 5 && gy < 7) {
      const std::uint64_t bits = (std::uint64_t{hash32(line * 977u + column)} << 32) |
                                 hash32(column * 131u + line + 7u);
      if ((bits >> (gy * 5 + gx)) & 1u) y -= kDepth;
    }
  }
  return {x, y, z};
}

}  // namespace

Mesh make_manuscript(std::uint32_t cells) {
  Mesh mesh;
  const std::uint32_t side = cells + 1;
  mesh.positions.reserve(std::size_t{side} * side);
  for (std::uint32_t j = 0; j < side; ++j) {
    for (std::uint32_t i = 0; i < side; ++i) {
      mesh.positions.push_back(manuscript_vertex(i, j, cells));
    }
  }
  append_grid_triangles(mesh, cells);
  return mesh;
}

absl::StatusOr<PlyLayout> write_manuscript(std::uint32_t cells, const std::filesystem::path& path,
                                           const PlyWriteOptions& options) {
  const std::uint64_t side = std::uint64_t{cells} + 1;
  const PlyLayout layout{side * side, 2 * std::uint64_t{cells} * cells};
  absl::StatusOr<std::unique_ptr<PlyStreamWriter>> writer =
      PlyStreamWriter::create(path, layout, options);
  if (!writer.ok()) return writer.status();
  // A row at a time: the writer's buffer and one row are all that is held.
  std::vector<dvec3> row(side);
  for (std::uint32_t j = 0; j < side; ++j) {
    for (std::uint32_t i = 0; i < side; ++i) row[i] = manuscript_vertex(i, j, cells);
    if (absl::Status s = (*writer)->add_vertices(row); !s.ok()) return s;
  }
  // The faces of append_grid_triangles, in its order.
  const std::uint32_t stride = cells + 1;
  std::vector<glm::uvec3> faces(2 * std::size_t{cells});
  for (std::uint32_t j = 0; j < cells; ++j) {
    for (std::uint32_t i = 0; i < cells; ++i) {
      const std::uint32_t v0 = i + j * stride;
      faces[2 * i] = {v0, v0 + stride, v0 + stride + 1};
      faces[2 * i + 1] = {v0, v0 + stride + 1, v0 + 1};
    }
    if (absl::Status s = (*writer)->add_faces(faces); !s.ok()) return s;
  }
  if (absl::Status finished = (*writer)->finish(); !finished.ok()) return finished;
  return layout;
}

absl::StatusOr<Mesh> embedded_bunny() { return parse_ply(embedded::bunny_ply(), "bunny.ply"); }

Mesh make_cube() {
  Mesh mesh;
  append_box(mesh, dvec3(-1.0), dvec3(1.0));
  return mesh;
}

Mesh make_degenerate() {
  // The exact contents of hard/degenerate.ply; README.md there says what each id probes.
  Mesh mesh;
  const float third = 0.3f;  // stored as float in the file
  mesh.positions = {
      {-0.5, -0.5, 0.0}, {0.5, -0.5, 0.0}, {0.0, 0.5, 0.0},          // 0: small triangle in S0
      {-1.0, -1.0, 0.0}, {1.0, -1.0, 0.0}, {1.0, 1.0, 0.0}, {-1.0, 1.0, 0.0},  // S0
      {-0.5, -1.0, -0.5}, {1.5, -1.0, -0.5}, {1.5, 1.0, -0.5}, {-0.5, 1.0, -0.5},  // S1
      {-0.5, -1.0, -0.5}, {1.5, -1.0, -0.5}, {1.5, 1.0, -0.5}, {-0.5, 1.0, -0.5},  // S1 again
      {-1.5, 0.25, 0.25}, {0.0, 0.25, 0.25}, {1.5, 0.25, 0.25},       // collinear along x
      {-1.0, -1.0, 0.5}, {0.0, 0.0, 0.5}, {1.0, 1.0, 0.5},            // collinear diagonal
      {third, third, third}, {third, third, third}, {third, third, third},  // one point, thrice
      {0.2f, -0.7f, 0.1f}, {0.2f, -0.7f, 0.1f}, {0.9f, 0.9f, 0.1f},   // a segment
  };
  mesh.triangles = {{0, 1, 2},    {3, 4, 5},    {3, 5, 6},    {3, 4, 5},
                    {5, 6, 3},    {3, 5, 4},    {7, 8, 9},    {7, 9, 10},
                    {11, 13, 12}, {11, 14, 13}, {3, 3, 5},    {4, 4, 4},
                    {15, 16, 17}, {18, 19, 20}, {21, 22, 23}, {24, 25, 26}};
  return mesh;
}

Mesh make_flat_grid() { return make_plane_grid(256, 2.0); }

Mesh make_tilted_grid() {
  Mesh mesh = make_flat_grid();
  const double cz = std::cos(0.3), sz = std::sin(0.3), cx = std::cos(0.2), sx = std::sin(0.2);
  for (dvec3& p : mesh.positions) {
    const dvec3 about_z(cz * p.x - sz * p.y, sz * p.x + cz * p.y, p.z);
    p = dvec3(about_z.x, cx * about_z.y - sx * about_z.z, sx * about_z.y + cx * about_z.z);
  }
  round_positions_to_float(mesh);
  return mesh;
}

Mesh offset_mesh(const Mesh& mesh, const dvec3& offset) {
  Mesh moved = mesh;
  for (dvec3& p : moved.positions) p += offset;
  return moved;
}

Mesh make_stadium(const Mesh& bunny) {
  Mesh mesh = bunny;
  mesh.normals.clear();
  mesh.colors.clear();
  for (dvec3& p : mesh.positions) p *= 1e-3;
  append_box(mesh, dvec3(-1e3), dvec3(1e3));
  return mesh;
}

Mesh make_duplicates(const Mesh& bunny) {
  Mesh mesh = bunny;
  mesh.normals.clear();
  mesh.colors.clear();
  const std::size_t n = bunny.triangle_count();
  // A duplicate of every face: identical, rotated or reversed (t % 3); each ties with its
  // original, which must win (lower id).
  for (std::size_t t = 0; t < n; ++t) {
    const uvec3 f = bunny.triangles[t];
    switch (t % 3) {
      case 0: mesh.triangles.push_back(f); break;
      case 1: mesh.triangles.emplace_back(f.y, f.z, f.x); break;
      default: mesh.triangles.emplace_back(f.x, f.z, f.y); break;
    }
  }
  // Zero-area faces from every 7th face (a, b, c): a repeated index, a copy of a as a
  // distinct vertex, and one vertex three times. None may ever be hit.
  for (std::size_t t = 0; t < n; t += 7) {
    const uvec3 f = bunny.triangles[t];
    const auto copy_of_a = static_cast<std::uint32_t>(mesh.positions.size());
    mesh.positions.push_back(bunny.positions[f.x]);
    mesh.triangles.emplace_back(f.x, f.x, f.y);
    mesh.triangles.emplace_back(f.x, f.y, copy_of_a);
    mesh.triangles.emplace_back(f.y, f.y, f.y);
  }
  return mesh;
}

void round_positions_to_float(Mesh& mesh) {
  for (dvec3& p : mesh.positions) p = dvec3(glm::vec3(p));
}

}  // namespace shardcast::scene
