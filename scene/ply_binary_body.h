#pragma once
// Private to the PLY reader (scene/ply_reader.cpp): the body reader of binary_little_endian
// and binary_big_endian files, parsed straight from the mapped bytes (the interface is in
// scene/ply_body.h).

#include <bit>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>

#include <fmt/format.h>

#include "scene/ply_body.h"

namespace shardcast::scene::ply_detail {

class BinaryBody {
 public:
  using Cursor = std::size_t;

  BinaryBody(std::span<const std::byte> bytes, std::string_view name, const Header& header)
      : data_(bytes.data()),
        size_(bytes.size()),
        name_(name),
        header_(header),
        swap_((header.format == PlyFormat::kBinaryBigEndian) !=
              (std::endian::native == std::endian::big)),
        offset_(header.body_offset) {
    const Element& vertices = header.vertices();
    if (!vertices.has_lists()) {
      vertex_stride_ = vertices.fixed_size();
      std::size_t at = 0;
      for (const Property& p : vertices.properties) {
        field_offset_[static_cast<int>(p.role)] = at;
        field_type_[static_cast<int>(p.role)] = p.type;
        at += size_of(p.type);
      }
      const Scalar x_type = field_type_[static_cast<int>(Role::kX)];
      if (field_type_[static_cast<int>(Role::kY)] == x_type &&
          field_type_[static_cast<int>(Role::kZ)] == x_type) {
        if (x_type == Scalar::kFloat32) {
          position_load_ = swap_ ? PositionLoad::kFloatSwapped : PositionLoad::kFloat;
        } else if (x_type == Scalar::kFloat64) {
          position_load_ = swap_ ? PositionLoad::kDoubleSwapped : PositionLoad::kDouble;
        }
      }
    }
  }

  Cursor cursor() const { return offset_; }
  void seek(Cursor at) { offset_ = at; }
  // Records of the vertex element sit at a fixed stride (no list properties): 0 if not.
  std::size_t vertex_stride() const { return vertex_stride_; }

  absl::Status skip_element(const Element& element) {
    if (!element.has_lists()) {
      const std::size_t stride = element.fixed_size();
      if (!product_fits(element.count, stride, size_ - offset_)) {
        return truncated(element, (size_ - offset_) / stride);
      }
      offset_ += element.count * stride;
      return absl::OkStatus();
    }
    for (std::uint64_t i = 0; i < element.count; ++i) {
      const Cursor record = offset_;
      for (const Property& p : element.properties) {
        if (!skip_property(p, offset_)) return truncated(element, i, record);
      }
    }
    return absl::OkStatus();
  }

  template <class OnVertex>
  absl::Status read_vertices(OnVertex&& on_vertex) {
    const Element& vertices = header_.vertices();
    if (vertex_stride_ == 0) return read_variable_vertices(on_vertex);
    if (!product_fits(vertices.count, vertex_stride_, size_ - offset_)) {
      return truncated(vertices, (size_ - offset_) / vertex_stride_);
    }
    absl::Status status;
    switch (position_load_) {
      case PositionLoad::kFloat: status = read_fixed_vertices<float, false>(on_vertex); break;
      case PositionLoad::kFloatSwapped: status = read_fixed_vertices<float, true>(on_vertex); break;
      case PositionLoad::kDouble: status = read_fixed_vertices<double, false>(on_vertex); break;
      case PositionLoad::kDoubleSwapped:
        status = read_fixed_vertices<double, true>(on_vertex);
        break;
      case PositionLoad::kGeneric: status = read_fixed_vertices<void, false>(on_vertex); break;
    }
    if (status.ok()) offset_ += vertices.count * vertex_stride_;
    return status;
  }

  // The position alone of a validated vertex: what read-by-box needs per triangle corner.
  glm::dvec3 position_at(Cursor record) const {
    VertexValues v;
    switch (position_load_) {
      case PositionLoad::kFloat: load_fixed_position<float, false>(data_ + record, v); break;
      case PositionLoad::kFloatSwapped: load_fixed_position<float, true>(data_ + record, v); break;
      case PositionLoad::kDouble: load_fixed_position<double, false>(data_ + record, v); break;
      case PositionLoad::kDoubleSwapped:
        load_fixed_position<double, true>(data_ + record, v);
        break;
      case PositionLoad::kGeneric: return vertex_at(record).position;
    }
    return v.position;
  }

