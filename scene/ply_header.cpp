#include "scene/ply_header.h"

#include <charconv>

#include <fmt/format.h>

#include "scene/ply_format.h"

namespace shardcast::scene::ply_detail {
namespace {

bool is_blank(char c) { return c == ' ' || c == '\t' || c == '\r'; }

std::string_view trim_right(std::string_view s) {
  while (!s.empty() && is_blank(s.back())) s.remove_suffix(1);
  return s;
}

void split_words(std::string_view line, std::vector<std::string_view>& words) {
  words.clear();
  std::size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_blank(line[i])) ++i;
    const std::size_t start = i;
    while (i < line.size() && !is_blank(line[i])) ++i;
    if (i > start) words.push_back(line.substr(start, i - start));
  }
}

template <typename T>
bool parse_whole(std::string_view text, T& value) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), value);
  return ec == std::errc() && end == text.data() + text.size();
}

class HeaderParser {
 public:
  HeaderParser(std::span<const std::byte> bytes, std::string_view name)
      : text_(reinterpret_cast<const char*>(bytes.data()), bytes.size()), name_(name) {}

  absl::StatusOr<Header> parse() {
    if (!(text_.starts_with("ply\n") || text_.starts_with("ply\r\n"))) {
      return ply_error(PlyErrorKind::kNotPly,
                       fmt::format("{}: not a PLY file (it does not start with a 'ply' line)",
                                   name_));
    }
    // The end is found before any line is read: a body after a missing end_header would
    // otherwise be reported as header syntax, which is not what is wrong.
    const std::optional<std::size_t> header_end = find_end_header();
    if (!header_end) {
      return ply_error(PlyErrorKind::kHeaderUnterminated,
                       fmt::format("{}: the header has no end_header line", name_));
    }
    header_.body_offset = std::min(*header_end, text_.size());
    if (absl::Status status = parse_lines(); !status.ok()) return status;
    if (absl::Status status = resolve_layout(); !status.ok()) return status;
    if (absl::Status status = check_counts(); !status.ok()) return status;
    return std::move(header_);
  }

 private:
  // The offset just past the "end_header" line, which must start a line.
  std::optional<std::size_t> find_end_header() const {
    constexpr std::string_view kEnd = "\nend_header";
    for (std::size_t at = text_.find(kEnd); at != std::string_view::npos;
         at = text_.find(kEnd, at + 1)) {
      std::size_t i = at + kEnd.size();
      while (i < text_.size() && is_blank(text_[i])) ++i;
      if (i == text_.size()) return i;
      if (text_[i] == '\n') return i + 1;
    }
    return std::nullopt;
  }

  absl::Status syntax(std::uint64_t line, std::string_view what) const {
    return ply_error(PlyErrorKind::kHeaderSyntax,
                     fmt::format("{}: line {}: {}", name_, line, what));
  }

