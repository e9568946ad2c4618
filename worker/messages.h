#pragma once
// What the master (rank 0) and the workers (ranks 1..N, worker w the primary of BSP cell w's
// leaves, scene/bsp.h) say to each other, and its byte encoding: plain values, without MPI or
// GL, so that the service and the clients can carry a frame's figures and the codec is tested
// on its own. The exchanges go point to point (worker/transport.h): the master sends each of its
// live workers a command and collects every worker's replies by a deadline, each reply carrying
// the command's sequence; a worker that fails still replies and says so (a Status in its
// report) instead of leaving the others waiting, and one that does not reply in time is
// dropped:
//
//   setup   master Send(Setup) -> Reply(can-read flag) -> master Send(parts) to workers that
//           cannot read the file -> Reply(WorkerReport)
//   hold    master Send(Command: hold, a Placement) -> the same load of the replicas each
//           worker is to hold beside its cell (Reply(can-read), Send(parts)) ->
//           Reply(WorkerReport)
//   frame   master Send(Command: frame, with its RaySplit) -> workers' rounds among
//           themselves (ray batches by cell, encode_batches, and each round's totals) ->
//           Reply(CellReport), Reply(FinishedPixels)
//   open    master Send(Command: open) -> the setup above, on the workers the Setup names
//   query   master Send(Command: query) to the workers that missed a deadline -> Reply(empty)
//           from those still there (those waiting on a lost peer give up the frame to answer)
//   drop    master Send(Command: drop) to a worker it gave up on: it exits, if it ever reads it
//   end     master Send(Command: shutdown)
//
// Every decode_* checks what it reads: DATA_LOSS for bytes that are truncated, too long or
// inconsistent (a count beyond the bytes, an index beyond the vertices), never a read past the
// end or an allocation the bytes cannot back. The encoding is the ranks' own memory layout: a
// cluster is one architecture.

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include <glm/vec3.hpp>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "gpu/frame_settings.h"
#include "scene/bsp.h"
#include "scene/camera.h"
#include "scene/grid.h"
#include "scene/mesh.h"
#include "worker/balance.h"
#include "worker/counted_work.h"
#include "worker/frame_request.h"
#include "worker/strategy.h"

namespace shardcast::worker {

// The pixels a cell finished, compact: its hits, in increasing pixel order per round.
struct FinishedPixels {
  std::vector<std::uint32_t> pixels;
  std::vector<scene::TriangleId> primid;
  std::vector<float> z;
  std::vector<glm::vec3> rgb;
  std::vector<float> t;  // sort-last: the composite's key

  std::size_t size() const { return pixels.size(); }
};

// The thesis's Figure 4.12 for one rank and one frame.
struct CellFrameStats {
  double cast_ms = 0.0;       // the renderer's casts (sources upload, kernels, readback)
  double routing_ms = 0.0;    // the CPU: first cells, finished hits, next cells
  double upload_ms = 0.0;     // of cast_ms: uploading the round's ray sources
  double cpu_ms = 0.0;        // the process's CPU time over the casts and their routing
  std::uint64_t rays_in = 0;      // started here (round 1) or received
  std::uint64_t rays_hit = 0;     // ended here at a hit
  std::uint64_t rays_left = 0;    // ended here leaving the scene
  std::uint64_t rays_passed = 0;  // sent on to another cell
  int rounds = 0;                 // rounds with rays to cast
};

// Byte encoding of plain values, in the machine's own layout.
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
    static_assert(std::is_trivially_copyable_v<T>);
    put<std::uint64_t>(values.size());
    const auto* p = reinterpret_cast<const std::byte*>(values.data());
    bytes_.insert(bytes_.end(), p, p + values.size_bytes());
  }
  void put_string(const std::string& s) { put_span(std::span<const char>(s.data(), s.size())); }
  void put_bytes(std::span<const std::byte> bytes) {
    bytes_.insert(bytes_.end(), bytes.begin(), bytes.end());
  }
  std::vector<std::byte>& bytes() { return bytes_; }

 private:
  std::vector<std::byte> bytes_;
};