  VertexValues vertex_at(Cursor record) const {
    VertexValues v;
    if (vertex_stride_ != 0) {
      load_fixed_position<void, false>(data_ + record, v);
      load_fixed_attributes(data_ + record, v);
    } else {
      std::size_t at = record;
      decode_variable(at, v);
    }
    return v;
  }

  template <class Sink>
  absl::Status read_faces(Sink& sink) {
    const Element& faces = header_.faces();
    const Cursor start = offset_;
    // Reserve for exactly the triangles there will be: the face count unless the first face
    // is a polygon (then every face is counted now); a later first polygon counts the rest.
    const std::uint64_t first_face_triangles = count_triangles(start, 0, 1);
    counted_ = first_face_triangles > 1;
    sink.expect_triangles(counted_ ? count_triangles(start, 0, faces.count) : faces.count);

    // In runs, each announced to the sink with where it starts (a PlyFaceIndex is made of them):
    // 2^14 faces or more, at most 2^13 runs, so that an index stays small beside the file.
    const std::uint64_t run = std::max<std::uint64_t>(std::uint64_t{1} << 14,
                                                      (faces.count + 8191) / 8192);
    for (std::uint64_t f = 0; f < faces.count && !sink.stopped; f += run) {
      sink.begin_run(f, offset_, next_id_);
      const std::uint64_t end = std::min(faces.count, f + run);
      if (absl::Status status = read_face_span(f, end, sink); !status.ok()) return status;
    }
    return absl::OkStatus();
  }

  // Faces [run.first_face, end_face) alone, from the run's start: a read by index. The triangle
  // count is not reserved for (it would take a pass over the rest).
  template <class Sink>
  absl::Status read_face_run(const PlyFaceRun& run, std::uint64_t end_face, Sink& sink) {
    offset_ = run.offset;
    next_id_ = static_cast<TriangleId>(run.first_triangle);
    counted_ = true;
    return read_face_span(run.first_face, end_face, sink);
  }

 private:
  // Faces [first, end) from offset_, by the fast path where the layout has one.
  template <class Sink>
  absl::Status read_face_span(std::uint64_t first, std::uint64_t end, Sink& sink) {
    const Element& faces = header_.faces();
    const Property& list = faces.properties.front();
    if (faces.properties.size() == 1 && list.count_type == Scalar::kUint8) {
      if (list.type == Scalar::kInt32) {
        return swap_ ? read_faces_fast<std::int32_t, true>(first, end, sink)
                     : read_faces_fast<std::int32_t, false>(first, end, sink);
      }
      if (list.type == Scalar::kUint32) {
        return swap_ ? read_faces_fast<std::uint32_t, true>(first, end, sink)
                     : read_faces_fast<std::uint32_t, false>(first, end, sink);
      }
    }
    for (std::uint64_t f = first; f < end; ++f) {
      bool stop = false;
      if (absl::Status status = read_face(f, sink, stop); !status.ok()) return status;
      if (stop) return absl::OkStatus();
    }
    return absl::OkStatus();
  }

  std::string where(std::size_t byte) const { return fmt::format("byte {}", byte); }

  absl::Status truncated(const Element& element, std::uint64_t index) const {
    return truncated(element, index, offset_ + index * element.fixed_size());
  }
  absl::Status truncated(const Element& element, std::uint64_t index, Cursor record) const {
    return ply_error(PlyErrorKind::kTruncated,
                     fmt::format("{}: byte {}: the file ends inside {} {} of {} (which starts at "
                                 "byte {})",
                                 name_, size_, element.name, index, element.count, record));
  }

  // Advances `at` past one property; false when the file ends first.
  bool skip_property(const Property& p, std::size_t& at) const {
    if (!p.is_list()) {
      if (size_ - at < size_of(p.type)) return false;
      at += size_of(p.type);
      return true;
    }
    const std::size_t count_size = size_of(*p.count_type);
    if (size_ - at < count_size) return false;
    const std::int64_t n = load_as_integer(*p.count_type, data_ + at, swap_);
    at += count_size;
    // A negative count cannot be skipped; treating it as running out reports the record.
    if (n < 0 || !product_fits(static_cast<std::uint64_t>(n), size_of(p.type), size_ - at)) {
      return false;
    }
    at += static_cast<std::size_t>(n) * size_of(p.type);
    return true;
  }

