// The PLY reader of scene/ply.h: the mapped file and the passes over it (a whole mesh, the
// triangles streamed, the part in a box), each over the header of scene/ply_header.h and the
// body reader of the file's encoding (scene/ply_binary_body.h, scene/ply_ascii_body.h).

#include "scene/ply.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>
#include <vector>

#include <fmt/format.h>

#include "scene/overlap.h"
#include "scene/ply_ascii_body.h"
#include "scene/ply_binary_body.h"
#include "scene/ply_format.h"
#include "scene/ply_header.h"

namespace shardcast::scene {

std::string_view to_string(PlyErrorKind kind) {
  switch (kind) {
    case PlyErrorKind::kIo: return "io";
    case PlyErrorKind::kNotPly: return "not_ply";
    case PlyErrorKind::kHeaderUnterminated: return "header_unterminated";
    case PlyErrorKind::kHeaderSyntax: return "header_syntax";
    case PlyErrorKind::kMissingVertexCoordinate: return "missing_vertex_coordinate";
    case PlyErrorKind::kMissingFaces: return "missing_faces";
    case PlyErrorKind::kCountTooLarge: return "count_too_large";
    case PlyErrorKind::kTruncated: return "truncated";
    case PlyErrorKind::kBadValue: return "bad_value";
    case PlyErrorKind::kNonFiniteCoordinate: return "non_finite_coordinate";
    case PlyErrorKind::kNegativeIndex: return "negative_index";
    case PlyErrorKind::kIndexOutOfRange: return "index_out_of_range";
    case PlyErrorKind::kFaceTooFewVertices: return "face_too_few_vertices";
    case PlyErrorKind::kTooManyTriangles: return "too_many_triangles";
  }
  return "unknown";
}

std::optional<PlyErrorKind> ply_error_kind(const absl::Status& status) {
  const auto payload = status.GetPayload(ply_detail::to_absl(ply_detail::kErrorKindUrl));
  if (!payload) return std::nullopt;
  const std::string name(*payload);
  for (int k = 0; k <= static_cast<int>(PlyErrorKind::kTooManyTriangles); ++k) {
    const auto kind = static_cast<PlyErrorKind>(k);
    if (to_string(kind) == name) return kind;
  }
  return std::nullopt;
}

namespace {

using namespace ply_detail;

// ------------------------------------------------------------------------------------------
// The mapped file

class MappedFile {
 public:
  // `populate` pre-faults the whole mapping: right for a full read, wasteful for a header.
  static absl::StatusOr<MappedFile> open(const std::filesystem::path& path, bool populate) {
    const std::string name = path.string();
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return io_error(errno, fmt::format("{}: cannot open", name));
    // The mapping outlives the descriptor, so it is closed on every path out of here.
    struct CloseOnExit {
      int fd;
      ~CloseOnExit() { ::close(fd); }
    } close_on_exit{fd};

    struct stat info {};
    if (::fstat(fd, &info) != 0) return io_error(errno, fmt::format("{}: cannot stat", name));
    if (!S_ISREG(info.st_mode)) {
      return io_error(S_ISDIR(info.st_mode) ? EISDIR : EINVAL,
                      fmt::format("{}: not a regular file", name));
    }
    MappedFile file;
    file.size_ = static_cast<std::size_t>(info.st_size);
    if (file.size_ == 0) return file;  // mmap refuses length 0; an empty span is the answer
    void* data = ::mmap(nullptr, file.size_, PROT_READ, MAP_PRIVATE | (populate ? MAP_POPULATE : 0),
                        fd, 0);
    if (data == MAP_FAILED) return io_error(errno, fmt::format("{}: cannot map", name));
    file.data_ = data;
    return file;
  }

  MappedFile(MappedFile&& other) noexcept
      : data_(std::exchange(other.data_, nullptr)), size_(std::exchange(other.size_, 0)) {}
  MappedFile& operator=(MappedFile&& other) noexcept {
    std::swap(data_, other.data_);
    std::swap(size_, other.size_);
    return *this;
  }
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  ~MappedFile() {
    if (data_ != nullptr) ::munmap(data_, size_);
  }

