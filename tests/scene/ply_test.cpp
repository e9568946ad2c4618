#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <ostream>
#include <set>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <glm/common.hpp>
#include <glm/geometric.hpp>
#include <gtest/gtest.h>

#include "scene/overlap.h"
#include "scene/ply.h"

namespace glm {
// Readable failures for the vectors the expectations compare.
template <typename T, qualifier Q>
void PrintTo(const vec<3, T, Q>& v, std::ostream* os) {
  *os << fmt::format("({}, {}, {})", +v.x, +v.y, +v.z);
}
}  // namespace glm

namespace shardcast::scene {
namespace {

namespace fs = std::filesystem;

const fs::path kScenes = SHARDCAST_SCENES_DIR;

std::span<const std::byte> as_bytes(const std::string& s) {
  return {reinterpret_cast<const std::byte*>(s.data()), s.size()};
}

// A fresh folder per test, removed after it.
class PlyTest : public ::testing::Test {
 protected:
  void SetUp() override {
    static std::atomic<int> counter{0};
    dir_ = fs::temp_directory_path() /
           fmt::format("shardcast_ply_test_{}_{}", ::getpid(), counter++);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path write_file(const std::string& name, const std::string& bytes) const {
    const fs::path path = dir_ / name;
    std::ofstream(path, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    return path;
  }

  fs::path dir_;
};

// ------------------------------------------------------------------------------------------
// A test-only PLY emitter: every format, every type name, optional extras, so that the reader
// is checked against files that write_ply (binary little-endian, fixed types) never makes.

struct Layout {
  PlyFormat format = PlyFormat::kBinaryLittleEndian;
  std::string position_type = "float";
  std::string count_type = "uchar";
  std::string index_type = "int";
  std::string index_name = "vertex_indices";
  std::string color_type = "uchar";
  bool normals = false;
  bool colors = false;
  bool extras = false;       // comment/obj_info, unknown scalars, unknown elements around
  bool vertex_list = false;  // an unknown list property in the vertex (variable-size records)
  bool faces_first = false;
  bool crlf = false;
};

struct Polygons {
  std::vector<glm::dvec3> positions;
  std::vector<glm::vec3> normals;
  std::vector<glm::dvec3> colors;  // in the file's units (0..255, or 0..1 for float types)
  std::vector<std::vector<std::int64_t>> faces;
};

bool is_float_type(const std::string& t) {
  return t == "float" || t == "float32" || t == "double" || t == "float64";
}

template <typename T>
void append_binary(std::string& out, T value, PlyFormat format) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &value, sizeof(T));
  if ((format == PlyFormat::kBinaryBigEndian) != (std::endian::native == std::endian::big)) {
    std::reverse(bytes, bytes + sizeof(T));
  }
  out.append(bytes, sizeof(T));
}

void put(std::string& out, const std::string& type, double value, PlyFormat format) {
  if (format == PlyFormat::kAscii) {
    if (type == "float" || type == "float32") {
      out += fmt::format("{} ", static_cast<float>(value));
    } else if (is_float_type(type)) {
      out += fmt::format("{} ", value);
    } else {
      out += fmt::format("{} ", static_cast<long long>(value));
    }
    return;
  }
  if (type == "char" || type == "int8") return append_binary(out, static_cast<std::int8_t>(value), format);
  if (type == "uchar" || type == "uint8") return append_binary(out, static_cast<std::uint8_t>(value), format);
  if (type == "short" || type == "int16") return append_binary(out, static_cast<std::int16_t>(value), format);
  if (type == "ushort" || type == "uint16") return append_binary(out, static_cast<std::uint16_t>(value), format);
  if (type == "int" || type == "int32") return append_binary(out, static_cast<std::int32_t>(value), format);
  if (type == "uint" || type == "uint32") return append_binary(out, static_cast<std::uint32_t>(value), format);
  if (type == "float" || type == "float32") return append_binary(out, static_cast<float>(value), format);
  if (type == "double" || type == "float64") return append_binary(out, value, format);
  ADD_FAILURE() << "unknown type " << type;
}

std::string emit(const Layout& layout, const Polygons& polygons) {
  const std::string eol = layout.crlf ? "\r\n" : "\n";
  const char* format_name = layout.format == PlyFormat::kAscii ? "ascii"
                            : layout.format == PlyFormat::kBinaryLittleEndian
                                ? "binary_little_endian"
                                : "binary_big_endian";
  std::string header = "ply" + eol + fmt::format("format {} 1.0", format_name) + eol;
  if (layout.extras) header += "comment made by ply_test" + eol + "obj_info a test file" + eol;
  std::string vertex_header = fmt::format("element vertex {}", polygons.positions.size()) + eol;
  if (layout.extras) vertex_header += "property uchar flags" + eol;
  for (const char* axis : {"x", "y", "z"}) {
    vertex_header += fmt::format("property {} {}", layout.position_type, axis) + eol;
  }
  if (layout.normals) {
    for (const char* axis : {"nx", "ny", "nz"}) vertex_header += fmt::format("property float {}", axis) + eol;
  }
  if (layout.colors) {
    for (const char* c : {"red", "green", "blue"}) {
      vertex_header += fmt::format("property {} {}", layout.color_type, c) + eol;
    }
  }
  if (layout.extras) vertex_header += "property float confidence" + eol;
  if (layout.vertex_list) vertex_header += "property list uchar float samples" + eol;
  std::string face_header = fmt::format("element face {}", polygons.faces.size()) + eol;
  if (layout.extras) face_header += "property int material" + eol;
  face_header += fmt::format("property list {} {} {}", layout.count_type, layout.index_type,
                             layout.index_name) + eol;
  if (layout.extras) face_header += "property list uchar uchar tags" + eol;

  const PlyFormat f = layout.format;
  const std::string record_end = f == PlyFormat::kAscii ? eol : "";
  std::string vertex_body;
  for (std::size_t v = 0; v < polygons.positions.size(); ++v) {
    if (layout.extras) put(vertex_body, "uchar", 7, f);
    for (int k = 0; k < 3; ++k) put(vertex_body, layout.position_type, polygons.positions[v][k], f);
    if (layout.normals) {
      for (int k = 0; k < 3; ++k) put(vertex_body, "float", polygons.normals[v][k], f);
    }
    if (layout.colors) {
      for (int k = 0; k < 3; ++k) put(vertex_body, layout.color_type, polygons.colors[v][k], f);
    }
    if (layout.extras) put(vertex_body, "float", 0.5, f);
    if (layout.vertex_list) {
      const int n = static_cast<int>(v % 3);  // 0, 1 or 2 items: records of varying size
      put(vertex_body, "uchar", n, f);
      for (int k = 0; k < n; ++k) put(vertex_body, "float", 1.5 + k, f);
    }
    vertex_body += record_end;
  }
  std::string face_body;
  for (const std::vector<std::int64_t>& face : polygons.faces) {
    if (layout.extras) put(face_body, "int", 9, f);
    put(face_body, layout.count_type, static_cast<double>(face.size()), f);
    for (std::int64_t index : face) put(face_body, layout.index_type, static_cast<double>(index), f);
    if (layout.extras) {
      put(face_body, "uchar", 1, f);
      put(face_body, "uchar", 42, f);
    }
    face_body += record_end;
  }

  std::string before, after, before_body, after_body;
  if (layout.extras) {
    before = "element camera 1" + eol + "property float view_px" + eol + "property float view_py" + eol;
    put(before_body, "float", 1.25, f);
    put(before_body, "float", -2.5, f);
    before_body += record_end;
    after = "element range_grid 2" + eol + "property list uchar int vertex_indices" + eol;
    put(after_body, "uchar", 2, f);
    put(after_body, "int", 0, f);
    put(after_body, "int", 1, f);
    after_body += record_end;
    put(after_body, "uchar", 0, f);
    after_body += record_end;
  }
  const bool ff = layout.faces_first;
  header += before + (ff ? face_header + vertex_header : vertex_header + face_header) + after +
            "end_header" + eol;
  return header + before_body + (ff ? face_body + vertex_body : vertex_body + face_body) +
         after_body;
}

// What the reader must make of `polygons` written with `layout`.
Mesh expected_mesh(const Layout& layout, const Polygons& polygons) {
  Mesh mesh;
  const bool single = layout.position_type == "float" || layout.position_type == "float32";
  for (const glm::dvec3& p : polygons.positions) {
    mesh.positions.push_back(single ? glm::dvec3(glm::vec3(p)) : p);
  }
  if (layout.normals) mesh.normals = polygons.normals;
  if (layout.colors) {
    for (const glm::dvec3& c : polygons.colors) {
      const glm::dvec3 scaled = is_float_type(layout.color_type) ? glm::round(c * 255.0) : c;
      mesh.colors.emplace_back(scaled);
    }
  }
  for (const std::vector<std::int64_t>& face : polygons.faces) {
    for (std::size_t k = 1; k + 1 < face.size(); ++k) {
      mesh.triangles.emplace_back(face[0], face[k], face[k + 1]);
    }
  }
  return mesh;
}

// Six vertices, a triangle, a quad and a pentagon. Integer types get integer coordinates in
// 0..100 (every type holds them); float types get fractions.
Polygons small_polygons(bool integer_coordinates) {
  Polygons p;
  for (int v = 0; v < 6; ++v) {
    glm::dvec3 position(v * 3, (v * 7) % 11, 100 - v * 5);
    if (!integer_coordinates) position = position * 0.1 + glm::dvec3(-2.0, 0.3, 1e-3);
    p.positions.push_back(position);
    p.normals.emplace_back(static_cast<float>(v) * 0.25f, -0.5f, 1.0f);
    p.colors.emplace_back(v * 40, 255 - v * 3, 17);
  }
  p.faces = {{0, 1, 2}, {1, 3, 4, 2}, {0, 5, 4, 3, 1}};
  return p;
}

void expect_same_mesh(const Mesh& actual, const Mesh& expected) {
  EXPECT_EQ(actual.positions, expected.positions);
  EXPECT_EQ(actual.normals, expected.normals);
  EXPECT_EQ(actual.colors, expected.colors);
  EXPECT_EQ(actual.triangles, expected.triangles);
  EXPECT_EQ(actual.triangle_ids, expected.triangle_ids);
}

const PlyFormat kFormats[] = {PlyFormat::kAscii, PlyFormat::kBinaryLittleEndian,
                              PlyFormat::kBinaryBigEndian};
const char* kAllTypes[] = {"char",  "uchar", "short",  "ushort", "int",    "uint",
                           "float", "double", "int8",  "uint8",  "int16",  "uint16",
                           "int32", "uint32", "float32", "float64"};
const char* kIntegerTypes[] = {"char", "uchar", "short", "ushort", "int", "uint",
                               "int8", "uint8", "int16", "uint16", "int32", "uint32"};

std::string format_name(PlyFormat f) {
  return f == PlyFormat::kAscii ? "ascii" : f == PlyFormat::kBinaryLittleEndian ? "le" : "be";
}

absl::StatusOr<Mesh> parse(const std::string& bytes) { return parse_ply(as_bytes(bytes), "test.ply"); }

// ------------------------------------------------------------------------------------------
// Round trips through the emitter

TEST_F(PlyTest, EveryFormatAndCoordinateType) {
  for (PlyFormat format : kFormats) {
    for (const char* type : kAllTypes) {
      SCOPED_TRACE(fmt::format("{} {}", format_name(format), type));
      Layout layout;
      layout.format = format;
      layout.position_type = type;
      const Polygons polygons = small_polygons(!is_float_type(type));
      const absl::StatusOr<Mesh> mesh = parse(emit(layout, polygons));
      ASSERT_TRUE(mesh.ok()) << mesh.status();
      expect_same_mesh(*mesh, expected_mesh(layout, polygons));
    }
  }
}

TEST_F(PlyTest, EveryCountAndIndexType) {
  const Polygons polygons = small_polygons(false);
  for (PlyFormat format : kFormats) {
    for (const char* count_type : kIntegerTypes) {
      for (const char* index_type : kIntegerTypes) {
        SCOPED_TRACE(fmt::format("{} {} {}", format_name(format), count_type, index_type));
        Layout layout;
        layout.format = format;
        layout.count_type = count_type;
        layout.index_type = index_type;
        const absl::StatusOr<Mesh> mesh = parse(emit(layout, polygons));
        ASSERT_TRUE(mesh.ok()) << mesh.status();
        EXPECT_EQ(mesh->triangles, expected_mesh(layout, polygons).triangles);
      }
    }
  }
}

TEST_F(PlyTest, PolygonsAreFannedIntoConsecutiveIds) {
  const Polygons polygons = small_polygons(false);
  for (PlyFormat format : kFormats) {
    Layout layout;
    layout.format = format;
    const absl::StatusOr<Mesh> mesh = parse(emit(layout, polygons));
    ASSERT_TRUE(mesh.ok()) << mesh.status();
    // Triangle 0, the quad (ids 1, 2), the pentagon (ids 3, 4, 5), each (v0, vi, vi+1).
    const std::vector<glm::uvec3> expected{{0, 1, 2}, {1, 3, 4}, {1, 4, 2},
                                           {0, 5, 4}, {0, 4, 3}, {0, 3, 1}};
    EXPECT_EQ(mesh->triangles, expected) << format_name(format);
    EXPECT_TRUE(mesh->triangle_ids.empty());
  }
}

TEST_F(PlyTest, NormalsAndColorsWhenTheFileHasThem) {
  const Polygons polygons = small_polygons(false);
  for (PlyFormat format : kFormats) {
    for (bool normals : {false, true}) {
      for (bool colors : {false, true}) {
        for (const char* color_type : {"uchar", "ushort", "float", "double"}) {
          if (!colors && std::string(color_type) != "uchar") continue;
          SCOPED_TRACE(fmt::format("{} normals={} colors={} {}", format_name(format), normals,
                                   colors, color_type));
          Layout layout;
          layout.format = format;
          layout.normals = normals;
          layout.colors = colors;
          layout.color_type = color_type;
          Polygons p = polygons;
          if (is_float_type(color_type)) {
            for (glm::dvec3& c : p.colors) c /= 255.0;
          }
          const absl::StatusOr<Mesh> mesh = parse(emit(layout, p));
          ASSERT_TRUE(mesh.ok()) << mesh.status();
          EXPECT_EQ(mesh->has_normals(), normals);
          EXPECT_EQ(mesh->has_colors(), colors);
          expect_same_mesh(*mesh, expected_mesh(layout, p));
        }
      }
    }
  }
}

TEST_F(PlyTest, FloatColorsAreScaledAndClamped) {
  Polygons p = small_polygons(false);
  p.colors[0] = {0.5, 1.5, -0.25};  // outside 0..1 is clamped
  Layout layout;
  layout.colors = true;
  layout.color_type = "float";
  const absl::StatusOr<Mesh> mesh = parse(emit(layout, p));
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  EXPECT_EQ(mesh->colors[0], glm::u8vec3(128, 255, 0));
}

TEST_F(PlyTest, AnIncompleteGroupIsDropped) {
  const std::string ply =
      "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
      "property float z\nproperty float nx\nproperty float ny\nproperty uchar red\n"
      "property uchar green\nelement face 1\nproperty list uchar int vertex_index\nend_header\n"
      "0 0 0 1 0 1 2\n1 0 0 1 0 1 2\n0 1 0 1 0 1 2\n3 0 1 2\n";
  const absl::StatusOr<Mesh> mesh = parse(ply);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  EXPECT_FALSE(mesh->has_normals());
  EXPECT_FALSE(mesh->has_colors());
  EXPECT_EQ(mesh->positions[1], glm::dvec3(1, 0, 0));
  EXPECT_EQ(mesh->triangles, (std::vector<glm::uvec3>{{0, 1, 2}}));
}

TEST_F(PlyTest, UnknownElementsPropertiesCommentsAndCrlfAreSkipped) {
  const Polygons polygons = small_polygons(false);
  for (PlyFormat format : kFormats) {
    for (bool vertex_list : {false, true}) {
      for (bool crlf : {false, true}) {
        for (bool faces_first : {false, true}) {
          SCOPED_TRACE(fmt::format("{} list={} crlf={} faces_first={}", format_name(format),
                                   vertex_list, crlf, faces_first));
          Layout layout;
          layout.format = format;
          layout.extras = true;
          layout.vertex_list = vertex_list;
          layout.crlf = crlf;
          layout.faces_first = faces_first;
          layout.normals = true;
          layout.colors = true;
          layout.index_name = "vertex_index";
          const absl::StatusOr<Mesh> mesh = parse(emit(layout, polygons));
          ASSERT_TRUE(mesh.ok()) << mesh.status();
          expect_same_mesh(*mesh, expected_mesh(layout, polygons));
        }
      }
    }
  }
}

TEST_F(PlyTest, HeaderInfo) {
  const absl::StatusOr<PlyHeaderInfo> info = read_ply_header(kScenes / "hard/cube_be_double.ply");
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->format, PlyFormat::kBinaryBigEndian);
  EXPECT_EQ(info->vertex_count, 8u);
  EXPECT_EQ(info->face_count, 12u);
  EXPECT_TRUE(info->double_positions);
  EXPECT_FALSE(info->has_normals);
  EXPECT_FALSE(info->has_colors);
  // The body is 8 vertices of 3 doubles and 12 faces of int count + 3 uint indices.
  const std::uintmax_t body_bytes = 8 * 24 + 12 * 16;
  EXPECT_EQ(info->header_bytes + body_bytes, fs::file_size(kScenes / "hard/cube_be_double.ply"));

