#include "scene/ply.h"

#include <fcntl.h>
#include <unistd.h>

#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <span>
#include <utility>
#include <vector>

#include <fmt/format.h>

#include "scene/ply_format.h"

namespace shardcast::scene {
namespace {

using ply_detail::io_error;

// Collects records and hands them to write(2) a few MiB at a time: one syscall per buffer, not
// per vertex, which is what makes multi-million-triangle scenes quick to write.
class BufferedFile {
 public:
  static constexpr std::size_t kBufferBytes = std::size_t{4} << 20;
  // A vertex of double x,y,z, float normals and uchar colors is 39 bytes; a face 13.
  static constexpr std::size_t kMaxRecordBytes = 64;

  explicit BufferedFile(std::string name) : name_(std::move(name)), buffer_(kBufferBytes) {}
  BufferedFile(const BufferedFile&) = delete;
  BufferedFile& operator=(const BufferedFile&) = delete;
  ~BufferedFile() {
    if (fd_ >= 0) ::close(fd_);
  }

  absl::Status open(const std::filesystem::path& path) {
    fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd_ < 0) return io_error(errno, fmt::format("{}: cannot create", name_));
    return absl::OkStatus();
  }

  // Room for a record is made by flush_if_full between records; a header may be larger.
  void append(const void* data, std::size_t size) {
    if (used_ + size > buffer_.size()) buffer_.resize(used_ + size);
    std::memcpy(buffer_.data() + used_, data, size);
    used_ += size;
  }
  // Stores little-endian, whatever the machine's order.
  template <typename T>
  void append_le(T value) {
    if constexpr (std::endian::native == std::endian::big && sizeof(T) > 1) {
      char bytes[sizeof(T)];
      std::memcpy(bytes, &value, sizeof(T));
      for (std::size_t i = 0; i < sizeof(T) / 2; ++i) std::swap(bytes[i], bytes[sizeof(T) - 1 - i]);
      append(bytes, sizeof(T));
    } else {
      append(&value, sizeof(T));
    }
  }

  // Flushes when the buffer is nearly full; call between records.
  absl::Status flush_if_full() {
    return used_ + kMaxRecordBytes > buffer_.size() ? flush() : absl::OkStatus();
  }

  absl::Status flush() {
    std::size_t done = 0;
    while (done < used_) {
      const ssize_t n = ::write(fd_, buffer_.data() + done, used_ - done);
      if (n < 0) {
        if (errno == EINTR) continue;
        return io_error(errno, fmt::format("{}: cannot write", name_));
      }
      done += static_cast<std::size_t>(n);
    }
    used_ = 0;
    return absl::OkStatus();
  }

  absl::Status close() {
    if (absl::Status status = flush(); !status.ok()) return status;
    const int fd = std::exchange(fd_, -1);
    // close() is where some file systems report a failed write (NFS, a full quota).
    if (::close(fd) != 0) return io_error(errno, fmt::format("{}: cannot close", name_));
    return absl::OkStatus();
  }

 private:
  std::string name_;
  int fd_ = -1;
  std::vector<char> buffer_;
  std::size_t used_ = 0;
};

// The mesh must be one that a reader could have made: attributes per vertex (the writer checks
// the indices and the counts).
absl::Status check_mesh(const Mesh& mesh, const std::string& name) {
  const std::size_t n = mesh.positions.size();
  if (mesh.has_normals() && mesh.normals.size() != n) {
    return absl::InvalidArgumentError(fmt::format(
        "{}: the mesh has {} normals for {} vertices", name, mesh.normals.size(), n));
  }
  if (mesh.has_colors() && mesh.colors.size() != n) {
    return absl::InvalidArgumentError(
        fmt::format("{}: the mesh has {} colors for {} vertices", name, mesh.colors.size(), n));
  }
  return absl::OkStatus();
}

std::string make_header(const PlyLayout& layout, const PlyWriteOptions& options) {
  const char* position_type = options.position_type == PlyPositionType::kDouble ? "double" : "float";
  std::string header = fmt::format(
      "ply\nformat binary_little_endian 1.0\ncomment written by shardcast\n"
      "element vertex {}\nproperty {} x\nproperty {} y\nproperty {} z\n",
      layout.vertices, position_type, position_type, position_type);
  if (layout.normals) header += "property float nx\nproperty float ny\nproperty float nz\n";
  if (layout.colors) header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  header += fmt::format("element face {}\nproperty list uchar int vertex_indices\nend_header\n",
                        layout.faces);
  return header;
}

}  // namespace

struct PlyStreamWriter::State {
  State(std::filesystem::path target, std::string display_name, const PlyLayout& l,
        const PlyWriteOptions& o)
      : path(std::move(target)), name(std::move(display_name)), file(name), layout(l), options(o) {
    partial = path;
    partial += ".partial";
  }
  // Written beside the target and renamed into place, so a failed or interrupted write never
  // leaves a truncated scene under the real name (or destroys the file it would replace).
  std::filesystem::path path, partial;
  std::string name;
  BufferedFile file;
  PlyLayout layout;
  PlyWriteOptions options;
  std::uint64_t vertices = 0, faces = 0;
  bool open = false;
  bool failed = false;

  absl::Status fail(absl::Status status) {
    failed = true;
    return status;
  }
};

PlyStreamWriter::PlyStreamWriter(std::unique_ptr<State> state) : state_(std::move(state)) {}

PlyStreamWriter::~PlyStreamWriter() {
  if (state_ && state_->open) {
    state_->file.close().IgnoreError();  // the partial file is removed either way
    ::unlink(state_->partial.c_str());
  }
}