// The reads of ByteWriter's puts; each returns false, reading nothing, where the bytes left
// cannot hold what it reads.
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
    static_assert(std::is_trivially_copyable_v<T>);
    const std::size_t start = offset_;
    std::uint64_t count = 0;
    if (!get(count) || count > (bytes_.size() - offset_) / sizeof(T)) {
      offset_ = start;
      return false;
    }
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
  std::span<const std::byte> rest() const { return bytes_.subspan(offset_); }
  bool done() const { return offset_ == bytes_.size(); }

 private:
  std::span<const std::byte> bytes_;
  std::size_t offset_ = 0;
};

// What every worker needs to load its cells. workers == 0 tells the workers to exit (the master
// failed before it could start them).
struct Setup {
  std::uint32_t workers = 0;
  // By cell (the tree's leaves): the worker that is its primary. Every worker owns one cell or
  // more: cell w at one leaf a cell, the leaves w x K .. w x K + K - 1 at K.
  std::vector<std::uint32_t> owners;
  // The MPI rank of worker w: the workers still in the job. A worker not named here has been
  // dropped.
  std::vector<std::int32_t> ranks;
  // How long a worker goes on without a word from the master before it takes it for gone and
  // exits (worker/transport.h), seconds.
  double master_silence_s = 60.0;
  std::string scene_path;
  scene::PlyFaceIndex face_index;  // the master's, so that a read by box reads about its part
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

// kOpen: a new Setup follows, for the worker to load in place of its cell.
// kHold: the placement of replicas; each worker loads the cells it is to hold beside its own
// (and drops those it no longer is to hold).
// kDrop: the master gave up on this worker (it was taken for lost: worker/liveness.h); it
// exits without a word. (Whether a worker is there is asked by its liveness thread's pings,
// not by a command: its main thread may be busy.)
enum class CommandKind : std::uint32_t {
  kShutdown = 0,
  kFrame = 1,
  kOpen = 2,
  kHold = 3,
  kDrop = 4,
};
struct Command {
  CommandKind kind = CommandKind::kShutdown;
  std::uint64_t sequence = 0;  // every command's own, echoed by its replies
  // kShutdown: every rank of the job is still in it, so MPI_Finalize may be called (it would
  // wait forever for a lost one).
  bool world_intact = true;
  std::uint64_t frame = 0;
  FrameRequest request;  // kFrame
  RaySplit split;        // kFrame: who casts which rays of each cell (none: the primaries)
  Placement placement;  // kHold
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

// A cell (a BSP leaf) a worker holds: one of its own, or a replica.
struct CellUpload {
  std::uint32_t cell = 0;
  std::uint64_t triangles = 0;
  std::uint64_t gpu_bytes = 0;  // its footprint (gpu::GpuScene::footprint_bytes)
};

// What a worker says after loading its cells (and, after a hold, its replicas).
struct WorkerReport {
  WireStatus status;
  std::uint64_t triangles = 0;  // its own cells', summed
  // Its own cells' footprint: the uploads with the widest map they may build
  // (gpu/gpu_scene.h), summed.
  std::uint64_t gpu_bytes = 0;
  std::uint64_t bvh_bytes = 0;  // of gpu_bytes, the hierarchy's (0 where bvh is not served)
  std::string device;  // GL renderer
  double load_ms = 0.0;    // from the setup to the cell ready to cast, everything below included
  double read_ms = 0.0;    // reading its part of the file (by box), or receiving it
  // Of the master's face index, the runs its read parsed, of how many (0 of 0: it read the
  // whole file, or was sent its part).
  std::uint64_t face_runs_read = 0;
  std::uint64_t face_runs = 0;
  double build_ms = 0.0;   // its grid and arrays, on the CPU (gpu::GpuScene::build_ms)
  double bvh_build_ms = 0.0;  // of build_ms, the hierarchy's (0 where bvh is not served)
  double upload_ms = 0.0;  // their buffers' creation and transfer (gpu::GpuScene::upload_ms)
  std::uint64_t peak_rss_bytes = 0;  // the process's resident peak, mapped file pages included
  std::uint64_t anonymous_rss_bytes = 0;  // its private resident memory, loaded
  std::vector<CellUpload> own;  // each of its own cells
  std::vector<CellUpload> replicas;
  std::uint64_t held_bytes() const;  // its own cells' uploads and every replica's
};
std::vector<std::byte> encode(const WorkerReport& report);
absl::StatusOr<WorkerReport> decode_worker_report(std::span<const std::byte> bytes);

// What a worker says after a frame: its status, its Figure-4.12 figures and its exchange.
struct CellReport {
  WireStatus status;
  CellFrameStats frame;
  std::vector<RoundWork> rounds;   // a round of the frame each, rounds without rays included
  double idle_ms = 0.0;            // waiting in the round exchanges
  double busy_ms = 0.0;            // the frame's wall time minus idle_ms
  double cpu_ms = 0.0;             // the rank process's CPU time over the frame, all threads
  double wait_cpu_ms = 0.0;        // of cpu_ms, in the round exchanges (polling while it waits)
  std::uint64_t bytes_sent = 0;    // encoded ray ids
  std::uint64_t messages_sent = 0;  // non-empty batches
  std::vector<CellWork> work;       // per cell it cast: the planner's measurements

