#pragma once
// PLY (Stanford polygon file) reading and writing.
//
// The reader accepts ascii, binary_little_endian and binary_big_endian; every scalar type name
// of the format; vertex x,y,z as any scalar type; optional nx,ny,nz and red,green,blue (kept only
// when the file has all three of a group); faces under `vertex_indices` or `vertex_index` with
// any integer count and index types. Unknown elements and properties are skipped. Polygons are
// fanned (v0, vi, vi+1) into consecutive triangle ids (shared/conventions.md).
//
// Binary files are parsed straight from a memory map. Every count in a header is checked
// against the bytes the file holds before anything is allocated by it, so a hostile header
// cannot make the reader allocate what it claims.
//
// Errors are absl::Status values whose message names the file, the byte offset (binary) or line
// (ascii) and the reason; the kind of failure is attached as a payload and read back with
// ply_error_kind(), so callers and tests can branch on it without parsing text.

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "scene/bounds.h"
#include "scene/mesh.h"

namespace shardcast::scene {

enum class PlyErrorKind {
  kIo,                  // the file cannot be opened, mapped or written
  kNotPly,              // no "ply" magic line (empty file, random bytes)
  kHeaderUnterminated,  // no end_header line
  kHeaderSyntax,        // a malformed header line (bad format, type name, property)
  kMissingVertexCoordinate,  // the vertex element lacks x, y or z
  kMissingFaces,        // no face element with a vertex_indices/vertex_index list
  kCountTooLarge,       // a header count that the file's size cannot hold
  kTruncated,           // the body ends before the header's counts are read
  kBadValue,            // an ascii token that is not a number of its type
  kNonFiniteCoordinate, // NaN or infinity in x, y or z (the element index is named)
  kNegativeIndex,       // a face index below zero
  kIndexOutOfRange,     // a face index >= the vertex count
  kFaceTooFewVertices,  // a face with fewer than 3 vertices (never silently dropped)
  kTooManyTriangles,    // more than 2^32 - 1 triangles after fanning (ids are 32-bit)
};

std::string_view to_string(PlyErrorKind kind);

// The kind attached to a status made by this module; nullopt for OK or a foreign status.
std::optional<PlyErrorKind> ply_error_kind(const absl::Status& status);

enum class PlyFormat { kAscii, kBinaryLittleEndian, kBinaryBigEndian };

// What a header says, before the body is read: cheap, for `shardcast-scene info` and for
// sizing a worker's share before it loads anything.
struct PlyHeaderInfo {
  PlyFormat format = PlyFormat::kAscii;
  std::uint64_t vertex_count = 0;
  std::uint64_t face_count = 0;
  bool has_normals = false;
  bool has_colors = false;
  bool double_positions = false;  // x,y,z stored as double (or wider than float)
  std::size_t header_bytes = 0;
};

absl::StatusOr<PlyHeaderInfo> read_ply_header(const std::filesystem::path& path);

// Reads a whole file.
absl::StatusOr<Mesh> read_ply(const std::filesystem::path& path);

// Parses a PLY held in memory; `name` stands for the file in error messages. The fuzzer and
// the tests use it; read_ply maps the file and calls it.
absl::StatusOr<Mesh> parse_ply(std::span<const std::byte> bytes, std::string_view name);

// Where the faces of a binary file lie, in runs of consecutive faces, with the box that each
// run's triangles span. The master's pass over the file makes it (visit_ply_triangles) and
// sends it to the workers, so that a worker's read by box parses only the runs that meet its
// box and only their pages come off the disk: a worker of N reads about 1/N of the faces, not
// the whole file (each of 8 workers streamed all 1.9 GB of a 100M-triangle scene before).
// Ascii files and vertex records of variable size (their positions cannot be computed) get no
// runs, and are read whole.
struct PlyFaceRun {
  std::uint64_t first_face = 0;
  std::uint64_t offset = 0;          // the byte where the run's first face record starts
  std::uint64_t first_triangle = 0;  // the id of its first face's first triangle
  Bounds3d box;                      // of its triangles' corners
};
struct PlyFaceIndex {
  std::uint64_t file_bytes = 0;     // the size of the file it was made of
  std::uint64_t vertex_offset = 0;  // the byte where vertex 0's record starts
  std::vector<PlyFaceRun> runs;     // in face order; the last ends at the header's face count
};

// Reads only the triangles that overlap `box` (closed; triangle_overlaps_box of overlap.h) and
// the vertices they use, renumbered. The result's triangle_ids hold the triangles' ids in the
// file; kept vertices stay in file order (as extract_triangles of mesh.h keeps them). Memory is
// proportional to that part, not to the file: the only arrays sized by the whole file are 1.5
// bits per vertex (a used mark and a running count for renumbering) and, for ascii or
// variable-size vertex records, an 8-byte offset per vertex.
//
// Without an index (or with one that has no runs, or was made of a file of another size), the
// whole file is streamed and validated: vertices twice (mark, then copy) and faces once. With
// one, only the runs whose box meets `box` are parsed, and the rest is taken as the pass that
// made the index validated it; the part is the same either way, triangle for triangle (a
// triangle outside a run's box cannot overlap a box the run's box misses).
// Where `runs_read` is given it says how the read went: the index's runs parsed, of how many
// (0 of 0: the whole file was streamed).
struct PlyRunsRead {
  std::uint64_t read = 0;
  std::uint64_t of = 0;
};
absl::StatusOr<Mesh> read_ply_in_box(const std::filesystem::path& path, const Bounds3d& box,
                                     const PlyFaceIndex* index = nullptr,
                                     PlyRunsRead* runs_read = nullptr);

// Streams every triangle of the file, in id order, without building a mesh: the master's
// pass for the BSP (it keeps a point per triangle). The callback returns false to stop early.
// Neither positions nor faces are held: corners are decoded from the mapped file as each face
// names them; only ascii or variable-size vertex records take an 8-byte offset per vertex.
// Where `index` is given, it is filled (a pass stopped early leaves it without runs).
using TriangleVisitor =
    std::function<bool(TriangleId id, const glm::dvec3& a, const glm::dvec3& b,
                       const glm::dvec3& c)>;
absl::Status visit_ply_triangles(const std::filesystem::path& path,
                                 const TriangleVisitor& visit, PlyFaceIndex* index = nullptr);

enum class PlyPositionType { kFloat, kDouble };

struct PlyWriteOptions {
  // Float halves the file; double keeps positions exact (bunny_far_double-like scenes).
  PlyPositionType position_type = PlyPositionType::kFloat;
};

// Writes binary little-endian: x,y,z (float or double), nx,ny,nz (float) and red,green,blue
// (uchar) where the mesh has them, faces as uchar count + int indices. A mesh that is a part
// (triangle_ids set) is written in its own order; ids are not stored in PLY.
absl::Status write_ply(const std::filesystem::path& path, const Mesh& mesh,
                       const PlyWriteOptions& options = {});

// The same file written record by record, for scenes too large to hold (a generator streaming
// a 100M-triangle scene holds a row of it): the counts and attributes first, then exactly that
// many vertices (with a normal and a colour each where the layout has them) and faces.
// finish() renames the file into place; a writer that fails, or is destroyed before finish(),
// leaves nothing under the name. A count that `int` indices cannot name is INVALID_ARGUMENT.
struct PlyLayout {
  std::uint64_t vertices = 0;
  std::uint64_t faces = 0;
  bool normals = false;
  bool colors = false;
};
class PlyStreamWriter {
 public:
  static absl::StatusOr<std::unique_ptr<PlyStreamWriter>> create(
      const std::filesystem::path& path, const PlyLayout& layout,
      const PlyWriteOptions& options = {});
  ~PlyStreamWriter();
  PlyStreamWriter(const PlyStreamWriter&) = delete;
  PlyStreamWriter& operator=(const PlyStreamWriter&) = delete;

  // The next vertices, with their normals and colours where the layout has them (as many as
  // positions; ignored otherwise). INVALID_ARGUMENT for a position not finite in float (when
  // writing floats), attributes of another count, or vertices past the count. Records go in
  // spans so that the per-record work stays in one loop (a mesh's write costs what it did).
  absl::Status add_vertices(std::span<const glm::dvec3> positions,
                            std::span<const glm::vec3> normals = {},
                            std::span<const glm::u8vec3> colors = {});
  // INVALID_ARGUMENT for an index >= the vertex count, or faces past the count.
  absl::Status add_faces(std::span<const glm::uvec3> faces);
  // FAILED_PRECONDITION where fewer records were added than the layout said.
  absl::Status finish();

 private:
  struct State;
  explicit PlyStreamWriter(std::unique_ptr<State> state);
  std::unique_ptr<State> state_;
};

}  // namespace shardcast::scene
