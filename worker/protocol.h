#pragma once
// What the master (rank 0) and the workers (ranks 1..N, worker w owning BSP cell w - 1) say to
// each other over MPI_COMM_WORLD, and the byte encoding of it. Every exchange is a collective
// that every rank enters in the same order, so a rank that fails still takes part and says so
// (a Status in its report) instead of leaving the others waiting:
//
//   setup   master Bcast(Setup) -> Gather(can-read flags) -> master Send(parts) to workers
//           that cannot read the file -> Gather(WorkerReport)
//   frame   master Bcast(Command: frame) -> workers' rounds among themselves (worker/
//           worker_rank.cpp) -> Gather(CellReport) -> Gatherv(finished pixels)
//   end     master Bcast(Command: shutdown)
//
// A rank that dies takes the job with it (MPI's default error handler; mpiexec then ends every
// rank with a non-zero code), which is what a batch job and its scheduler should see.

#include <mpi.h>

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <type_traits>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gpu/renderer.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/grid.h"
#include "scene/mesh.h"
#include "worker/cell_frame.h"

namespace shardcast::worker {

inline constexpr int kMasterRank = 0;

// Little-endian-agnostic (same-architecture cluster) byte encoding of plain values.
class ByteWriter {
 public:
  template <typename T>
  void put(const T& value) {
    static_assert(std::is_trivially_copyable_v<T>);
    const auto* p = reinterpret_cast<const std::byte*>(&value);
    bytes_.insert(bytes_.end(), p, p + sizeof(T));
  }
  template <typename T>
  void put_span(std::span<const T> values) {
    put<std::uint64_t>(values.size());
    const auto* p = reinterpret_cast<const std::byte*>(values.data());
    bytes_.insert(bytes_.end(), p, p + values.size_bytes());
  }
  void put_string(const std::string& s) { put_span(std::span<const char>(s.data(), s.size())); }
  std::vector<std::byte>& bytes() { return bytes_; }

 private:
  std::vector<std::byte> bytes_;
};

class ByteReader {
 public:
  explicit ByteReader(std::span<const std::byte> bytes) : bytes_(bytes) {}
  template <typename T>
  bool get(T& value) {
    static_assert(std::is_trivially_copyable_v<T>);
    if (bytes_.size() - offset_ < sizeof(T)) return false;
    std::memcpy(&value, bytes_.data() + offset_, sizeof(T));
    offset_ += sizeof(T);
    return true;
  }
  template <typename T>
  bool get_vector(std::vector<T>& values) {
    std::uint64_t count = 0;
    if (!get(count) || count > (bytes_.size() - offset_) / sizeof(T)) return false;
    values.resize(count);
    if (count > 0) std::memcpy(values.data(), bytes_.data() + offset_, count * sizeof(T));
    offset_ += count * sizeof(T);
    return true;
  }
  bool get_string(std::string& s) {
    std::vector<char> chars;
    if (!get_vector(chars)) return false;
    s.assign(chars.begin(), chars.end());
    return true;
  }
  bool done() const { return offset_ == bytes_.size(); }

 private:
  std::span<const std::byte> bytes_;
  std::size_t offset_ = 0;
};

// What every worker needs to load its cell. cells == 0 tells the workers to exit (the master
// failed before it could start them).
struct Setup {
  std::uint32_t cells = 0;
  std::string scene_path;
  scene::BspTree tree;
  glm::dvec3 origin{0.0};           // the re-basing origin of the whole scene
  double grid_density = scene::GridOptions{}.density;  // cells per triangle in each cell's grid
  std::uint64_t memory_budget = 0;  // per worker, bytes; 0: none
  std::vector<scene::Traversal> traversals;
  std::vector<gpu::FrameSettings> warm;  // kernels to build and JIT before the first frame
  bool send_parts = false;  // the master sends every part, even to workers that see the file
};
std::vector<std::byte> encode(const Setup& setup);
absl::StatusOr<Setup> decode_setup(std::span<const std::byte> bytes);

// A mesh part sent by the master to a worker that cannot read the file.
std::vector<std::byte> encode(const scene::Mesh& part);
absl::StatusOr<scene::Mesh> decode_mesh(std::span<const std::byte> bytes);

// kOpen: a new Setup follows (broadcast), for the worker to load in place of its cell.
enum class CommandKind : std::uint32_t { kShutdown = 0, kFrame = 1, kOpen = 2 };
struct Command {
  CommandKind kind = CommandKind::kShutdown;
  std::uint64_t frame = 0;
  scene::Camera camera;
  gpu::FrameSettings settings;
  Strategy strategy = Strategy::kRayPassing;
  bool overlap = true;  // route one band of rays on the CPU while the GPU casts the next
};
std::vector<std::byte> encode(const Command& command);
absl::StatusOr<Command> decode_command(std::span<const std::byte> bytes);

// A status across ranks: code and message.
struct WireStatus {
  std::int32_t code = 0;
  std::string message;
  absl::Status status() const;
  static WireStatus of(const absl::Status& status);
};

// What a worker says after loading its cell.
struct WorkerReport {
  WireStatus status;
  std::uint64_t triangles = 0;
  std::uint64_t gpu_bytes = 0;
  std::string device;  // GL renderer
  double load_ms = 0.0;
};
std::vector<std::byte> encode(const WorkerReport& report);
absl::StatusOr<WorkerReport> decode_worker_report(std::span<const std::byte> bytes);

// What a worker says after a frame: its status, its Figure-4.12 figures and its exchange.
struct CellReport {
  WireStatus status;
  CellFrameStats frame;
  double idle_ms = 0.0;            // waiting in the round exchanges
  double busy_ms = 0.0;            // the frame's wall time minus idle_ms
  std::uint64_t bytes_sent = 0;    // encoded ray ids
  std::uint64_t messages_sent = 0; // non-empty batches
};
std::vector<std::byte> encode(const CellReport& report);
absl::StatusOr<CellReport> decode_cell_report(std::span<const std::byte> bytes);

std::vector<std::byte> encode(const FinishedPixels& pixels);
absl::StatusOr<FinishedPixels> decode_finished(std::span<const std::byte> bytes);

// Waits for a nonblocking MPI operation without spinning. MPICH's blocking calls busy-poll, and
// with more ranks than cores (or a server waiting between frames) a waiting rank's polling takes
// the core a casting rank needs; polling with sleeps of 10 to 200 us gives it back, for at most
// ~0.2 ms of added latency per wait. Every collective of the protocol waits this way.
void wait_yielding(MPI_Request& request);

// Collectives on byte strings. Broadcast: the root's bytes to every rank. Gather: every rank's
// bytes to the root, in rank order (empty elsewhere).
std::vector<std::byte> broadcast_bytes(MPI_Comm comm, int root, std::vector<std::byte> bytes);
std::vector<std::vector<std::byte>> gather_bytes(MPI_Comm comm, int root,
                                                 std::span<const std::byte> bytes);
// Every rank sends outgoing[r] to rank r and gets incoming[r] from it.
std::vector<std::vector<std::byte>> all_to_all_bytes(
    MPI_Comm comm, const std::vector<std::vector<std::byte>>& outgoing);

}  // namespace shardcast::worker