  std::span<const std::byte> bytes() const {
    return {static_cast<const std::byte*>(data_), data_ != nullptr ? size_ : 0};
  }

 private:
  MappedFile() = default;
  void* data_ = nullptr;
  std::size_t size_ = 0;
};

// ------------------------------------------------------------------------------------------
// The passes

// Reads the vertex element, then the face element, whatever their order in the file, and
// validates every other element by skipping it. Stops after the faces when the sink does.
template <class Body, class OnVertex, class Sink>
absl::Status read_vertices_then_faces(Body& body, const Header& header, OnVertex&& on_vertex,
                                      Sink& sink) {
  const std::size_t v = header.vertex_element;
  const std::size_t f = header.face_element;
  typename Body::Cursor face_start{};
  for (std::size_t e = 0; e <= v; ++e) {
    if (e == f) face_start = body.cursor();
    absl::Status status =
        e == v ? body.read_vertices(on_vertex) : body.skip_element(header.elements[e]);
    if (!status.ok()) return status;
  }
  if (f < v) {
    const typename Body::Cursor after_vertices = body.cursor();
    body.seek(face_start);
    if (absl::Status status = body.read_faces(sink); !status.ok()) return status;
    body.seek(after_vertices);
  } else {
    for (std::size_t e = v + 1; e < f; ++e) {
      if (absl::Status status = body.skip_element(header.elements[e]); !status.ok()) return status;
    }
    if (absl::Status status = body.read_faces(sink); !status.ok()) return status;
  }
  if (sink.stopped) return absl::OkStatus();
  for (std::size_t e = std::max(v, f) + 1; e < header.elements.size(); ++e) {
    if (absl::Status status = body.skip_element(header.elements[e]); !status.ok()) return status;
  }
  return absl::OkStatus();
}

struct MeshSink {
  std::vector<glm::uvec3>& triangles;
  bool stopped = false;
  void expect_triangles(std::uint64_t total) { triangles.reserve(total); }
  void begin_run(std::uint64_t, std::size_t, TriangleId) {}
  bool triangle(TriangleId, std::uint32_t a, std::uint32_t b, std::uint32_t c) {
    triangles.emplace_back(a, b, c);
    return true;
  }
};

template <class Body>
absl::StatusOr<Mesh> read_mesh(Body& body, const Header& header) {
  Mesh mesh;
  const std::uint64_t vertex_count = header.vertices().count;
  mesh.positions.reserve(vertex_count);
  if (header.has_normals) mesh.normals.reserve(vertex_count);
  if (header.has_colors) mesh.colors.reserve(vertex_count);
  const auto on_vertex = [&](std::uint64_t, std::size_t, const VertexValues& v) {
    mesh.positions.push_back(v.position);
    if (header.has_normals) mesh.normals.push_back(v.normal);
    if (header.has_colors) mesh.colors.push_back(v.color);
  };
  MeshSink sink{mesh.triangles};
  if (absl::Status status = read_vertices_then_faces(body, header, on_vertex, sink); !status.ok()) {
    return status;
  }
  return mesh;
}

// One bit per vertex of the file, with a running count per 64 so that a marked vertex's new
// index (the marked vertices before it) is found in O(1).
class VertexMarks {
 public:
  explicit VertexMarks(std::uint64_t vertex_count) : words_((vertex_count + 63) / 64, 0) {}
  void mark(std::uint32_t v) { words_[v / 64] |= std::uint64_t{1} << (v % 64); }
  // Call once, after the last mark.
  std::uint32_t rank_all() {
    ranks_.resize(words_.size());
    std::uint32_t total = 0;
    for (std::size_t w = 0; w < words_.size(); ++w) {
      ranks_[w] = total;
      total += static_cast<std::uint32_t>(std::popcount(words_[w]));
    }
    return total;
  }
  std::uint32_t rank(std::uint32_t v) const {
    const std::uint64_t below = words_[v / 64] & ((std::uint64_t{1} << (v % 64)) - 1);
    return ranks_[v / 64] + static_cast<std::uint32_t>(std::popcount(below));
  }
  template <class F>
  void for_each_marked(F&& f) const {
    for (std::size_t w = 0; w < words_.size(); ++w) {
      for (std::uint64_t bits = words_[w]; bits != 0; bits &= bits - 1) {
        f(static_cast<std::uint32_t>(w * 64 + static_cast<std::size_t>(std::countr_zero(bits))));
      }
    }
  }