  // PositionT void: the types of x,y,z read one by one (mixed or integer coordinates).
  template <typename PositionT, bool kSwap>
  void load_fixed_position(const std::byte* record, VertexValues& v) const {
    for (int k = 0; k < 3; ++k) {
      const int role = static_cast<int>(Role::kX) + k;
      const std::byte* p = record + field_offset_[role];
      if constexpr (std::is_void_v<PositionT>) {
        v.position[k] = load_as_double(field_type_[role], p, swap_);
      } else {
        v.position[k] = load<PositionT, kSwap>(p);
      }
    }
  }

  // Float normals and uchar colors, the usual types, load directly.
  template <bool kSwap>
  void load_fixed_attributes(const std::byte* record, VertexValues& v) const {
    for (int k = 0; k < 3; ++k) {
      if (header_.has_normals) {
        const int r = static_cast<int>(Role::kNx) + k;
        const std::byte* p = record + field_offset_[r];
        v.normal[k] = field_type_[r] == Scalar::kFloat32
                          ? load<float, kSwap>(p)
                          : static_cast<float>(load_as_double<kSwap>(field_type_[r], p));
      }
      if (header_.has_colors) {
        const int r = static_cast<int>(Role::kRed) + k;
        const std::byte* p = record + field_offset_[r];
        v.color[k] = field_type_[r] == Scalar::kUint8
                         ? std::to_integer<std::uint8_t>(*p)
                         : to_color(load_as_double<kSwap>(field_type_[r], p), field_type_[r]);
      }
    }
  }
  void load_fixed_attributes(const std::byte* record, VertexValues& v) const {
    if (swap_) {
      load_fixed_attributes<true>(record, v);
    } else {
      load_fixed_attributes<false>(record, v);
    }
  }

  template <typename PositionT, bool kSwap, class OnVertex>
  absl::Status read_fixed_vertices(OnVertex& on_vertex) const {
    const std::uint64_t count = header_.vertices().count;
    Cursor record = offset_;
    for (std::uint64_t i = 0; i < count; ++i, record += vertex_stride_) {
      VertexValues v;
      load_fixed_position<PositionT, kSwap>(data_ + record, v);
      if (const int axis = non_finite_axis(v.position); axis >= 0) {
        return non_finite_error(
            name_, where(record + field_offset_[static_cast<int>(Role::kX) + axis]), i,
            v.position, axis);
      }
      if constexpr (std::is_void_v<PositionT>) {
        load_fixed_attributes(data_ + record, v);
      } else {
        load_fixed_attributes<kSwap>(data_ + record, v);
      }
      on_vertex(i, record, v);
    }
    return absl::OkStatus();
  }

  // Decodes the record at `at` and advances past it; false when the file ends first.
  bool decode_variable(std::size_t& at, VertexValues& v) const {
    for (const Property& p : header_.vertices().properties) {
      if (p.is_list() || p.role == Role::kSkip) {
        if (!skip_property(p, at)) return false;
        continue;
      }
      if (size_ - at < size_of(p.type)) return false;
      store(p.role, load_as_double(p.type, data_ + at, swap_), p.type, v);
      at += size_of(p.type);
    }
    return true;
  }

  template <class OnVertex>
  absl::Status read_variable_vertices(OnVertex& on_vertex) {
    const Element& vertices = header_.vertices();
    for (std::uint64_t i = 0; i < vertices.count; ++i) {
      const Cursor record = offset_;
      VertexValues v;
      if (!decode_variable(offset_, v)) return truncated(vertices, i, record);
      if (const int axis = non_finite_axis(v.position); axis >= 0) {
        return non_finite_error(name_, where(record), i, v.position, axis);
      }
      on_vertex(i, record, v);
    }
    return absl::OkStatus();
  }

  // Triangles that faces [first, last) fan into, counted from `at` (face `first`); stops
  // quietly where the file is malformed, which the reading pass then reports.
  std::uint64_t count_triangles(std::size_t at, std::uint64_t first, std::uint64_t last) const {
    const Element& faces = header_.faces();
    std::uint64_t triangles = 0;
    for (std::uint64_t f = first; f < last; ++f) {
      for (const Property& p : faces.properties) {
        const std::size_t list_start = at;
        if (!skip_property(p, at)) return triangles;
        // Counted only once the list is known to fit: a hostile count must not size a reserve.
        if (p.role == Role::kFaceIndices) {
          const std::int64_t n = load_as_integer(*p.count_type, data_ + list_start, swap_);
          if (n >= 3) triangles += static_cast<std::uint64_t>(n - 2);
        }
      }
    }
    return triangles;
  }