  absl::Status parse_lines() {
    const std::string_view header = text_.substr(0, header_.body_offset);
    std::vector<std::string_view> words;
    bool have_format = false;
    std::uint64_t line_number = 0;
    std::size_t at = 0;
    while (at < header.size()) {
      std::size_t eol = header.find('\n', at);
      if (eol == std::string_view::npos) eol = header.size();
      const std::string_view line = trim_right(header.substr(at, eol - at));
      at = eol + 1;
      ++line_number;
      if (line_number == 1 || line.empty()) continue;  // "ply"; blank lines mean nothing
      split_words(line, words);
      const std::string_view keyword = words[0];
      if (keyword == "comment" || keyword == "obj_info") continue;
      if (keyword == "end_header" && words.size() == 1) break;
      if (keyword == "format") {
        if (have_format) return syntax(line_number, "a second format line");
        if (words.size() != 3) return syntax(line_number, "expected 'format <type> 1.0'");
        // 1.0 is the only version of the format; a file of another is not read as if it were.
        double version = 0.0;
        if (!parse_whole(words[2], version) || version != 1.0) {
          return syntax(line_number, fmt::format("format version '{}' is not 1.0, the only PLY "
                                                 "version",
                                                 words[2]));
        }
        if (words[1] == "ascii") {
          header_.format = PlyFormat::kAscii;
        } else if (words[1] == "binary_little_endian") {
          header_.format = PlyFormat::kBinaryLittleEndian;
        } else if (words[1] == "binary_big_endian") {
          header_.format = PlyFormat::kBinaryBigEndian;
        } else {
          return syntax(line_number, fmt::format("unknown format '{}'", words[1]));
        }
        have_format = true;
      } else if (keyword == "element") {
        std::uint64_t count = 0;
        if (words.size() != 3 || !parse_whole(words[2], count)) {
          return syntax(line_number, "expected 'element <name> <count>'");
        }
        for (const Element& e : header_.elements) {
          if (e.name == words[1]) {
            return syntax(line_number, fmt::format("a second element '{}'", words[1]));
          }
        }
        header_.elements.push_back({std::string(words[1]), count, {}});
      } else if (keyword == "property") {
        if (absl::Status status = parse_property(line_number, words); !status.ok()) return status;
      } else {
        return syntax(line_number, fmt::format("unknown header keyword '{}'", keyword));
      }
    }
    header_.body_line = line_number + 1;
    if (!have_format) return syntax(line_number, "the header has no format line");
    return absl::OkStatus();
  }

  absl::Status parse_property(std::uint64_t line_number,
                              const std::vector<std::string_view>& words) {
    if (header_.elements.empty()) return syntax(line_number, "a property before any element");
    Property property;
    if (words.size() >= 2 && words[1] == "list") {
      if (words.size() != 5) {
        return syntax(line_number, "expected 'property list <count type> <item type> <name>'");
      }
      const std::optional<Scalar> count_type = scalar_from_name(words[2]);
      const std::optional<Scalar> item_type = scalar_from_name(words[3]);
      if (!count_type || !is_integer(*count_type)) {
        return syntax(line_number, fmt::format("'{}' is not an integer type name", words[2]));
      }
      if (!item_type) return syntax(line_number, fmt::format("unknown type '{}'", words[3]));
      property.count_type = count_type;
      property.type = *item_type;
      property.name = std::string(words[4]);
    } else {
      if (words.size() != 3) return syntax(line_number, "expected 'property <type> <name>'");
      const std::optional<Scalar> type = scalar_from_name(words[1]);
      if (!type) return syntax(line_number, fmt::format("unknown type '{}'", words[1]));
      property.type = *type;
      property.name = std::string(words[2]);
    }
    Element& element = header_.elements.back();
    for (const Property& p : element.properties) {
      if (p.name == property.name) {
        return syntax(line_number, fmt::format("a second property '{}' in element '{}'",
                                               property.name, element.name));
      }
    }
    element.properties.push_back(std::move(property));
    return absl::OkStatus();
  }

  static Property* find(Element& element, std::string_view name) {
    for (Property& p : element.properties) {
      if (p.name == name) return &p;
    }
    return nullptr;
  }

  // Gives a group (x,y,z or nx,ny,nz or red,green,blue) its roles when all three are scalars.
  static bool assign_group(Element& element, const std::array<std::string_view, 3>& names,
                           Role first_role) {
    std::array<Property*, 3> group{};
    for (int k = 0; k < 3; ++k) {
      group[k] = find(element, names[k]);
      if (group[k] == nullptr || group[k]->is_list()) return false;
    }
    for (int k = 0; k < 3; ++k) {
      group[k]->role = static_cast<Role>(static_cast<int>(first_role) + k);
    }
    return true;
  }

  std::optional<std::size_t> element_index(std::string_view name) const {
    for (std::size_t e = 0; e < header_.elements.size(); ++e) {
      if (header_.elements[e].name == name) return e;
    }
    return std::nullopt;
  }

