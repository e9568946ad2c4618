#pragma once
// Private to the PLY reader (scene/ply_reader.cpp): what both body readers share. A body
// reader, one per encoding (scene/ply_binary_body.h, scene/ply_ascii_body.h), has this
// interface:
//   cursor()/seek(): where the next element starts
//   skip_element(e): validate and pass over element e
//   read_vertices(on_vertex): on_vertex(index, record offset, VertexValues) for each vertex
//   vertex_at(record offset): a vertex that read_vertices validated, decoded again
//   read_faces(sink): sink.expect_triangles(total) and sink.triangle(id, a, b, c) -> bool

#include <cmath>
#include <cstdint>
#include <string_view>

#include <fmt/format.h>
#include <glm/vec3.hpp>

#include "absl/status/status.h"
#include "scene/ply_format.h"
#include "scene/ply_header.h"

namespace shardcast::scene::ply_detail {

struct VertexValues {
  glm::dvec3 position{0.0};
  glm::vec3 normal{0.0f};
  glm::u8vec3 color{0};
};

// Integer colors are clamped to 0..255 (uchar, the usual type, is exact); float colors are
// taken as 0..1 and scaled to 0..255, rounded.
inline std::uint8_t to_color(double value, Scalar type) {
  const double scaled = is_integer(type) ? value : std::round(value * 255.0);
  if (!(scaled > 0.0)) return 0;  // also NaN
  return scaled >= 255.0 ? std::uint8_t{255} : static_cast<std::uint8_t>(scaled);
}

inline void store(Role role, double value, Scalar type, VertexValues& v) {
  switch (role) {
    case Role::kX: v.position.x = value; break;
    case Role::kY: v.position.y = value; break;
    case Role::kZ: v.position.z = value; break;
    case Role::kNx: v.normal.x = static_cast<float>(value); break;
    case Role::kNy: v.normal.y = static_cast<float>(value); break;
    case Role::kNz: v.normal.z = static_cast<float>(value); break;
    case Role::kRed: v.color.r = to_color(value, type); break;
    case Role::kGreen: v.color.g = to_color(value, type); break;
    case Role::kBlue: v.color.b = to_color(value, type); break;
    default: break;
  }
}

// The first non-finite axis of p, or -1.
inline int non_finite_axis(const glm::dvec3& p) {
  for (int k = 0; k < 3; ++k) {
    if (!std::isfinite(p[k])) return k;
  }
  return -1;
}

inline absl::Status non_finite_error(std::string_view name, std::string_view where,
                                     std::uint64_t vertex, const glm::dvec3& p, int axis) {
  return ply_error(PlyErrorKind::kNonFiniteCoordinate,
                   fmt::format("{}: {}: vertex {} has a non-finite coordinate ({} = {})", name,
                               where, vertex, "xyz"[axis], p[axis]));
}

inline absl::Status too_few_vertices_error(std::string_view name, std::string_view where,
                                           std::uint64_t face, std::int64_t n) {
  return ply_error(PlyErrorKind::kFaceTooFewVertices,
                   fmt::format("{}: {}: face {} has {} vertices; a face needs at least 3", name,
                               where, face, n));
}

inline absl::Status too_many_triangles_error(std::string_view name, std::string_view where,
                                             std::uint64_t face) {
  return ply_error(PlyErrorKind::kTooManyTriangles,
                   fmt::format("{}: {}: face {} takes the triangle count past 2^32 - 1", name,
                               where, face));
}

// The error for an index that failed the fast check (index < vertex count).
inline absl::Status index_error(std::string_view name, std::string_view where,
                                std::uint64_t face, std::int64_t index,
                                std::uint64_t vertex_count) {
  if (index < 0) {
    return ply_error(PlyErrorKind::kNegativeIndex,
                     fmt::format("{}: {}: face {} has a negative vertex index ({})", name, where,
                                 face, index));
  }
  return ply_error(PlyErrorKind::kIndexOutOfRange,
                   fmt::format("{}: {}: face {} references vertex {}, but the file has {} "
                               "vertices",
                               name, where, face, index, vertex_count));
}

// Emits the fan of one face as its indices arrive: (v0, v1, v2), (v0, v2, v3), ...
template <class Sink>
struct Fan {
  Sink& sink;
  TriangleId& next_id;
  std::uint32_t first = 0;
  std::uint32_t previous = 0;
  // False when the sink asks to stop.
  bool add(std::int64_t k, std::uint32_t index) {
    if (k == 0) {
      first = index;
    } else if (k >= 2 && !sink.triangle(next_id++, first, previous, index)) {
      return false;
    }
    previous = index;
    return true;
  }
};

}  // namespace shardcast::scene::ply_detail