  // The rest of cpu_ms: cast and route (what balance is judged by where ranks share cores).
  double work_cpu_ms() const { return cpu_ms - wait_cpu_ms; }
};
std::vector<std::byte> encode(const CellReport& report);
absl::StatusOr<CellReport> decode_cell_report(std::span<const std::byte> bytes);

std::vector<std::byte> encode(const FinishedPixels& pixels);
absl::StatusOr<FinishedPixels> decode_finished(std::span<const std::byte> bytes);

// Rays passed from one cell into another, by id: what one worker sends another in a round is
// a list of these, every batch's ids strictly increasing.
struct RayBatch {
  std::uint32_t to_cell = 0;
  std::uint32_t from_cell = 0;
  std::vector<std::uint32_t> ids;
};
// The frame the batches belong to, their count, then per batch its cells and its ids
// (worker/ray_ids.h), length-prefixed. Decoding checks the frame (INTERNAL for batches of
// another frame), every cell below `cells` and every id below `pixels`.
std::vector<std::byte> encode_batches(std::uint64_t frame, std::span<const RayBatch> batches);
absl::StatusOr<std::vector<RayBatch>> decode_batches(std::span<const std::byte> bytes,
                                                     std::uint64_t frame, std::uint32_t pixels,
                                                     std::uint32_t cells);

// What a worker sends each other worker in a ray-passing round: the rays it passed on this
// round (to every worker) and whether it failed, which every worker sums the same way so that
// every worker leaves at the same round, then the receiver's ray batches (encode_batches), if
// any.
struct RoundMessage {
  std::uint64_t rays_sent = 0;
  bool failed = false;
  std::vector<std::byte> batches;  // empty: none for this receiver
};
std::vector<std::byte> encode_round(const RoundMessage& message);
// DataLoss where the bytes are too few for the two totals.
absl::StatusOr<RoundMessage> decode_round(std::span<const std::byte> bytes);

// The sums of a round's messages, the same on every worker.
struct RoundTotals {
  std::uint64_t rays_sent = 0;
  std::uint64_t failed = 0;  // workers that failed (or sent a message without its totals)

  // The frame's rounds end: no ray is left to cast, or a worker failed.
  bool over() const { return rays_sent == 0 || failed != 0; }
};

}  // namespace shardcast::worker
