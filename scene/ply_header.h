#pragma once
// Private to the PLY reader (scene/ply_reader.cpp): the scalar types of the format, the header
// as parsed, and its parser. Every count the header declares is checked against the bytes the
// file holds before the body readers (scene/ply_binary_body.h, scene/ply_ascii_body.h) allocate
// anything by it.

#include <algorithm>
#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "scene/mesh.h"
#include "scene/ply.h"

namespace shardcast::scene::ply_detail {

// The largest triangle count a file may fan into: ids are 32-bit and 0xFFFFFFFF means "miss".
inline constexpr std::uint64_t kMaxTriangles = kNoTriangle;

// ------------------------------------------------------------------------------------------
// Scalar types

enum class Scalar : std::uint8_t {
  kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64
};

constexpr std::size_t size_of(Scalar type) {
  switch (type) {
    case Scalar::kInt8:
    case Scalar::kUint8: return 1;
    case Scalar::kInt16:
    case Scalar::kUint16: return 2;
    case Scalar::kInt32:
    case Scalar::kUint32:
    case Scalar::kFloat32: return 4;
    case Scalar::kFloat64: return 8;
  }
  return 0;
}

constexpr bool is_integer(Scalar type) {
  return type != Scalar::kFloat32 && type != Scalar::kFloat64;
}

inline std::optional<Scalar> scalar_from_name(std::string_view name) {
  struct Entry {
    std::string_view name;
    Scalar type;
  };
  static constexpr std::array<Entry, 16> kNames{{
      {"char", Scalar::kInt8},     {"int8", Scalar::kInt8},       {"uchar", Scalar::kUint8},
      {"uint8", Scalar::kUint8},   {"short", Scalar::kInt16},     {"int16", Scalar::kInt16},
      {"ushort", Scalar::kUint16}, {"uint16", Scalar::kUint16},   {"int", Scalar::kInt32},
      {"int32", Scalar::kInt32},   {"uint", Scalar::kUint32},     {"uint32", Scalar::kUint32},
      {"float", Scalar::kFloat32}, {"float32", Scalar::kFloat32}, {"double", Scalar::kFloat64},
      {"float64", Scalar::kFloat64},
  }};
  for (const Entry& entry : kNames) {
    if (entry.name == name) return entry.type;
  }
  return std::nullopt;
}

// The range an integer type holds, for ascii values (a binary value is in range by construction).
constexpr std::pair<std::int64_t, std::int64_t> integer_range(Scalar type) {
  switch (type) {
    case Scalar::kInt8: return {INT8_MIN, INT8_MAX};
    case Scalar::kUint8: return {0, UINT8_MAX};
    case Scalar::kInt16: return {INT16_MIN, INT16_MAX};
    case Scalar::kUint16: return {0, UINT16_MAX};
    case Scalar::kInt32: return {INT32_MIN, INT32_MAX};
    case Scalar::kUint32: return {0, UINT32_MAX};
    default: return {0, 0};
  }
}

template <std::size_t N>
using Bits = std::conditional_t<N == 1, std::uint8_t,
                                std::conditional_t<N == 2, std::uint16_t,
                                                   std::conditional_t<N == 4, std::uint32_t,
                                                                      std::uint64_t>>>;

template <typename U>
U byte_swap(U u) {
  if constexpr (sizeof(U) == 1) {
    return u;
  } else if constexpr (sizeof(U) == 2) {
    return __builtin_bswap16(u);
  } else if constexpr (sizeof(U) == 4) {
    return __builtin_bswap32(u);
  } else {
    return __builtin_bswap64(u);
  }
}

// A value of type T at p, which need not be aligned; kSwap when the file's byte order is not
// the machine's.
template <typename T, bool kSwap>
T load(const std::byte* p) {
  Bits<sizeof(T)> bits;
  std::memcpy(&bits, p, sizeof bits);
  if constexpr (kSwap) bits = byte_swap(bits);
  return std::bit_cast<T>(bits);
}

template <bool kSwap>
double load_as_double(Scalar type, const std::byte* p) {
  switch (type) {
    case Scalar::kInt8: return load<std::int8_t, kSwap>(p);
    case Scalar::kUint8: return load<std::uint8_t, kSwap>(p);
    case Scalar::kInt16: return load<std::int16_t, kSwap>(p);
    case Scalar::kUint16: return load<std::uint16_t, kSwap>(p);
    case Scalar::kInt32: return load<std::int32_t, kSwap>(p);
    case Scalar::kUint32: return load<std::uint32_t, kSwap>(p);
    case Scalar::kFloat32: return load<float, kSwap>(p);
    case Scalar::kFloat64: return load<double, kSwap>(p);
  }
  return 0.0;
}

// Only for integer types (list counts and indices; the header rejects float ones).
template <bool kSwap>
std::int64_t load_as_integer(Scalar type, const std::byte* p) {
  switch (type) {
    case Scalar::kInt8: return load<std::int8_t, kSwap>(p);
    case Scalar::kUint8: return load<std::uint8_t, kSwap>(p);
    case Scalar::kInt16: return load<std::int16_t, kSwap>(p);
    case Scalar::kUint16: return load<std::uint16_t, kSwap>(p);
    case Scalar::kInt32: return load<std::int32_t, kSwap>(p);
    case Scalar::kUint32: return load<std::uint32_t, kSwap>(p);
    default: return 0;
  }
}

inline double load_as_double(Scalar type, const std::byte* p, bool swap) {
  return swap ? load_as_double<true>(type, p) : load_as_double<false>(type, p);
}
inline std::int64_t load_as_integer(Scalar type, const std::byte* p, bool swap) {
  return swap ? load_as_integer<true>(type, p) : load_as_integer<false>(type, p);
}

// ------------------------------------------------------------------------------------------
// The header

// What a property means to the mesh; everything else is validated and skipped.
enum class Role : std::uint8_t {
  kSkip,
  kX, kY, kZ,
  kNx, kNy, kNz,
  kRed, kGreen, kBlue,
  kFaceIndices,
};
inline constexpr int kVertexRoles = 10;  // kSkip..kBlue, the roles a vertex property can have

struct Property {
  std::string name;
  Scalar type = Scalar::kFloat32;     // the value's type; for a list, the items' type
  std::optional<Scalar> count_type;   // set for a list property
  Role role = Role::kSkip;
  bool is_list() const { return count_type.has_value(); }
};

struct Element {
  std::string name;
  std::uint64_t count = 0;
  std::vector<Property> properties;
  bool has_lists() const {
    return std::any_of(properties.begin(), properties.end(),
                       [](const Property& p) { return p.is_list(); });
  }
  // The bytes of one binary record without lists (its stride).
  std::size_t fixed_size() const {
    std::size_t size = 0;
    for (const Property& p : properties) size += size_of(p.type);
    return size;
  }
};

struct Header {
  PlyFormat format = PlyFormat::kAscii;
  std::vector<Element> elements;
  std::size_t body_offset = 0;
  std::uint64_t body_line = 0;  // the line the body starts on (ascii error messages)
  std::size_t vertex_element = 0;
  std::size_t face_element = 0;
  bool has_normals = false;
  bool has_colors = false;
  bool double_positions = false;

  const Element& vertices() const { return elements[vertex_element]; }
  const Element& faces() const { return elements[face_element]; }
};

// Overflow-safe a * b <= limit.
inline bool product_fits(std::uint64_t a, std::uint64_t b, std::uint64_t limit) {
  std::uint64_t product = 0;
  return !__builtin_mul_overflow(a, b, &product) && product <= limit;
}

// The header of the PLY held in `bytes` (`name` stands for the file in messages): its format
// line (version 1.0, the only one), elements and properties, the roles of the properties the
// mesh keeps, and the counts checked against the body's size. Errors name the line and carry
// their PlyErrorKind (scene/ply_format.h).
absl::StatusOr<Header> parse_header(std::span<const std::byte> bytes, std::string_view name);

}  // namespace shardcast::scene::ply_detail