  // Called at face f (starting at `at`) when it is a polygon.
  template <class Sink>
  void expect_polygons(Sink& sink, std::size_t at, std::uint64_t f) {
    if (counted_) return;
    counted_ = true;
    sink.expect_triangles(next_id_ + count_triangles(at, f, header_.faces().count));
  }

  // One face of any layout. `stop` is set when the sink asks to stop.
  template <class Sink>
  absl::Status read_face(std::uint64_t f, Sink& sink, bool& stop) {
    const Element& faces = header_.faces();
    const Cursor record = offset_;
    for (const Property& p : faces.properties) {
      if (p.role != Role::kFaceIndices) {
        if (!skip_property(p, offset_)) return truncated(faces, f, record);
        continue;
      }
      const std::size_t count_size = size_of(*p.count_type);
      const std::size_t index_size = size_of(p.type);
      if (size_ - offset_ < count_size) return truncated(faces, f, record);
      const std::int64_t n = load_as_integer(*p.count_type, data_ + offset_, swap_);
      if (n < 3) return too_few_vertices_error(name_, where(offset_), f, n);
      offset_ += count_size;
      if (!product_fits(static_cast<std::uint64_t>(n), index_size, size_ - offset_)) {
        return truncated(faces, f, record);
      }
      if (n > 3) expect_polygons(sink, record, f);
      if (next_id_ + static_cast<std::uint64_t>(n - 2) > kMaxTriangles) {
        return too_many_triangles_error(name_, where(record), f);
      }
      Fan<Sink> fan{sink, next_id_};
      for (std::int64_t k = 0; k < n; ++k, offset_ += index_size) {
        const std::int64_t index = load_as_integer(p.type, data_ + offset_, swap_);
        if (index < 0 || static_cast<std::uint64_t>(index) >= header_.vertices().count) {
          return index_error(name_, where(offset_), f, index, header_.vertices().count);
        }
        if (!fan.add(k, static_cast<std::uint32_t>(index))) {
          stop = true;
          return absl::OkStatus();
        }
      }
    }
    return absl::OkStatus();
  }

  // uchar count + int or uint indices and nothing else: the layout nearly every file has.
  template <typename IndexT, bool kSwap, class Sink>
  absl::Status read_faces_fast(std::uint64_t first, std::uint64_t end, Sink& sink) {
    // An int index below zero becomes a huge unsigned one, so one compare checks both ends
    // as long as the vertex count is below 2^31; a larger count takes the slow path's check.
    const std::uint64_t vertex_count = header_.vertices().count;
    const std::uint32_t limit = static_cast<std::uint32_t>(std::min<std::uint64_t>(
        vertex_count, std::is_signed_v<IndexT> ? std::uint64_t{INT32_MAX} + 1 : UINT32_MAX));
    constexpr std::size_t kTriangleRecord = 1 + 3 * sizeof(IndexT);
    for (std::uint64_t f = first; f < end; ++f) {
      const std::byte* record = data_ + offset_;
      if (size_ - offset_ >= kTriangleRecord && record[0] == std::byte{3}) {
        const auto a = static_cast<std::uint32_t>(load<IndexT, kSwap>(record + 1));
        const auto b = static_cast<std::uint32_t>(load<IndexT, kSwap>(record + 1 + sizeof(IndexT)));
        const auto c =
            static_cast<std::uint32_t>(load<IndexT, kSwap>(record + 1 + 2 * sizeof(IndexT)));
        if (a < limit && b < limit && c < limit) {
          offset_ += kTriangleRecord;
          if (!sink.triangle(next_id_++, a, b, c)) return absl::OkStatus();
          continue;
        }
      }
      bool stop = false;
      if (absl::Status status = read_face(f, sink, stop); !status.ok()) return status;
      if (stop) return absl::OkStatus();
    }
    return absl::OkStatus();
  }

  const std::byte* data_;
  std::size_t size_;
  std::string_view name_;
  const Header& header_;
  bool swap_;
  std::size_t offset_;
  std::size_t vertex_stride_ = 0;
  std::array<std::size_t, kVertexRoles> field_offset_{};
  std::array<Scalar, kVertexRoles> field_type_{};
  // How x,y,z of a fixed-size record load: one type for all three has a compiled path.
  enum class PositionLoad { kGeneric, kFloat, kFloatSwapped, kDouble, kDoubleSwapped };
  PositionLoad position_load_ = PositionLoad::kGeneric;
  TriangleId next_id_ = 0;
  bool counted_ = false;
};

}  // namespace shardcast::scene::ply_detail
