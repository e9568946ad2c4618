#pragma once
// Private to the PLY reader (scene/ply_reader.cpp): the body reader of ascii files, token by
// token with their line numbers for messages (the interface is in scene/ply_body.h).

#include <charconv>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>

#include <fmt/format.h>

#include "scene/ply_body.h"

namespace shardcast::scene::ply_detail {

class AsciiBody {
 public:
  struct Cursor {
    std::size_t offset = 0;
    std::uint64_t line = 0;
  };

  AsciiBody(std::span<const std::byte> bytes, std::string_view name, const Header& header)
      : begin_(reinterpret_cast<const char*>(bytes.data())),
        end_(begin_ + bytes.size()),
        name_(name),
        header_(header),
        p_(begin_ + header.body_offset),
        line_(header.body_line) {}

  Cursor cursor() const { return {static_cast<std::size_t>(p_ - begin_), line_}; }
  void seek(Cursor at) {
    p_ = begin_ + at.offset;
    line_ = at.line;
  }
  // Ascii records have no fixed stride.
  static constexpr std::size_t vertex_stride() { return 0; }

  absl::Status skip_element(const Element& element) {
    if (element.properties.empty()) return absl::OkStatus();  // no tokens, whatever the count
    for (std::uint64_t i = 0; i < element.count; ++i) {
      for (const Property& p : element.properties) {
        if (absl::Status status = skip_property(element, i, p); !status.ok()) return status;
      }
    }
    return absl::OkStatus();
  }

  template <class OnVertex>
  absl::Status read_vertices(OnVertex&& on_vertex) {
    const Element& vertices = header_.vertices();
    for (std::uint64_t i = 0; i < vertices.count; ++i) {
      skip_space();
      const std::size_t record = static_cast<std::size_t>(p_ - begin_);
      const std::uint64_t line = line_;
      VertexValues v;
      if (absl::Status status = decode_vertex(i, v); !status.ok()) return status;
      if (const int axis = non_finite_axis(v.position); axis >= 0) {
        return non_finite_error(name_, fmt::format("line {}", line), i, v.position, axis);
      }
      on_vertex(i, record, v);
    }
    return absl::OkStatus();
  }

  glm::dvec3 position_at(std::size_t record) const { return vertex_at(record).position; }

  VertexValues vertex_at(std::size_t record) const {
    AsciiBody reader = *this;
    reader.p_ = begin_ + record;
    VertexValues v;
    // The record was validated by read_vertices over the same bytes, so this cannot fail.
    static_cast<void>(reader.decode_vertex(0, v));
    return v;
  }

  template <class Sink>
  absl::Status read_faces(Sink& sink) {
    const Element& faces = header_.faces();
    const std::uint64_t first_face_triangles = count_triangles(cursor(), 1);
    bool counted = first_face_triangles > 1;
    sink.expect_triangles(counted ? count_triangles(cursor(), faces.count) : faces.count);
    const std::uint64_t vertex_count = header_.vertices().count;
    TriangleId next_id = 0;
    for (std::uint64_t f = 0; f < faces.count; ++f) {
      const Cursor record = cursor();
      for (const Property& p : faces.properties) {
        if (p.role != Role::kFaceIndices) {
          if (absl::Status status = skip_property(faces, f, p); !status.ok()) return status;
          continue;
        }
        std::int64_t n = 0;
        if (absl::Status status = parse_integer(faces, f, p, *p.count_type, n); !status.ok()) {
          return status;
        }
        if (n < 3) return too_few_vertices_error(name_, where(), f, n);
        if (n > 3 && !counted) {
          counted = true;
          sink.expect_triangles(next_id + count_triangles(record, faces.count - f));
        }
        if (next_id + static_cast<std::uint64_t>(n - 2) > kMaxTriangles) {
          return too_many_triangles_error(name_, where(), f);
        }
        Fan<Sink> fan{sink, next_id};
        for (std::int64_t k = 0; k < n; ++k) {
          std::int64_t index = 0;
          if (absl::Status status = parse_integer(faces, f, p, p.type, index); !status.ok()) {
            return status;
          }
          if (index < 0 || static_cast<std::uint64_t>(index) >= vertex_count) {
            return index_error(name_, where(), f, index, vertex_count);
          }
          if (!fan.add(k, static_cast<std::uint32_t>(index))) return absl::OkStatus();
        }
      }
    }
    return absl::OkStatus();
  }

 private:
  static bool is_space(char c) { return c == ' ' || c == '\n' || c == '\t' || c == '\r'; }

  std::string where() const { return fmt::format("line {}", line_); }

  void skip_space() {
    while (p_ != end_ && is_space(*p_)) {
      if (*p_ == '\n') ++line_;
      ++p_;
    }
  }

  // Positions p_ on the next token; an error naming the record when the file ends first.
  absl::Status next_token(const Element& element, std::uint64_t index) {
    skip_space();
    if (p_ != end_) return absl::OkStatus();
    return ply_error(PlyErrorKind::kTruncated,
                     fmt::format("{}: line {}: the file ends inside {} {} of {}", name_, line_,
                                 element.name, index, element.count));
  }