  absl::Status resolve_layout() {
    const std::optional<std::size_t> vertex = element_index("vertex");
    if (!vertex) {
      return ply_error(PlyErrorKind::kMissingVertexCoordinate,
                       fmt::format("{}: the header has no vertex element", name_));
    }
    header_.vertex_element = *vertex;
    Element& vertices = header_.elements[*vertex];
    for (std::string_view axis : {"x", "y", "z"}) {
      const Property* p = find(vertices, axis);
      if (p == nullptr || p->is_list()) {
        return ply_error(PlyErrorKind::kMissingVertexCoordinate,
                         fmt::format("{}: the vertex element has no scalar property {}", name_,
                                     axis));
      }
      if (p->type == Scalar::kFloat64 || p->type == Scalar::kInt32 || p->type == Scalar::kUint32) {
        header_.double_positions = true;
      }
    }
    assign_group(vertices, {"x", "y", "z"}, Role::kX);
    header_.has_normals = assign_group(vertices, {"nx", "ny", "nz"}, Role::kNx);
    header_.has_colors = assign_group(vertices, {"red", "green", "blue"}, Role::kRed);

    const std::optional<std::size_t> face = element_index("face");
    Property* indices = nullptr;
    if (face) {
      Element& faces = header_.elements[*face];
      indices = find(faces, "vertex_indices");
      if (indices == nullptr || !indices->is_list()) indices = find(faces, "vertex_index");
    }
    if (indices == nullptr || !indices->is_list()) {
      return ply_error(PlyErrorKind::kMissingFaces,
                       fmt::format("{}: the header has no face element with a vertex_indices "
                                   "or vertex_index list",
                                   name_));
    }
    if (!is_integer(indices->type)) {
      return ply_error(PlyErrorKind::kHeaderSyntax,
                       fmt::format("{}: face property {} holds floats, not integer indices",
                                   name_, indices->name));
    }
    indices->role = Role::kFaceIndices;
    header_.face_element = *face;
    return absl::OkStatus();
  }

  // Refuses, before anything is allocated, an element whose records cannot fit in the body
  // even at their smallest: binary, each scalar at its size and each list at its count with
  // no items (3 for a face's index list, which needs 3); ascii, 2 bytes (a digit and a
  // separator) a value. A count that fits alone but not after the elements before it is
  // reported as truncation when the body runs out, at the byte where it does.
  absl::Status check_counts() const {
    const std::uint64_t body_bytes = text_.size() - header_.body_offset;
    const bool ascii = header_.format == PlyFormat::kAscii;
    for (const Element& element : header_.elements) {
      std::uint64_t min_record = 0;
      for (const Property& p : element.properties) {
        const std::uint64_t min_items = p.role == Role::kFaceIndices ? 3 : 0;
        if (ascii) {
          min_record += p.is_list() ? 2 * (1 + min_items) : 2;
        } else {
          min_record += p.is_list() ? size_of(*p.count_type) + min_items * size_of(p.type)
                                    : size_of(p.type);
        }
      }
      // The last ascii value needs no separator after it.
      const std::uint64_t limit = ascii ? body_bytes + 1 : body_bytes;
      if (!product_fits(element.count, min_record, limit)) {
        return ply_error(PlyErrorKind::kCountTooLarge,
                         fmt::format("{}: the header declares {} {} elements of at least {} "
                                     "bytes each, but the body holds only {} bytes",
                                     name_, element.count, element.name, min_record, body_bytes));
      }
    }
    if (header_.faces().count > kMaxTriangles) {
      return ply_error(PlyErrorKind::kTooManyTriangles,
                       fmt::format("{}: {} faces make more than 2^32 - 1 triangles", name_,
                                   header_.faces().count));
    }
    return absl::OkStatus();
  }

  std::string_view text_;
  std::string_view name_;
  Header header_;
};

}  // namespace

absl::StatusOr<Header> parse_header(std::span<const std::byte> bytes, std::string_view name) {
  return HeaderParser(bytes, name).parse();
}

}  // namespace shardcast::scene::ply_detail