  Layout layout;
  layout.normals = true;
  layout.colors = true;
  layout.format = PlyFormat::kAscii;
  const absl::StatusOr<PlyHeaderInfo> ascii =
      read_ply_header(write_file("a.ply", emit(layout, small_polygons(false))));
  ASSERT_TRUE(ascii.ok()) << ascii.status();
  EXPECT_EQ(ascii->format, PlyFormat::kAscii);
  EXPECT_TRUE(ascii->has_normals);
  EXPECT_TRUE(ascii->has_colors);
  EXPECT_FALSE(ascii->double_positions);
  EXPECT_EQ(ascii->vertex_count, 6u);
  EXPECT_EQ(ascii->face_count, 3u);
}

// ------------------------------------------------------------------------------------------
// The shared scenes

TEST_F(PlyTest, CubeInEveryEncodingIsTheSame) {
  const absl::StatusOr<Mesh> cube = read_ply(kScenes / "hard/cube.ply");
  ASSERT_TRUE(cube.ok()) << cube.status();
  ASSERT_EQ(cube->triangle_count(), 12u);
  ASSERT_EQ(cube->vertex_count(), 8u);
  EXPECT_EQ(cube->positions[0], glm::dvec3(-1, -1, -1));
  EXPECT_EQ(cube->positions[7], glm::dvec3(1, 1, 1));
  EXPECT_EQ(cube->triangles[0], glm::uvec3(1, 3, 7));  // the +x face, fanned as ids 0, 1
  EXPECT_EQ(cube->triangles[1], glm::uvec3(1, 7, 5));
  EXPECT_EQ(cube->bounds(), Bounds3d(glm::dvec3(-1), glm::dvec3(1)));
  for (const char* other : {"hard/cube_ascii.ply", "hard/cube_be_double.ply"}) {
    SCOPED_TRACE(other);
    const absl::StatusOr<Mesh> mesh = read_ply(kScenes / other);
    ASSERT_TRUE(mesh.ok()) << mesh.status();
    expect_same_mesh(*mesh, *cube);
  }
}

TEST_F(PlyTest, BunnyFarDoubleKeepsDoublePrecision) {
  const absl::StatusOr<Mesh> bunny = read_ply(kScenes / "bunny.ply");
  const absl::StatusOr<Mesh> far = read_ply(kScenes / "hard/bunny_far_double.ply");
  ASSERT_TRUE(bunny.ok()) << bunny.status();
  ASSERT_TRUE(far.ok()) << far.status();
  ASSERT_EQ(far->vertex_count(), bunny->vertex_count());
  EXPECT_EQ(far->triangles, bunny->triangles);
  std::size_t not_float = 0;
  for (std::size_t v = 0; v < far->vertex_count(); ++v) {
    for (int k = 0; k < 3; ++k) {
      const double x = far->positions[v][k];
      EXPECT_NEAR(x - 1e5, bunny->positions[v][k], 1e-9);
      if (static_cast<double>(static_cast<float>(x)) != x) ++not_float;
    }
  }
  // A float would have rounded the offset coordinates to 1/128.
  EXPECT_GT(not_float, far->vertex_count());
  const absl::StatusOr<PlyHeaderInfo> info = read_ply_header(kScenes / "hard/bunny_far_double.ply");
  ASSERT_TRUE(info.ok());
  EXPECT_TRUE(info->double_positions);
}

TEST_F(PlyTest, EveryHardSceneReads) {
  const std::pair<const char*, std::size_t> scenes[] = {
      {"bunny.ply", 3674},           {"hard/bunny_dups.ply", 8923},
      {"hard/bunny_far.ply", 3674},  {"hard/degenerate.ply", 16},
      {"hard/grid_flat.ply", 131072}, {"hard/grid_tilted.ply", 131072},
      {"hard/stadium.ply", 3686}};
  for (const auto& [file, triangles] : scenes) {
    const absl::StatusOr<Mesh> mesh = read_ply(kScenes / file);
    ASSERT_TRUE(mesh.ok()) << mesh.status();
    EXPECT_EQ(mesh->triangle_count(), triangles) << file;
  }
}

// ------------------------------------------------------------------------------------------
// Bad input

struct BadFile {
  const char* file;
  PlyErrorKind kind;
  const char* says;  // a part of the message
};

const BadFile kBadFiles[] = {
    {"truncated.ply", PlyErrorKind::kTruncated, "the file ends inside face 5 of 12"},
    {"index_out_of_range.ply", PlyErrorKind::kIndexOutOfRange,
     "face 7 references vertex 8, but the file has 8 vertices"},
    {"index_negative.ply", PlyErrorKind::kNegativeIndex, "face 3 has a negative vertex index (-1)"},
    {"vertex_count_too_large.ply", PlyErrorKind::kCountTooLarge, "1000 vertex elements"},
    {"nan_coordinate.ply", PlyErrorKind::kNonFiniteCoordinate,
     "vertex 3 has a non-finite coordinate (y = nan)"},
    {"inf_coordinate_ascii.ply", PlyErrorKind::kNonFiniteCoordinate,
     "line 15: vertex 5 has a non-finite coordinate (x = inf)"},
    {"face_two_vertices.ply", PlyErrorKind::kFaceTooFewVertices, "face 4 has 2 vertices"},
    {"huge_face_count.ply", PlyErrorKind::kCountTooLarge, "1099511627776 face elements"},
    {"huge_vertex_count_ascii.ply", PlyErrorKind::kCountTooLarge, "1099511627776 vertex elements"},
    {"garbage.ply", PlyErrorKind::kNotPly, "not a PLY file"},
    {"empty.ply", PlyErrorKind::kNotPly, "not a PLY file"},
    {"no_end_header.ply", PlyErrorKind::kHeaderUnterminated, "no end_header"},
    {"vertex_missing_z.ply", PlyErrorKind::kMissingVertexCoordinate, "no scalar property z"},
};

TEST_F(PlyTest, EveryBadFileHasItsError) {
  for (const BadFile& bad : kBadFiles) {
    SCOPED_TRACE(bad.file);
    const fs::path path = kScenes / "bad" / bad.file;
    const absl::StatusOr<Mesh> mesh = read_ply(path);
    ASSERT_FALSE(mesh.ok());
    const std::string message(mesh.status().message());
    EXPECT_EQ(ply_error_kind(mesh.status()), bad.kind) << message;
    EXPECT_NE(message.find(path.string()), std::string::npos) << message;
    EXPECT_NE(message.find(bad.says), std::string::npos) << message;

    // The other entry points agree on the kind.
    const absl::StatusOr<Mesh> part = read_ply_in_box(path, Bounds3d(glm::dvec3(-10), glm::dvec3(10)));
    ASSERT_FALSE(part.ok());
    EXPECT_EQ(ply_error_kind(part.status()), bad.kind) << part.status();
    const absl::Status visited =
        visit_ply_triangles(path, [](TriangleId, const glm::dvec3&, const glm::dvec3&,
                                     const glm::dvec3&) { return true; });
    EXPECT_EQ(ply_error_kind(visited), bad.kind) << visited;
  }
}

TEST_F(PlyTest, BadFileStatusCodes) {
  EXPECT_EQ(read_ply(kScenes / "bad/truncated.ply").status().code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(read_ply(kScenes / "bad/huge_face_count.ply").status().code(),
            absl::StatusCode::kDataLoss);
  EXPECT_EQ(read_ply(kScenes / "bad/garbage.ply").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(read_ply(kScenes / "bad/index_out_of_range.ply").status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(PlyTest, HeaderErrorsComeFromReadPlyHeaderToo) {
  for (const char* file : {"garbage.ply", "no_end_header.ply", "vertex_missing_z.ply",
                           "huge_face_count.ply", "vertex_count_too_large.ply"}) {
    const absl::StatusOr<PlyHeaderInfo> info = read_ply_header(kScenes / "bad" / file);
    EXPECT_FALSE(info.ok()) << file;
  }
  EXPECT_TRUE(read_ply_header(kScenes / "bad/index_out_of_range.ply").ok());
}

TEST_F(PlyTest, AMissingFileIsNotFound) {
  const fs::path path = dir_ / "no_such.ply";
  for (const absl::Status& status :
       {read_ply(path).status(), read_ply_header(path).status(),
        read_ply_in_box(path, Bounds3d(glm::dvec3(0), glm::dvec3(1))).status()}) {
    EXPECT_EQ(status.code(), absl::StatusCode::kNotFound) << status;
    EXPECT_EQ(ply_error_kind(status), PlyErrorKind::kIo);
    EXPECT_NE(std::string(status.message()).find(path.string()), std::string::npos);
  }
  EXPECT_EQ(ply_error_kind(read_ply(dir_).status()), PlyErrorKind::kIo);  // a directory
}

TEST_F(PlyTest, ForeignAndOkStatusesHaveNoKind) {
  EXPECT_EQ(ply_error_kind(absl::OkStatus()), std::nullopt);
  EXPECT_EQ(ply_error_kind(absl::InvalidArgumentError("x")), std::nullopt);
  EXPECT_EQ(to_string(PlyErrorKind::kIndexOutOfRange), "index_out_of_range");
}

// Small hand-made files for the errors that the shared bad files do not cover.
const std::string kAsciiVertexHeader =
    "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    "property float z\n";

struct BadText {
  std::string name;
  std::string ply;
  PlyErrorKind kind;
  std::string says;
};

TEST_F(PlyTest, MalformedInputGivesItsKind) {
  const std::string faces = "element face 1\nproperty list uchar int vertex_indices\nend_header\n";
  const std::string body = "0 0 0\n1 0 0\n0 1 0\n";
  const std::vector<BadText> cases = {
      {"bad token", kAsciiVertexHeader + faces + "0 0 0\n1 0x 0\n0 1 0\n3 0 1 2\n",
       PlyErrorKind::kBadValue, "line 11: '0x' is not a float (y of vertex 1)"},
      {"index too big for its type",
       "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
       "property float z\nelement face 1\nproperty list uchar uchar vertex_indices\nend_header\n" +
           body + "3 0 1 256\n",
       PlyErrorKind::kBadValue, "'256' is not a uchar"},
      {"ascii index out of range", kAsciiVertexHeader + faces + body + "3 0 1 3\n",
       PlyErrorKind::kIndexOutOfRange, "line 13: face 0 references vertex 3, but the file has 3"},
      {"ascii negative index", kAsciiVertexHeader + faces + body + "3 0 -1 2\n",
       PlyErrorKind::kNegativeIndex, "face 0 has a negative vertex index (-1)"},
      {"ascii truncated", kAsciiVertexHeader + faces + body + "3 0 1\n", PlyErrorKind::kTruncated,
       "the file ends inside face 0 of 1"},
      {"ascii truncated vertices", kAsciiVertexHeader + faces + "0 0 0\n1 0 0\n0.0000000 1.0000000\n",
       PlyErrorKind::kTruncated, "inside vertex 2 of 3"},
      {"ascii nan", kAsciiVertexHeader + faces + "0 0 0\n1 0 nan\n0 1 0\n3 0 1 2\n",
       PlyErrorKind::kNonFiniteCoordinate, "vertex 1 has a non-finite coordinate (z = nan)"},
      {"float indices", kAsciiVertexHeader + "element face 1\nproperty list uchar float vertex_indices\nend_header\n" + body + "3 0 1 2\n",
       PlyErrorKind::kHeaderSyntax, "holds floats"},
      {"float count", kAsciiVertexHeader + "element face 1\nproperty list float int vertex_indices\nend_header\n" + body + "3 0 1 2\n",
       PlyErrorKind::kHeaderSyntax, "line 8: 'float' is not an integer type name"},
      {"no faces", kAsciiVertexHeader + "end_header\n" + body, PlyErrorKind::kMissingFaces,
       "no face element"},
      {"face without indices", kAsciiVertexHeader + "element face 1\nproperty int material\nend_header\n" + body + "1\n",
       PlyErrorKind::kMissingFaces, "no face element"},
      {"no vertex element", "ply\nformat ascii 1.0\n" + faces, PlyErrorKind::kMissingVertexCoordinate,
       "no vertex element"},
      {"unknown format", "ply\nformat binary_middle_endian 1.0\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "unknown format 'binary_middle_endian'"},
      {"another version", "ply\nformat ascii 2.0\nend_header\n", PlyErrorKind::kHeaderSyntax,
       "line 2: format version '2.0' is not 1.0"},
      {"a version that is no number", "ply\nformat binary_little_endian one\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "format version 'one' is not 1.0"},
      {"no format", "ply\nelement vertex 0\nend_header\n", PlyErrorKind::kHeaderSyntax,
       "no format line"},
      {"unknown type", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float3 x\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "line 4: unknown type 'float3'"},
      {"property first", "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "a property before any element"},
      {"unknown keyword", "ply\nformat ascii 1.0\nelemnt vertex 1\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "unknown header keyword 'elemnt'"},
      {"bad count", "ply\nformat ascii 1.0\nelement vertex -3\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "line 3"},
      {"duplicate property", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n",
       PlyErrorKind::kHeaderSyntax, "a second property 'x'"},
      {"ply inside a word", "plyx\nformat ascii 1.0\n", PlyErrorKind::kNotPly, "not a PLY file"},
      {"end_header inside a comment",
       "ply\nformat ascii 1.0\ncomment no end_header here\n", PlyErrorKind::kHeaderUnterminated,
       "no end_header"},
  };
  for (const BadText& bad : cases) {
    SCOPED_TRACE(bad.name);
    const absl::StatusOr<Mesh> mesh = parse(bad.ply);
    ASSERT_FALSE(mesh.ok());
    EXPECT_EQ(ply_error_kind(mesh.status()), bad.kind) << mesh.status();
    EXPECT_NE(std::string(mesh.status().message()).find(bad.says), std::string::npos)
        << mesh.status();
    EXPECT_EQ(std::string(mesh.status().message()).rfind("test.ply: ", 0), 0u) << mesh.status();
  }
}

TEST_F(PlyTest, BinaryErrorsNameTheByte) {
  Layout layout;
  Polygons p = small_polygons(false);
  p.faces[2][3] = 6;  // the pentagon references vertex 6 of 6
  absl::StatusOr<Mesh> mesh = parse(emit(layout, p));
  ASSERT_FALSE(mesh.ok());
  EXPECT_EQ(ply_error_kind(mesh.status()), PlyErrorKind::kIndexOutOfRange);
  EXPECT_NE(std::string(mesh.status().message()).find(": face 2 references vertex 6, but the file has 6 vertices"),
            std::string::npos) << mesh.status();
  EXPECT_NE(std::string(mesh.status().message()).find("test.ply: byte "), std::string::npos);

  for (PlyFormat format : kFormats) {
    Polygons two = small_polygons(false);
    two.faces[1] = {1, 3};
    layout.format = format;
    mesh = parse(emit(layout, two));
    ASSERT_FALSE(mesh.ok());
    EXPECT_EQ(ply_error_kind(mesh.status()), PlyErrorKind::kFaceTooFewVertices);
    EXPECT_NE(std::string(mesh.status().message()).find("face 1 has 2 vertices"), std::string::npos)
        << mesh.status();
  }
}

TEST_F(PlyTest, EveryPrefixOfAFileFailsCleanly) {
  // Cutting a file anywhere gives an error, never a crash or a silently shorter mesh.
  for (PlyFormat format : kFormats) {
    Layout layout;
    layout.format = format;
    layout.extras = true;
    layout.vertex_list = true;
    const std::string full = emit(layout, small_polygons(false));
    ASSERT_TRUE(parse(full).ok());
    // Ascii may lose its trailing whitespace and still be whole.
    const std::size_t whole = format == PlyFormat::kAscii
                                  ? full.find_last_not_of(" \n") + 1
                                  : full.size();
    for (std::size_t n = 0; n < whole; ++n) {
      const absl::StatusOr<Mesh> mesh = parse(full.substr(0, n));
      EXPECT_FALSE(mesh.ok()) << format_name(format) << " prefix " << n;
      EXPECT_TRUE(ply_error_kind(mesh.status()).has_value()) << mesh.status();
    }
  }
}

TEST_F(PlyTest, CountsAreCheckedBeforeAllocating) {
  // 2^60 faces in a tiny binary file: refused before any allocation.
  const std::string binary =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nelement face 1152921504606846976\n"
      "property list uchar int vertex_indices\nend_header\n" + std::string(36 + 13, '\0');
  EXPECT_EQ(ply_error_kind(parse(binary).status()), PlyErrorKind::kCountTooLarge);
  // A count whose product with the record size overflows 64 bits.
  const std::string overflow =
      "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n"
      "property double x\nproperty double y\nproperty double z\nelement face 0\n"
      "property list uchar int vertex_indices\nend_header\n";
  EXPECT_EQ(ply_error_kind(parse(overflow).status()), PlyErrorKind::kCountTooLarge);
  // A first face that claims 2^30 vertices must not size the triangle reserve (found by fuzzing).
  std::string polygon =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
      "property float y\nproperty float z\nelement face 1\n"
      "property list int int vertex_indices\nend_header\n" + std::string(36, '\0');
  const std::int32_t claimed[4] = {1 << 30, 0, 1, 2};
  polygon.append(reinterpret_cast<const char*>(claimed), sizeof(claimed));
  const absl::Status cut = parse(polygon).status();
  EXPECT_EQ(ply_error_kind(cut), PlyErrorKind::kTruncated) << cut;
  const std::string ascii_polygon = kAsciiVertexHeader +
      "element face 1\nproperty list int int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
      "1073741824 0 1 2\n";
  EXPECT_EQ(ply_error_kind(parse(ascii_polygon).status()), PlyErrorKind::kTruncated);
  // An element without properties takes no bytes, so any count fits; skipping it is instant.
  const std::string empty_records =
      kAsciiVertexHeader + "element nothing 1152921504606846976\n"
      "element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
  const absl::StatusOr<Mesh> mesh = parse(empty_records);
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  EXPECT_EQ(mesh->triangle_count(), 1u);
}

// ------------------------------------------------------------------------------------------
// Read by box, visit, write

// The bunny with normals and colors, in `format`, with unknown properties and a list in the
// vertex records when `extras` (so the ascii and variable-record paths are both exercised).
fs::path attributed_bunny(const fs::path& dir, PlyFormat format, bool extras) {
  const absl::StatusOr<Mesh> bunny = read_ply(kScenes / "bunny.ply");
  EXPECT_TRUE(bunny.ok());
  Polygons p;
  p.positions = bunny->positions;
  for (std::size_t v = 0; v < bunny->vertex_count(); ++v) {
    p.normals.emplace_back(glm::normalize(glm::vec3(bunny->positions[v]) + 0.1f));
    p.colors.emplace_back(v % 256, (v * 7) % 256, (v * 13) % 256);
  }
  for (const glm::uvec3& t : bunny->triangles) p.faces.push_back({t.x, t.y, t.z});
  Layout layout;
  layout.format = format;
  layout.normals = true;
  layout.colors = true;
  layout.extras = extras;
  layout.vertex_list = extras;
  const fs::path path = dir / fmt::format("bunny_{}_{}.ply", format_name(format), extras);
  std::ofstream out(path, std::ios::binary);
  const std::string bytes = emit(layout, p);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  return path;
}

void expect_box_matches_brute_force(const fs::path& path, const Bounds3d& box) {
  const absl::StatusOr<Mesh> full = read_ply(path);
  ASSERT_TRUE(full.ok()) << full.status();
  std::vector<TriangleId> ids;
  std::set<std::uint32_t> used;
  for (std::size_t t = 0; t < full->triangle_count(); ++t) {
    const TriangleCorners c = corners(*full, t);
    if (triangle_overlaps_box(c.a, c.b, c.c, box)) {
      ids.push_back(static_cast<TriangleId>(t));
      for (int k = 0; k < 3; ++k) used.insert(full->triangles[t][k]);
    }
  }
  const absl::StatusOr<Mesh> part = read_ply_in_box(path, box);
  ASSERT_TRUE(part.ok()) << part.status();
  ASSERT_EQ(part->triangle_ids, ids);
  ASSERT_EQ(part->triangle_count(), ids.size());
  // Exactly the vertices used, in file order, with their attributes.
  ASSERT_EQ(part->vertex_count(), used.size());
  EXPECT_EQ(part->has_normals(), full->has_normals());
  EXPECT_EQ(part->has_colors(), full->has_colors());
  std::size_t local = 0;
  for (std::uint32_t v : used) {
    EXPECT_EQ(part->positions[local], full->positions[v]);
    if (full->has_normals()) {
      EXPECT_EQ(part->normals[local], full->normals[v]);
    }
    if (full->has_colors()) {
      EXPECT_EQ(part->colors[local], full->colors[v]);
    }
    ++local;
  }
  for (std::size_t i = 0; i < ids.size(); ++i) {
    const TriangleCorners expected = corners(*full, ids[i]);
    const TriangleCorners actual = corners(*part, i);
    EXPECT_EQ(actual.a, expected.a);
    EXPECT_EQ(actual.b, expected.b);
    EXPECT_EQ(actual.c, expected.c);
    EXPECT_EQ(part->id_of(i), ids[i]);
  }
}

std::vector<Bounds3d> test_boxes(const Mesh& mesh) {
  const Bounds3d b = mesh.bounds();
  const glm::dvec3 c = b.center();
  const glm::dvec3 e = b.extent();
  const glm::dvec3 slab(1e-3 * e.x, 0, 0);
  return {
      b,                                                        // everything
      Bounds3d(b.lo, glm::dvec3(c.x, c.y, b.hi.z)),             // a quarter
      Bounds3d(glm::dvec3(c.x, b.lo.y, b.lo.z) - slab, glm::dvec3(c.x, b.hi.y, b.hi.z) + slab),
      Bounds3d(c - 0.1 * e, c + 0.1 * e),                       // the inside: few or none
      Bounds3d(b.hi + 1.0, b.hi + 2.0),                         // outside: nothing
      Bounds3d(mesh.positions[100], mesh.positions[100]),       // one point: its fan
  };
}

TEST_F(PlyTest, ReadInBoxMatchesBruteForceOnTheBunny) {
  const fs::path bunny = kScenes / "bunny.ply";
  const absl::StatusOr<Mesh> mesh = read_ply(bunny);
  ASSERT_TRUE(mesh.ok());
  const std::vector<Bounds3d> boxes = test_boxes(*mesh);
  for (std::size_t i = 0; i < boxes.size(); ++i) {
    SCOPED_TRACE(i);
    expect_box_matches_brute_force(bunny, boxes[i]);
  }
  // The quarter box keeps a real share, and the point box keeps the fan around its vertex.
  EXPECT_GT(read_ply_in_box(bunny, boxes[1])->triangle_count(), 500u);
  EXPECT_GE(read_ply_in_box(bunny, boxes[5])->triangle_count(), 3u);
  EXPECT_EQ(read_ply_in_box(bunny, boxes[4])->triangle_count(), 0u);
}

TEST_F(PlyTest, ReadInBoxCarriesAttributesInEveryEncoding) {
  const absl::StatusOr<Mesh> mesh = read_ply(kScenes / "bunny.ply");
  ASSERT_TRUE(mesh.ok());
  const std::vector<Bounds3d> boxes = test_boxes(*mesh);
  for (PlyFormat format : kFormats) {
    for (bool extras : {false, true}) {
      SCOPED_TRACE(fmt::format("{} extras={}", format_name(format), extras));
      const fs::path path = attributed_bunny(dir_, format, extras);
      for (const Bounds3d& box : {boxes[1], boxes[2], boxes[5]}) {
        expect_box_matches_brute_force(path, box);
      }
    }
  }
}

TEST_F(PlyTest, ReadInBoxWithFacesBeforeVertices) {
  Layout layout;
  layout.faces_first = true;
  layout.extras = true;
  for (PlyFormat format : kFormats) {
    layout.format = format;
    const fs::path path = write_file("ff.ply", emit(layout, small_polygons(false)));
    expect_box_matches_brute_force(path, Bounds3d(glm::dvec3(-3), glm::dvec3(-1.5, 3, 20)));
  }
}

// A sheet of quads and triangle pairs over a jittered 160x160 grid, row by row: 38k faces, so
// several runs of the face index, each a band of rows.
Polygons sheet() {
  constexpr int kSide = 160;
  Polygons p;
  for (int y = 0; y < kSide; ++y) {
    for (int x = 0; x < kSide; ++x) {
      const double jitter = 0.01 * static_cast<double>((x * 7 + y * 13) % 10);
      p.positions.emplace_back(x + jitter, y - jitter, 0.1 * std::sin(0.3 * x + 0.2 * y));
      p.normals.emplace_back(0.0f, 0.0f, 1.0f);
      p.colors.emplace_back(x % 256, y % 256, (x * y) % 256);
    }
  }
  for (int y = 0; y + 1 < kSide; ++y) {
    for (int x = 0; x + 1 < kSide; ++x) {
      const std::int64_t v = y * kSide + x;
      if (y % 2 == 0) {
        p.faces.push_back({v, v + 1, v + kSide + 1, v + kSide});
      } else {
        p.faces.push_back({v, v + 1, v + kSide + 1});
        p.faces.push_back({v, v + kSide + 1, v + kSide});
      }
    }
  }
  return p;
}

absl::StatusOr<PlyFaceIndex> index_of(const fs::path& path) {
  PlyFaceIndex index;
  const absl::Status status = visit_ply_triangles(
      path, [](TriangleId, const glm::dvec3&, const glm::dvec3&, const glm::dvec3&) { return true; },
      &index);
  if (!status.ok()) return status;
  return index;
}

TEST_F(PlyTest, ReadInBoxByIndexIsTheWholeReadsPart) {
  const Polygons p = sheet();
  struct Case {
    std::string name;
    Layout layout;
    bool runs;  // whether the layout can be indexed
  };
  std::vector<Case> cases;
  Layout attributes;
  attributes.normals = attributes.colors = true;
  cases.push_back({"le with attributes", attributes, true});
  Layout be = attributes;
  be.format = PlyFormat::kBinaryBigEndian;
  be.position_type = "double";
  be.extras = true;  // other elements around, other face properties: the generic face path
  cases.push_back({"be double extras", be, true});
  Layout first;
  first.faces_first = true;
  first.index_type = "uint";
  cases.push_back({"faces first, uint", first, true});
  Layout wide_count;
  wide_count.count_type = "ushort";
  cases.push_back({"ushort counts", wide_count, true});
  Layout ascii;
  ascii.format = PlyFormat::kAscii;
  cases.push_back({"ascii", ascii, false});
  Layout lists;
  lists.vertex_list = true;
  cases.push_back({"vertex lists", lists, false});

  const Mesh whole = expected_mesh(attributes, p);
  std::vector<Bounds3d> boxes = test_boxes(whole);
  const Bounds3d b = whole.bounds();
  boxes.emplace_back(b.lo, glm::dvec3(b.hi.x, 0.3 * b.hi.y, b.hi.z));  // the first bands
  boxes.emplace_back(glm::dvec3(b.lo.x, 0.8 * b.hi.y, b.lo.z), b.hi);  // the last ones
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const fs::path path = write_file("sheet.ply", emit(c.layout, p));
    const absl::StatusOr<PlyFaceIndex> index = index_of(path);
    ASSERT_TRUE(index.ok()) << index.status();
    if (!c.runs) {
      EXPECT_TRUE(index->runs.empty());
    } else {
      ASSERT_GE(index->runs.size(), 2u);
      EXPECT_EQ(index->runs.front().first_face, 0u);
      EXPECT_EQ(index->file_bytes, fs::file_size(path));
      // The runs' boxes are bands: together the whole, each far less.
      Bounds3d all;
      for (const PlyFaceRun& run : index->runs) all.extend(run.box);
      EXPECT_EQ(all, expected_mesh(c.layout, p).bounds());
      EXPECT_LT(index->runs.front().box.hi.y, 0.75 * b.hi.y);
    }
    for (std::size_t i = 0; i < boxes.size(); ++i) {
      SCOPED_TRACE(i);
      PlyRunsRead runs_read{.read = 99, .of = 99};
      const absl::StatusOr<Mesh> by_index = read_ply_in_box(path, boxes[i], &*index, &runs_read);
      const absl::StatusOr<Mesh> by_scan = read_ply_in_box(path, boxes[i]);
      ASSERT_TRUE(by_index.ok()) << by_index.status();
      ASSERT_TRUE(by_scan.ok()) << by_scan.status();
      expect_same_mesh(*by_index, *by_scan);
      EXPECT_EQ(runs_read.of, index->runs.size());  // 0 of 0 where it read the whole file
      EXPECT_LE(runs_read.read, runs_read.of);
    }
    if (c.runs) {
      // The first bands' box meets some runs, not all; the box outside the scene meets none.
      PlyRunsRead bands, outside;
      ASSERT_TRUE(read_ply_in_box(path, boxes[boxes.size() - 2], &*index, &bands).ok());
      EXPECT_GT(bands.read, 0u);
      EXPECT_LT(bands.read, bands.of);
      ASSERT_TRUE(read_ply_in_box(path, boxes[4], &*index, &outside).ok());
      EXPECT_EQ(outside.read, 0u);
    }
    EXPECT_GT(read_ply_in_box(path, boxes.back(), &*index)->triangle_count(), 1000u);
  }
}

// The read by index parses only the runs that meet its box: a face broken after the index was
// made fails the reads that reach it, and only those. An index of another file is not used.
TEST_F(PlyTest, ReadInBoxByIndexParsesOnlyItsRuns) {
  const fs::path path = write_file("sheet.ply", emit(Layout{}, sheet()));
  const absl::StatusOr<PlyFaceIndex> index = index_of(path);
  ASSERT_TRUE(index.ok()) << index.status();
  ASSERT_GE(index->runs.size(), 2u);
  const Bounds3d first_run = index->runs.front().box;
  const absl::StatusOr<Mesh> before = read_ply_in_box(path, first_run, &*index);
  ASSERT_TRUE(before.ok());

  // The last run's first face (uchar 3 or 4, then int indices) names a vertex past the end.
  const std::uint64_t vertices = sheet().positions.size();
  {
    std::fstream file(path, std::ios::in | std::ios::out | std::ios::binary);
    file.seekp(static_cast<std::streamoff>(index->runs.back().offset + 1));
    const std::int32_t bad = static_cast<std::int32_t>(vertices + 5);
    file.write(reinterpret_cast<const char*>(&bad), sizeof(bad));
  }
  const Bounds3d last_run = index->runs.back().box;
  ASSERT_FALSE(last_run.overlaps(first_run));
  const absl::StatusOr<Mesh> after = read_ply_in_box(path, first_run, &*index);
  ASSERT_TRUE(after.ok()) << after.status();
  expect_same_mesh(*after, *before);
  EXPECT_EQ(ply_error_kind(read_ply_in_box(path, last_run, &*index).status()),
            PlyErrorKind::kIndexOutOfRange);
  EXPECT_EQ(ply_error_kind(read_ply_in_box(path, first_run).status()),
            PlyErrorKind::kIndexOutOfRange);

  PlyFaceIndex other = *index;
  other.file_bytes += 1;
  EXPECT_EQ(ply_error_kind(read_ply_in_box(path, first_run, &other).status()),
            PlyErrorKind::kIndexOutOfRange);
  other = *index;
  other.runs.back().first_face = other.runs.front().first_face;  // out of order
  EXPECT_EQ(ply_error_kind(read_ply_in_box(path, first_run, &other).status()),
            PlyErrorKind::kIndexOutOfRange);
}

TEST_F(PlyTest, VisitMatchesReadPly) {
  for (const fs::path& path :
       {kScenes / "bunny.ply", kScenes / "hard/cube_ascii.ply", kScenes / "hard/cube_be_double.ply",
        attributed_bunny(dir_, PlyFormat::kAscii, true)}) {
    SCOPED_TRACE(path.string());
    const absl::StatusOr<Mesh> mesh = read_ply(path);
    ASSERT_TRUE(mesh.ok());
    std::size_t next = 0;
    const absl::Status status = visit_ply_triangles(
        path, [&](TriangleId id, const glm::dvec3& a, const glm::dvec3& b, const glm::dvec3& c) {
          EXPECT_EQ(id, next);
          const TriangleCorners expected = corners(*mesh, id);
          EXPECT_EQ(a, expected.a);
          EXPECT_EQ(b, expected.b);
          EXPECT_EQ(c, expected.c);
          ++next;
          return true;
        });
    EXPECT_TRUE(status.ok()) << status;
    EXPECT_EQ(next, mesh->triangle_count());
  }
}

TEST_F(PlyTest, VisitStopsWhenAsked) {
  int calls = 0;
  const absl::Status status = visit_ply_triangles(
      kScenes / "bunny.ply",
      [&](TriangleId, const glm::dvec3&, const glm::dvec3&, const glm::dvec3&) {
        return ++calls < 10;
      });
  EXPECT_TRUE(status.ok()) << status;
  EXPECT_EQ(calls, 10);
}

TEST_F(PlyTest, VisitWithFacesBeforeVertices) {
  Layout layout;
  layout.faces_first = true;
  const Polygons p = small_polygons(false);
  for (PlyFormat format : kFormats) {
    layout.format = format;
    const fs::path path = write_file("ff.ply", emit(layout, p));
    const Mesh expected = expected_mesh(layout, p);
    std::vector<TriangleId> ids;
    ASSERT_TRUE(visit_ply_triangles(path, [&](TriangleId id, const glm::dvec3& a,
                                              const glm::dvec3&, const glm::dvec3&) {
                  EXPECT_EQ(a, expected.positions[expected.triangles[id].x]);
                  ids.push_back(id);
                  return true;
                }).ok());
    EXPECT_EQ(ids, (std::vector<TriangleId>{0, 1, 2, 3, 4, 5}));
  }
}

TEST_F(PlyTest, WriteThenReadIsIdentity) {
  const absl::StatusOr<Mesh> bunny = read_ply(kScenes / "bunny.ply");
  ASSERT_TRUE(bunny.ok());
  const fs::path path = dir_ / "out.ply";
  ASSERT_TRUE(write_ply(path, *bunny).ok());
  absl::StatusOr<Mesh> back = read_ply(path);
  ASSERT_TRUE(back.ok()) << back.status();
  expect_same_mesh(*back, *bunny);

  // Doubles stay exact; normals and colors come back.
  absl::StatusOr<Mesh> far = read_ply(kScenes / "hard/bunny_far_double.ply");
  ASSERT_TRUE(far.ok());
  for (std::size_t v = 0; v < far->vertex_count(); ++v) {
    far->normals.emplace_back(0.25f, static_cast<float>(v) * 1e-3f, -1.0f);
    far->colors.emplace_back(v % 256, 3, 255);
  }
  ASSERT_TRUE(write_ply(path, *far, {PlyPositionType::kDouble}).ok());
  back = read_ply(path);
  ASSERT_TRUE(back.ok()) << back.status();
  expect_same_mesh(*back, *far);
  const absl::StatusOr<PlyHeaderInfo> info = read_ply_header(path);
  ASSERT_TRUE(info.ok());
  EXPECT_TRUE(info->double_positions);
  EXPECT_TRUE(info->has_normals && info->has_colors);

  // Float output rounds to float, as the file type says.
  ASSERT_TRUE(write_ply(path, *far).ok());
  back = read_ply(path);
  ASSERT_TRUE(back.ok());
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(back->positions[5][k], static_cast<double>(static_cast<float>(far->positions[5][k])));
  }
  EXPECT_NE(back->positions, far->positions);

  // A part is written in its own order, without its ids.
  const absl::StatusOr<Mesh> part =
      read_ply_in_box(kScenes / "bunny.ply", test_boxes(*bunny)[1]);
  ASSERT_TRUE(part.ok());
  ASSERT_TRUE(write_ply(path, *part).ok());
  back = read_ply(path);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->positions, part->positions);
  EXPECT_EQ(back->triangles, part->triangles);
  EXPECT_TRUE(back->triangle_ids.empty());

  // An empty mesh is a valid file.
  ASSERT_TRUE(write_ply(path, Mesh{}).ok());
  back = read_ply(path);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->vertex_count(), 0u);
  EXPECT_EQ(back->triangle_count(), 0u);
}

TEST_F(PlyTest, WriteErrors) {
  const Mesh cube = *read_ply(kScenes / "hard/cube.ply");
  const fs::path path = dir_ / "missing_dir/out.ply";
  const absl::Status status = write_ply(path, cube);
  EXPECT_EQ(ply_error_kind(status), PlyErrorKind::kIo);
  EXPECT_EQ(status.code(), absl::StatusCode::kNotFound);
  EXPECT_NE(std::string(status.message()).find(path.string()), std::string::npos) << status;

  // A write that fails after the data went out (renaming onto a directory) leaves neither the
  // target changed nor a partial file behind.
  const fs::path occupied = dir_ / "occupied.ply";
  fs::create_directory(occupied);
  const absl::Status onto_directory = write_ply(occupied, cube);
  EXPECT_EQ(ply_error_kind(onto_directory), PlyErrorKind::kIo) << onto_directory;
  EXPECT_TRUE(fs::is_directory(occupied));
  EXPECT_FALSE(fs::exists(dir_ / "occupied.ply.partial"));

  Mesh broken = cube;
  broken.triangles[3].y = 8;
  EXPECT_EQ(write_ply(dir_ / "b.ply", broken).code(), absl::StatusCode::kInvalidArgument);
  broken = cube;
  broken.normals.resize(3);
  EXPECT_EQ(write_ply(dir_ / "b.ply", broken).code(), absl::StatusCode::kInvalidArgument);
}

// The streaming writer holds its counts to the header: too few records is FAILED_PRECONDITION,
// one too many or a bad index INVALID_ARGUMENT, and neither leaves a file (nor does a writer
// dropped before finish()).
TEST_F(PlyTest, StreamWriterKeepsToItsCountsAndLeavesNothingOnFailure) {
  const fs::path path = dir_ / "stream.ply";
  const std::vector<glm::dvec3> kTriangle = {{0, 0, 1}, {1, 0, 1}, {2, 0, 1}};
  {
    auto writer = PlyStreamWriter::create(path, {3, 1});
    ASSERT_TRUE(writer.ok()) << writer.status();
    ASSERT_TRUE((*writer)->add_vertices(kTriangle).ok());
    const glm::dvec3 extra(0.0);
    EXPECT_EQ((*writer)->add_vertices({&extra, 1}).code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ((*writer)->finish().code(), absl::StatusCode::kFailedPrecondition);
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_FALSE(fs::exists(dir_ / "stream.ply.partial"));
  {
    auto writer = PlyStreamWriter::create(path, {3, 1});
    ASSERT_TRUE(writer.ok());
    ASSERT_TRUE((*writer)->add_vertices(kTriangle).ok());
    const glm::uvec3 bad(0, 1, 3);
    EXPECT_EQ((*writer)->add_faces({&bad, 1}).code(), absl::StatusCode::kInvalidArgument);
  }
  EXPECT_FALSE(fs::exists(path));
  {
    auto writer = PlyStreamWriter::create(path, {3, 1});
    ASSERT_TRUE(writer.ok());
    ASSERT_TRUE((*writer)->add_vertices({kTriangle.data(), 1}).ok());  // dropped before finish()
  }
  EXPECT_FALSE(fs::exists(path));
  EXPECT_FALSE(fs::exists(dir_ / "stream.ply.partial"));
  EXPECT_EQ(PlyStreamWriter::create(path, {std::uint64_t{1} << 31, 1}).status().code(),
            absl::StatusCode::kInvalidArgument);
  // Complete, it reads back as written.
  auto writer = PlyStreamWriter::create(path, {3, 1});
  ASSERT_TRUE(writer.ok());
  ASSERT_TRUE((*writer)->add_vertices(kTriangle).ok());
  const glm::uvec3 face(0, 1, 2);
  ASSERT_TRUE((*writer)->add_faces({&face, 1}).ok());
  ASSERT_TRUE((*writer)->finish().ok());
  const absl::StatusOr<Mesh> read = read_ply(path);
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->triangle_count(), 1u);
  EXPECT_EQ(read->positions[2], glm::dvec3(2, 0, 1));
}

}  // namespace
}  // namespace shardcast::scene