absl::StatusOr<std::unique_ptr<PlyStreamWriter>> PlyStreamWriter::create(
    const std::filesystem::path& path, const PlyLayout& layout, const PlyWriteOptions& options) {
  const std::string name = path.string();
  if (layout.vertices > static_cast<std::uint64_t>(std::numeric_limits<std::int32_t>::max())) {
    return absl::InvalidArgumentError(
        fmt::format("{}: {} vertices are more than int indices can name", name, layout.vertices));
  }
  auto state = std::make_unique<State>(path, name, layout, options);
  if (absl::Status status = state->file.open(state->partial); !status.ok()) return status;
  state->open = true;
  const std::string header = make_header(layout, options);
  state->file.append(header.data(), header.size());
  return std::unique_ptr<PlyStreamWriter>(new PlyStreamWriter(std::move(state)));
}

absl::Status PlyStreamWriter::add_vertices(std::span<const glm::dvec3> positions,
                                           std::span<const glm::vec3> normals,
                                           std::span<const glm::u8vec3> colors) {
  State& s = *state_;
  if (positions.size() > s.layout.vertices - s.vertices) {
    return s.fail(absl::InvalidArgumentError(
        fmt::format("{}: more than the {} vertices of its header", s.name, s.layout.vertices)));
  }
  if ((s.layout.normals && normals.size() != positions.size()) ||
      (s.layout.colors && colors.size() != positions.size())) {
    return s.fail(absl::InvalidArgumentError(fmt::format(
        "{}: {} normals and {} colors for {} vertices", s.name, normals.size(), colors.size(),
        positions.size())));
  }
  const bool doubles = s.options.position_type == PlyPositionType::kDouble;
  for (std::size_t v = 0; v < positions.size(); ++v) {
    const glm::dvec3& p = positions[v];
    if (doubles) {
      for (int k = 0; k < 3; ++k) s.file.append_le(p[k]);
    } else {
      const glm::vec3 f(p);
      if (!std::isfinite(f.x) || !std::isfinite(f.y) || !std::isfinite(f.z)) {
        return s.fail(absl::InvalidArgumentError(fmt::format(
            "{}: vertex {} is not finite in float; write doubles", s.name, s.vertices + v)));
      }
      for (int k = 0; k < 3; ++k) s.file.append_le(f[k]);
    }
    if (s.layout.normals) {
      for (int k = 0; k < 3; ++k) s.file.append_le(normals[v][k]);
    }
    if (s.layout.colors) s.file.append(&colors[v], 3);
    if (absl::Status status = s.file.flush_if_full(); !status.ok()) return s.fail(status);
  }
  s.vertices += positions.size();
  return absl::OkStatus();
}

absl::Status PlyStreamWriter::add_faces(std::span<const glm::uvec3> faces) {
  State& s = *state_;
  if (faces.size() > s.layout.faces - s.faces) {
    return s.fail(absl::InvalidArgumentError(
        fmt::format("{}: more than the {} faces of its header", s.name, s.layout.faces)));
  }
  const std::uint64_t n = s.layout.vertices;
  for (std::size_t f = 0; f < faces.size(); ++f) {
    const glm::uvec3& t = faces[f];
    if (t.x >= n || t.y >= n || t.z >= n) {
      return s.fail(absl::InvalidArgumentError(
          fmt::format("{}: triangle {} references a vertex >= {}", s.name, s.faces + f, n)));
    }
    s.file.append_le(std::uint8_t{3});
    s.file.append_le(static_cast<std::int32_t>(t.x));
    s.file.append_le(static_cast<std::int32_t>(t.y));
    s.file.append_le(static_cast<std::int32_t>(t.z));
    if (absl::Status status = s.file.flush_if_full(); !status.ok()) return s.fail(status);
  }
  s.faces += faces.size();
  return absl::OkStatus();
}

absl::Status PlyStreamWriter::finish() {
  State& s = *state_;
  if (s.failed) return absl::FailedPreconditionError(fmt::format("{}: a write failed", s.name));
  if (s.vertices != s.layout.vertices || s.faces != s.layout.faces) {
    return absl::FailedPreconditionError(
        fmt::format("{}: {} vertices and {} faces written of {} and {}", s.name, s.vertices,
                    s.faces, s.layout.vertices, s.layout.faces));
  }
  absl::Status status = s.file.close();
  s.open = false;
  if (status.ok() && ::rename(s.partial.c_str(), s.path.c_str()) != 0) {
    status = io_error(errno, fmt::format("{}: cannot rename {} into place", s.name,
                                         s.partial.string()));
  }
  if (!status.ok()) ::unlink(s.partial.c_str());
  return status;
}

absl::Status write_ply(const std::filesystem::path& path, const Mesh& mesh,
                       const PlyWriteOptions& options) {
  if (absl::Status status = check_mesh(mesh, path.string()); !status.ok()) return status;
  absl::StatusOr<std::unique_ptr<PlyStreamWriter>> writer = PlyStreamWriter::create(
      path, {mesh.positions.size(), mesh.triangles.size(), mesh.has_normals(), mesh.has_colors()},
      options);
  if (!writer.ok()) return writer.status();
  if (absl::Status added = (*writer)->add_vertices(mesh.positions, mesh.normals, mesh.colors);
      !added.ok()) {
    return added;
  }
  if (absl::Status added = (*writer)->add_faces(mesh.triangles); !added.ok()) return added;
  return (*writer)->finish();
}

}  // namespace shardcast::scene