  absl::Status bad_value(const Element& element, std::uint64_t index, const Property& p,
                         Scalar type) const {
    const char* token_end = p_;
    while (token_end != end_ && !is_space(*token_end) && token_end - p_ < 40) ++token_end;
    static constexpr std::array<std::string_view, 8> kTypeNames{
        "char", "uchar", "short", "ushort", "int", "uint", "float", "double"};
    return ply_error(PlyErrorKind::kBadValue,
                     fmt::format("{}: line {}: '{}' is not a {} ({} of {} {})", name_, line_,
                                 std::string_view(p_, static_cast<std::size_t>(token_end - p_)),
                                 kTypeNames[static_cast<int>(type)], p.name, element.name,
                                 index));
  }

  // The token ends at whitespace or the end of the file.
  bool at_token_end(const char* q) const { return q == end_ || is_space(*q); }

  const char* number_start() const {
    // from_chars takes no '+'; a writer may put one.
    return (*p_ == '+' && end_ - p_ > 1 && *(p_ + 1) != '-') ? p_ + 1 : p_;
  }

  absl::Status parse_integer(const Element& element, std::uint64_t index, const Property& p,
                             Scalar type, std::int64_t& value) {
    if (absl::Status status = next_token(element, index); !status.ok()) return status;
    const auto [q, ec] = std::from_chars(number_start(), end_, value);
    const auto [lo, hi] = integer_range(type);
    if (ec != std::errc() || !at_token_end(q) || value < lo || value > hi) {
      return bad_value(element, index, p, type);
    }
    p_ = q;
    return absl::OkStatus();
  }

  absl::Status parse_value(const Element& element, std::uint64_t index, const Property& p,
                           Scalar type, double& value) {
    if (is_integer(type)) {
      std::int64_t integer = 0;
      if (absl::Status status = parse_integer(element, index, p, type, integer); !status.ok()) {
        return status;
      }
      value = static_cast<double>(integer);
      return absl::OkStatus();
    }
    if (absl::Status status = next_token(element, index); !status.ok()) return status;
    // A float is read as a float, so "0.1" means what a binary float file holding 0.1 means.
    std::from_chars_result result{};
    if (type == Scalar::kFloat32) {
      float f = 0.0f;
      result = std::from_chars(number_start(), end_, f);
      value = f;
    } else {
      result = std::from_chars(number_start(), end_, value);
    }
    if (result.ec != std::errc() || !at_token_end(result.ptr)) {
      return bad_value(element, index, p, type);
    }
    p_ = result.ptr;
    return absl::OkStatus();
  }

  absl::Status skip_property(const Element& element, std::uint64_t index, const Property& p) {
    double ignored = 0.0;
    if (!p.is_list()) return parse_value(element, index, p, p.type, ignored);
    std::int64_t n = 0;
    if (absl::Status status = parse_integer(element, index, p, *p.count_type, n); !status.ok()) {
      return status;
    }
    if (n < 0) return bad_value(element, index, p, *p.count_type);
    for (std::int64_t k = 0; k < n; ++k) {
      if (absl::Status status = parse_value(element, index, p, p.type, ignored); !status.ok()) {
        return status;
      }
    }
    return absl::OkStatus();
  }

  absl::Status decode_vertex(std::uint64_t i, VertexValues& v) {
    const Element& vertices = header_.vertices();
    for (const Property& p : vertices.properties) {
      if (p.is_list() || p.role == Role::kSkip) {
        if (absl::Status status = skip_property(vertices, i, p); !status.ok()) return status;
        continue;
      }
      double value = 0.0;
      if (absl::Status status = parse_value(vertices, i, p, p.type, value); !status.ok()) {
        return status;
      }
      store(p.role, value, p.type, v);
    }
    return absl::OkStatus();
  }

  // Triangles that `faces` faces fan into, counted from `from`; the cursor stays where it is.
  // Stops quietly where the text is malformed, which the reading pass then reports.
  std::uint64_t count_triangles(Cursor from, std::uint64_t faces) {
    const Cursor resume = cursor();
    seek(from);
    const Element& face_element = header_.faces();
    std::uint64_t triangles = 0;
    const auto count_face = [&](std::uint64_t f) {
      for (const Property& p : face_element.properties) {
        std::int64_t tokens = 1;
        if (p.is_list() && !parse_integer(face_element, f, p, *p.count_type, tokens).ok()) {
          return false;
        }
        for (std::int64_t k = 0; k < tokens; ++k) {
          skip_space();
          if (p_ == end_) return false;
          while (p_ != end_ && !is_space(*p_)) ++p_;
        }
        // Counted only once the list's tokens are there: a hostile count must not size a reserve.
        if (p.role == Role::kFaceIndices && tokens >= 3) {
          triangles += static_cast<std::uint64_t>(tokens - 2);
        }
      }
      return true;
    };
    for (std::uint64_t f = 0; f < faces;) {
      if (!count_face(f++)) break;
    }
    seek(resume);
    return triangles;
  }

  const char* begin_;
  const char* end_;
  std::string_view name_;
  const Header& header_;
  const char* p_;
  std::uint64_t line_;
};

}  // namespace shardcast::scene::ply_detail
