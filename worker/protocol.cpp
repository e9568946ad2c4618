#include "worker/protocol.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <limits>
#include <thread>

namespace shardcast::worker {
namespace {

absl::Status corrupt(std::string_view what) {
  return absl::DataLossError(fmt::format("a corrupt {} message", what));
}

int as_count(std::size_t size) {
  if (size > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    // MPI counts are ints; no message of this protocol comes near 2 GiB (a frame's pixels
    // are 28 bytes each, a 16384^2 frame 7.5 GiB: such frames are refused by the camera cap).
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  return static_cast<int>(size);
}

}  // namespace

absl::Status WireStatus::status() const {
  return absl::Status(static_cast<absl::StatusCode>(code), message);
}

WireStatus WireStatus::of(const absl::Status& status) {
  return {static_cast<std::int32_t>(status.code()), std::string(status.message())};
}

std::vector<std::byte> encode(const Setup& setup) {
  ByteWriter w;
  w.put(setup.cells);
  w.put_string(setup.scene_path);
  w.put(setup.tree.root_box);
  w.put_span(std::span<const scene::BspNode>(setup.tree.nodes));
  w.put_span(std::span<const scene::Bounds3d>(setup.tree.cells));
  w.put(setup.origin);
  w.put(setup.grid_density);
  w.put(setup.memory_budget);
  w.put_span(std::span<const scene::Traversal>(setup.traversals));
  w.put_span(std::span<const gpu::FrameSettings>(setup.warm));
  w.put(setup.send_parts);
  return std::move(w.bytes());
}

absl::StatusOr<Setup> decode_setup(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  Setup s;
  if (!r.get(s.cells) || !r.get_string(s.scene_path) || !r.get(s.tree.root_box) ||
      !r.get_vector(s.tree.nodes) || !r.get_vector(s.tree.cells) || !r.get(s.origin) ||
      !r.get(s.grid_density) || !r.get(s.memory_budget) || !r.get_vector(s.traversals) || !r.get_vector(s.warm) ||
      !r.get(s.send_parts) || !r.done()) {
    return corrupt("setup");
  }
  if (s.cells != 0 && s.tree.cells.size() != s.cells) return corrupt("setup");
  return s;
}

std::vector<std::byte> encode(const scene::Mesh& part) {
  ByteWriter w;
  w.put_span(std::span<const glm::dvec3>(part.positions));
  w.put_span(std::span<const glm::vec3>(part.normals));
  w.put_span(std::span<const glm::u8vec3>(part.colors));
  w.put_span(std::span<const glm::uvec3>(part.triangles));
  w.put_span(std::span<const scene::TriangleId>(part.triangle_ids));
  return std::move(w.bytes());
}

absl::StatusOr<scene::Mesh> decode_mesh(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  scene::Mesh m;
  if (!r.get_vector(m.positions) || !r.get_vector(m.normals) || !r.get_vector(m.colors) ||
      !r.get_vector(m.triangles) || !r.get_vector(m.triangle_ids) || !r.done()) {
    return corrupt("mesh part");
  }
  for (const glm::uvec3& t : m.triangles) {
    if (t.x >= m.positions.size() || t.y >= m.positions.size() || t.z >= m.positions.size()) {
      return corrupt("mesh part");
    }
  }
  return m;
}

std::vector<std::byte> encode(const Command& command) {
  ByteWriter w;
  w.put(command.kind);
  w.put(command.frame);
  w.put(command.camera);
  w.put(command.settings);
  w.put(command.strategy);
  w.put(command.overlap);
  return std::move(w.bytes());
}

absl::StatusOr<Command> decode_command(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  Command c;
  if (!r.get(c.kind) || !r.get(c.frame) || !r.get(c.camera) || !r.get(c.settings) ||
      !r.get(c.strategy) || !r.get(c.overlap) || !r.done()) {
    return corrupt("command");
  }
  return c;
}

namespace {
void put_status(ByteWriter& w, const WireStatus& s) {
  w.put(s.code);
  w.put_string(s.message);
}
bool get_status(ByteReader& r, WireStatus& s) { return r.get(s.code) && r.get_string(s.message); }
}  // namespace

std::vector<std::byte> encode(const WorkerReport& report) {
  ByteWriter w;
  put_status(w, report.status);
  w.put(report.triangles);
  w.put(report.gpu_bytes);
  w.put_string(report.device);
  w.put(report.load_ms);
  return std::move(w.bytes());
}

absl::StatusOr<WorkerReport> decode_worker_report(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  WorkerReport report;
  if (!get_status(r, report.status) || !r.get(report.triangles) || !r.get(report.gpu_bytes) ||
      !r.get_string(report.device) || !r.get(report.load_ms) || !r.done()) {
    return corrupt("worker report");
  }
  return report;
}

std::vector<std::byte> encode(const CellReport& report) {
  ByteWriter w;
  put_status(w, report.status);
  w.put(report.frame);
  w.put(report.idle_ms);
  w.put(report.busy_ms);
  w.put(report.bytes_sent);
  w.put(report.messages_sent);
  return std::move(w.bytes());
}

absl::StatusOr<CellReport> decode_cell_report(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  CellReport report;
  if (!get_status(r, report.status) || !r.get(report.frame) || !r.get(report.idle_ms) ||
      !r.get(report.busy_ms) || !r.get(report.bytes_sent) || !r.get(report.messages_sent) ||
      !r.done()) {
    return corrupt("cell report");
  }
  return report;
}

std::vector<std::byte> encode(const FinishedPixels& pixels) {
  ByteWriter w;
  w.put_span(std::span<const std::uint32_t>(pixels.pixels));
  w.put_span(std::span<const scene::TriangleId>(pixels.primid));
  w.put_span(std::span<const float>(pixels.z));
  w.put_span(std::span<const glm::vec3>(pixels.rgb));
  w.put_span(std::span<const float>(pixels.t));
  return std::move(w.bytes());
}

absl::StatusOr<FinishedPixels> decode_finished(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  FinishedPixels p;
  if (!r.get_vector(p.pixels) || !r.get_vector(p.primid) || !r.get_vector(p.z) ||
      !r.get_vector(p.rgb) || !r.get_vector(p.t) || !r.done() ||
      p.primid.size() != p.size() || p.z.size() != p.size() || p.rgb.size() != p.size() ||
      (!p.t.empty() && p.t.size() != p.size())) {
    return corrupt("finished pixels");
  }
  return p;
}

void wait_yielding(MPI_Request& request) {
  constexpr auto kFirstSleep = std::chrono::microseconds(10);
  constexpr auto kLongestSleep = std::chrono::microseconds(200);
  auto sleep = kFirstSleep;
  for (int done = 0;;) {
    MPI_Test(&request, &done, MPI_STATUS_IGNORE);
    if (done) return;
    std::this_thread::sleep_for(sleep);
    sleep = std::min(2 * sleep, kLongestSleep);
  }
}

std::vector<std::byte> broadcast_bytes(MPI_Comm comm, int root, std::vector<std::byte> bytes) {
  std::uint64_t size = bytes.size();
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Ibcast(&size, 1, MPI_UINT64_T, root, comm, &request);
  wait_yielding(request);
  bytes.resize(size);
  MPI_Ibcast(bytes.data(), as_count(size), MPI_BYTE, root, comm, &request);
  wait_yielding(request);
  return bytes;
}

std::vector<std::vector<std::byte>> gather_bytes(MPI_Comm comm, int root,
                                                 std::span<const std::byte> bytes) {
  int rank = 0;
  int size = 0;
  MPI_Comm_rank(comm, &rank);
  MPI_Comm_size(comm, &size);
  const int count = as_count(bytes.size());
  std::vector<int> counts(rank == root ? static_cast<std::size_t>(size) : 0);
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Igather(&count, 1, MPI_INT, counts.data(), 1, MPI_INT, root, comm, &request);
  wait_yielding(request);
  std::vector<int> offsets(counts.size());
  std::size_t total = 0;
  for (std::size_t r = 0; r < counts.size(); ++r) {
    offsets[r] = as_count(total);
    total += static_cast<std::size_t>(counts[r]);
  }
  std::vector<std::byte> all(total);
  MPI_Igatherv(bytes.data(), count, MPI_BYTE, all.data(), counts.data(), offsets.data(), MPI_BYTE,
               root, comm, &request);
  wait_yielding(request);
  std::vector<std::vector<std::byte>> out(counts.size());
  for (std::size_t r = 0; r < counts.size(); ++r) {
    const auto begin = all.begin() + offsets[r];
    out[r].assign(begin, begin + counts[r]);
  }
  return out;
}

std::vector<std::vector<std::byte>> all_to_all_bytes(
    MPI_Comm comm, const std::vector<std::vector<std::byte>>& outgoing) {
  const std::size_t ranks = outgoing.size();
  std::vector<int> send_counts(ranks), send_offsets(ranks), recv_counts(ranks),
      recv_offsets(ranks);
  std::vector<std::byte> send;
  for (std::size_t r = 0; r < ranks; ++r) {
    send_offsets[r] = as_count(send.size());
    send_counts[r] = as_count(outgoing[r].size());
    send.insert(send.end(), outgoing[r].begin(), outgoing[r].end());
  }
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Ialltoall(send_counts.data(), 1, MPI_INT, recv_counts.data(), 1, MPI_INT, comm, &request);
  wait_yielding(request);
  std::size_t total = 0;
  for (std::size_t r = 0; r < ranks; ++r) {
    recv_offsets[r] = as_count(total);
    total += static_cast<std::size_t>(recv_counts[r]);
  }
  std::vector<std::byte> receive(total);
  MPI_Ialltoallv(send.data(), send_counts.data(), send_offsets.data(), MPI_BYTE, receive.data(),
                 recv_counts.data(), recv_offsets.data(), MPI_BYTE, comm, &request);
  wait_yielding(request);
  std::vector<std::vector<std::byte>> incoming(ranks);
  for (std::size_t r = 0; r < ranks; ++r) {
    const auto begin = receive.begin() + recv_offsets[r];
    incoming[r].assign(begin, begin + recv_counts[r]);
  }
  return incoming;
}

}  // namespace shardcast::worker