 private:
  std::vector<std::uint64_t> words_;
  std::vector<std::uint32_t> ranks_;
};

// Where vertex i's record starts: at a fixed stride from the first in a binary file without
// list properties (nothing stored), else from a table that the vertex pass fills (ascii
// records have no computable offset; 8 bytes a vertex, a third of holding the positions).
class VertexRecords {
 public:
  VertexRecords(std::size_t stride, std::uint64_t vertex_count) : stride_(stride) {
    if (stride_ == 0) offsets_.reserve(vertex_count);
  }
  void add(std::uint64_t index, std::size_t record) {
    if (index == 0) first_ = record;
    if (stride_ == 0) offsets_.push_back(record);
  }
  std::size_t operator[](std::uint32_t v) const {
    return stride_ != 0 ? first_ + static_cast<std::size_t>(v) * stride_ : offsets_[v];
  }

 private:
  std::size_t stride_;
  std::size_t first_ = 0;
  std::vector<std::size_t> offsets_;
};

template <class Body>
struct BoxSink {
  const Body& body;
  const VertexRecords& records;
  const Bounds3d& box;
  VertexMarks& marks;
  Mesh& part;
  bool stopped = false;
  void expect_triangles(std::uint64_t) {}
  void begin_run(std::uint64_t, std::size_t, TriangleId) {}
  bool triangle(TriangleId id, std::uint32_t a, std::uint32_t b, std::uint32_t c) {
    if (triangle_overlaps_box(body.position_at(records[a]), body.position_at(records[b]),
                              body.position_at(records[c]), box)) {
      marks.mark(a);
      marks.mark(b);
      marks.mark(c);
      part.triangles.emplace_back(a, b, c);  // file indices until the marks are ranked
      part.triangle_ids.push_back(id);
    }
    return true;
  }
};

// The kept vertices of a part whose triangles hold file indices, copied in file order, and the
// triangles renumbered to them.
template <class Body>
Mesh finish_part(const Body& body, const Header& header, const VertexRecords& records,
                 VertexMarks& marks, Mesh part) {
  const std::uint32_t kept = marks.rank_all();
  part.positions.reserve(kept);
  if (header.has_normals) part.normals.reserve(kept);
  if (header.has_colors) part.colors.reserve(kept);
  marks.for_each_marked([&](std::uint32_t v) {
    const VertexValues values = body.vertex_at(records[v]);
    part.positions.push_back(values.position);
    if (header.has_normals) part.normals.push_back(values.normal);
    if (header.has_colors) part.colors.push_back(values.color);
  });
  for (glm::uvec3& t : part.triangles) t = {marks.rank(t.x), marks.rank(t.y), marks.rank(t.z)};
  return part;
}

template <class Body>
absl::StatusOr<Mesh> read_in_box(Body& body, const Header& header, const Bounds3d& box) {
  const std::uint64_t vertex_count = header.vertices().count;
  VertexRecords records(body.vertex_stride(), vertex_count);
  VertexMarks marks(vertex_count);
  Mesh part;
  const auto on_vertex = [&](std::uint64_t i, std::size_t record, const VertexValues&) {
    records.add(i, record);
  };
  BoxSink<Body> sink{body, records, box, marks, part};
  if (absl::Status status = read_vertices_then_faces(body, header, on_vertex, sink); !status.ok()) {
    return status;
  }
  return finish_part(body, header, records, marks, std::move(part));
}

// Whether `index` can stand for the file: made of a file of its size, whose vertex records sit
// at a fixed stride inside it, with runs in face order inside the face count and the file.
bool index_fits(const PlyFaceIndex& index, const BinaryBody& body, const Header& header,
                std::size_t file_bytes) {
  if (index.runs.empty() || index.file_bytes != file_bytes || body.vertex_stride() == 0) {
    return false;
  }
  const std::uint64_t vertices = header.vertices().count;
  if (index.vertex_offset < header.body_offset || index.vertex_offset > file_bytes ||
      vertices > (file_bytes - index.vertex_offset) / body.vertex_stride()) {
    return false;
  }
  for (std::size_t r = 0; r < index.runs.size(); ++r) {
    const PlyFaceRun& run = index.runs[r];
    if (run.first_face >= header.faces().count || run.offset < header.body_offset ||
        run.offset >= file_bytes || run.first_triangle > kMaxTriangles) {
      return false;
    }
    if (r > 0 && (run.first_face <= index.runs[r - 1].first_face ||
                  run.offset <= index.runs[r - 1].offset ||
                  run.first_triangle < index.runs[r - 1].first_triangle)) {
      return false;
    }
  }
  return true;
}

// The read by index: only the runs whose box meets `box`, each from where it starts.
absl::StatusOr<Mesh> read_runs_in_box(BinaryBody& body, const Header& header,
                                      const Bounds3d& box, const PlyFaceIndex& index,
                                      PlyRunsRead& runs_read) {
  const std::uint64_t vertex_count = header.vertices().count;
  VertexRecords records(body.vertex_stride(), vertex_count);
  records.add(0, index.vertex_offset);
  VertexMarks marks(vertex_count);
  Mesh part;
  BoxSink<BinaryBody> sink{body, records, box, marks, part};
  std::vector<std::size_t> meeting;
  for (std::size_t r = 0; r < index.runs.size(); ++r) {
    if (index.runs[r].box.overlaps(box)) meeting.push_back(r);
  }
  runs_read = {.read = meeting.size(), .of = index.runs.size()};
  const auto last = [&](std::size_t r) { return r + 1 == index.runs.size(); };
  // Room for every triangle of the runs read (those of the last run are not known: a guess).
  std::uint64_t most = 0;
  for (std::size_t r : meeting) {
    most += last(r) ? header.faces().count - index.runs[r].first_face
                    : index.runs[r + 1].first_triangle - index.runs[r].first_triangle;
  }
  most = std::min<std::uint64_t>(most, index.file_bytes);  // a face index takes a byte or more
  part.triangles.reserve(most);
  part.triangle_ids.reserve(most);
  for (std::size_t r : meeting) {
    const std::uint64_t end = last(r) ? header.faces().count : index.runs[r + 1].first_face;
    if (absl::Status status = body.read_face_run(index.runs[r], end, sink); !status.ok()) {
      return status;
    }
  }
  return finish_part(body, header, records, marks, std::move(part));
}

template <class Body>
struct VisitSink {
  const Body& body;
  const VertexRecords& records;
  const TriangleVisitor& visit;
  std::vector<PlyFaceRun>* runs;  // null: no index is made
  bool stopped = false;
  void expect_triangles(std::uint64_t) {}
  void begin_run(std::uint64_t face, std::size_t offset, TriangleId first) {
    if (runs != nullptr) {
      runs->push_back({.first_face = face, .offset = offset, .first_triangle = first, .box = {}});
    }
  }
  bool triangle(TriangleId id, std::uint32_t a, std::uint32_t b, std::uint32_t c) {
    const glm::dvec3 pa = body.position_at(records[a]);
    const glm::dvec3 pb = body.position_at(records[b]);
    const glm::dvec3 pc = body.position_at(records[c]);
    if (runs != nullptr) {
      Bounds3d& box = runs->back().box;
      box.extend(pa);
      box.extend(pb);
      box.extend(pc);
    }
    stopped = !visit(id, pa, pb, pc);
    return !stopped;
  }
};

// The corners are decoded from the file as the faces name them, not held: the master's BSP pass
// over a 100M-triangle file held 1.2 GB of positions (24 bytes a vertex) that way.
template <class Body>
absl::Status visit_triangles(Body& body, const Header& header, const TriangleVisitor& visit,
                             PlyFaceIndex* index, std::size_t file_bytes) {
  VertexRecords records(body.vertex_stride(), header.vertices().count);
  const auto on_vertex = [&](std::uint64_t i, std::size_t record, const VertexValues&) {
    records.add(i, record);
  };
  // Only fixed-size binary records can be found again without a pass over the vertices.
  std::vector<PlyFaceRun> runs;
  const bool indexed = index != nullptr && body.vertex_stride() != 0;
  VisitSink<Body> sink{body, records, visit, indexed ? &runs : nullptr};
  absl::Status status = read_vertices_then_faces(body, header, on_vertex, sink);
  if (index != nullptr) {
    *index = {};
    if (status.ok() && !sink.stopped && indexed) {
      index->file_bytes = file_bytes;
      index->vertex_offset = records[0];  // at a fixed stride: where vertex 0 starts
      index->runs = std::move(runs);
    }
  }
  return status;
}

// Runs `op(body, header)` with the body reader of the header's format.
template <class Op>
auto with_body(std::span<const std::byte> bytes, std::string_view name, const Header& header,
               Op&& op) {
  if (header.format == PlyFormat::kAscii) {
    AsciiBody body(bytes, name, header);
    return op(body, header);
  }
  BinaryBody body(bytes, name, header);
  return op(body, header);
}

}  // namespace

absl::StatusOr<PlyHeaderInfo> read_ply_header(const std::filesystem::path& path) {
  absl::StatusOr<MappedFile> file = MappedFile::open(path, /*populate=*/false);
  if (!file.ok()) return file.status();
  absl::StatusOr<Header> header = parse_header(file->bytes(), path.string());
  if (!header.ok()) return header.status();
  PlyHeaderInfo info;
  info.format = header->format;
  info.vertex_count = header->vertices().count;
  info.face_count = header->faces().count;
  info.has_normals = header->has_normals;
  info.has_colors = header->has_colors;
  info.double_positions = header->double_positions;
  info.header_bytes = header->body_offset;
  return info;
}

absl::StatusOr<Mesh> parse_ply(std::span<const std::byte> bytes, std::string_view name) {
  absl::StatusOr<Header> header = parse_header(bytes, name);
  if (!header.ok()) return header.status();
  return with_body(bytes, name, *header,
                   [](auto& body, const Header& h) { return read_mesh(body, h); });
}

absl::StatusOr<Mesh> read_ply(const std::filesystem::path& path) {
  absl::StatusOr<MappedFile> file = MappedFile::open(path, /*populate=*/true);
  if (!file.ok()) return file.status();
  return parse_ply(file->bytes(), path.string());
}

absl::StatusOr<Mesh> read_ply_in_box(const std::filesystem::path& path, const Bounds3d& box,
                                     const PlyFaceIndex* index, PlyRunsRead* runs_read) {
  PlyRunsRead ignored;
  PlyRunsRead& counts = runs_read != nullptr ? *runs_read : ignored;
  counts = {};
  // A read by index touches about its share of the pages: the map is not populated, so that
  // the rest never comes off the disk.
  const bool by_index = index != nullptr && !index->runs.empty();
  absl::StatusOr<MappedFile> file = MappedFile::open(path, /*populate=*/!by_index);
  if (!file.ok()) return file.status();
  const std::string name = path.string();
  absl::StatusOr<Header> header = parse_header(file->bytes(), name);
  if (!header.ok()) return header.status();
  if (by_index && header->format != PlyFormat::kAscii) {
    BinaryBody body(file->bytes(), name, *header);
    if (index_fits(*index, body, *header, file->bytes().size())) {
      return read_runs_in_box(body, *header, box, *index, counts);
    }
  }
  return with_body(file->bytes(), name, *header,
                   [&](auto& body, const Header& h) { return read_in_box(body, h, box); });
}

absl::Status visit_ply_triangles(const std::filesystem::path& path, const TriangleVisitor& visit,
                                 PlyFaceIndex* index) {
  absl::StatusOr<MappedFile> file = MappedFile::open(path, /*populate=*/true);
  if (!file.ok()) return file.status();
  const std::string name = path.string();
  absl::StatusOr<Header> header = parse_header(file->bytes(), name);
  if (!header.ok()) return header.status();
  return with_body(file->bytes(), name, *header, [&](auto& body, const Header& h) {
    return visit_triangles(body, h, visit, index, file->bytes().size());
  });
}

}  // namespace shardcast::scene
