#include "worker/messages.h"

#include <fmt/format.h>

#include <algorithm>

#include "worker/ray_ids.h"

namespace shardcast::worker {
namespace {

absl::Status corrupt(std::string_view what) {
  return absl::DataLossError(fmt::format("a corrupt {} message", what));
}

// Bools and enums travel as their bytes, and a byte that is no value of theirs must not become
// one: a bool of 2 is undefined behaviour, an enum beyond its cases a wrong branch.
void put_bool(ByteWriter& w, bool value) { w.put(static_cast<std::uint8_t>(value ? 1 : 0)); }
bool get_bool(ByteReader& r, bool& value) {
  std::uint8_t byte = 0;
  if (!r.get(byte) || byte > 1) return false;
  value = byte == 1;
  return true;
}

bool valid(scene::Traversal t) {
  return static_cast<std::uint8_t>(t) <=
         static_cast<std::uint8_t>(scene::Traversal::kBvh);
}
bool valid(gpu::Schedule s) {
  return s == gpu::Schedule::kMultiPass || s == gpu::Schedule::kSinglePass;
}
bool valid(const gpu::FrameSettings& f) { return valid(f.traversal) && valid(f.schedule); }
bool valid(Strategy s) { return s == Strategy::kRayPassing || s == Strategy::kSortLast; }
bool valid(CommandKind k) {
  return k == CommandKind::kShutdown || k == CommandKind::kFrame || k == CommandKind::kOpen ||
         k == CommandKind::kHold || k == CommandKind::kDrop;
}

// Holders below the cell count (every worker is the primary of one cell or more, so there are
// no more workers than cells), each cell's primary first.
void put_placement(ByteWriter& w, const Placement& p) {
  w.put<std::uint64_t>(p.holders.size());
  for (const auto& h : p.holders) w.put_span(std::span<const std::uint32_t>(h));
}
bool get_placement(ByteReader& r, Placement& p) {
  std::uint64_t cells = 0;
  if (!r.get(cells) || cells > r.rest().size() / sizeof(std::uint64_t)) return false;
  p.holders.resize(cells);
  for (std::uint64_t c = 0; c < cells; ++c) {
    std::vector<std::uint32_t>& h = p.holders[c];
    if (!r.get_vector(h) || h.empty()) return false;
    if (std::any_of(h.begin(), h.end(), [&](std::uint32_t w) { return w >= cells; })) {
      return false;
    }
  }
  return true;
}

// Pieces whose ends increase and whose workers are workers of the split.
void put_split(ByteWriter& w, const RaySplit& split) {
  w.put_span(std::span<const std::uint32_t>(split.owners));
  w.put<std::uint64_t>(split.cells.size());
  for (const CellSplit& c : split.cells) {
    w.put_span(std::span<const std::uint32_t>(c.ends));
    w.put_span(std::span<const std::uint32_t>(c.workers));
  }
}
bool get_split(ByteReader& r, RaySplit& split) {
  if (!r.get_vector(split.owners)) return false;
  std::uint64_t cells = 0;
  if (!r.get(cells) || cells > r.rest().size() / (2 * sizeof(std::uint64_t))) return false;
  if (!split.owners.empty() && cells != 0 && cells != split.owners.size()) return false;
  const std::uint64_t bound = std::max<std::uint64_t>(cells, split.owners.size());
  if (std::any_of(split.owners.begin(), split.owners.end(),
                  [&](std::uint32_t w) { return w >= bound; })) {
    return false;
  }
  split.cells.resize(cells);
  for (CellSplit& c : split.cells) {
    if (!r.get_vector(c.ends) || !r.get_vector(c.workers) || c.ends.size() != c.workers.size() ||
        !std::is_sorted(c.ends.begin(), c.ends.end()) ||
        std::any_of(c.workers.begin(), c.workers.end(),
                    [&](std::uint32_t w) { return w >= cells; })) {
      return false;
    }
  }
  return true;
}

// Every cell owned by one of the workers, and every worker the owner of a cell.
bool valid_owners(std::span<const std::uint32_t> owners, std::uint32_t workers) {
  std::vector<bool> owns(workers, false);
  for (std::uint32_t w : owners) {
    if (w >= workers) return false;
    owns[w] = true;
  }
  return std::all_of(owns.begin(), owns.end(), [](bool b) { return b; });
}

// A tree whose walks end at a leaf naming one of its cells: the nodes are in preorder, so a
// child's index is above its parent's.
bool valid(const scene::BspTree& tree) {
  for (std::size_t i = 0; i < tree.nodes.size(); ++i) {
    const scene::BspNode& node = tree.nodes[i];
    if (node.is_leaf()) {
      if (node.cell >= tree.cells.size()) return false;
    } else if (node.axis > 2 || node.left <= i || node.right <= i ||
               node.left >= tree.nodes.size() || node.right >= tree.nodes.size()) {
      return false;
    }
  }
  return true;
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
  w.put(setup.workers);
  w.put_span(std::span<const std::uint32_t>(setup.owners));
  w.put_span(std::span<const std::int32_t>(setup.ranks));
  w.put(setup.master_silence_s);
  w.put_string(setup.scene_path);
  w.put(setup.face_index.file_bytes);
  w.put(setup.face_index.vertex_offset);
  w.put_span(std::span<const scene::PlyFaceRun>(setup.face_index.runs));
  w.put(setup.tree.root_box);
  w.put_span(std::span<const scene::BspNode>(setup.tree.nodes));
  w.put_span(std::span<const scene::Bounds3d>(setup.tree.cells));
  w.put(setup.origin);
  w.put(setup.grid_density);
  w.put(setup.memory_budget);
  w.put_span(std::span<const scene::Traversal>(setup.traversals));
  w.put_span(std::span<const gpu::FrameSettings>(setup.warm));
  put_bool(w, setup.send_parts);
  return std::move(w.bytes());
}

absl::StatusOr<Setup> decode_setup(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  Setup s;
  if (!r.get(s.workers) || !r.get_vector(s.owners) || !r.get_vector(s.ranks) ||
      !r.get(s.master_silence_s) || !r.get_string(s.scene_path) || !r.get(s.face_index.file_bytes) ||
      !r.get(s.face_index.vertex_offset) || !r.get_vector(s.face_index.runs) ||
      !r.get(s.tree.root_box) ||
      !r.get_vector(s.tree.nodes) || !r.get_vector(s.tree.cells) || !r.get(s.origin) ||
      !r.get(s.grid_density) || !r.get(s.memory_budget) || !r.get_vector(s.traversals) ||
      !r.get_vector(s.warm) || !get_bool(r, s.send_parts) || !r.done()) {
    return corrupt("setup");
  }
  if (s.workers != 0 &&
      (s.tree.cells.size() != s.owners.size() || s.tree.nodes.empty() ||
       s.ranks.size() != s.workers || !valid_owners(s.owners, s.workers))) {
    return corrupt("setup");
  }
  if (!valid(s.tree) ||
      !std::all_of(s.traversals.begin(), s.traversals.end(),
                   [](scene::Traversal t) { return valid(t); }) ||
      !std::all_of(s.warm.begin(), s.warm.end(),
                   [](const gpu::FrameSettings& f) { return valid(f); })) {
    return corrupt("setup");
  }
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
  // Attributes are per vertex and ids per triangle, where there are any.
  if ((!m.normals.empty() && m.normals.size() != m.positions.size()) ||
      (!m.colors.empty() && m.colors.size() != m.positions.size()) ||
      (!m.triangle_ids.empty() && m.triangle_ids.size() != m.triangles.size())) {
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
  w.put(command.sequence);
  put_bool(w, command.world_intact);
  w.put(command.frame);
  w.put(command.request.camera);
  w.put(command.request.settings);
  w.put(command.request.strategy);
  put_bool(w, command.request.overlap);
  put_bool(w, command.request.balance);
  put_bool(w, command.request.count_work);
  put_bool(w, command.request.continue_locally);
  put_split(w, command.split);
  put_placement(w, command.placement);
  return std::move(w.bytes());
}

absl::StatusOr<Command> decode_command(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  Command c;
  if (!r.get(c.kind) || !r.get(c.sequence) || !get_bool(r, c.world_intact) || !r.get(c.frame) ||
      !r.get(c.request.camera) || !r.get(c.request.settings) || !r.get(c.request.strategy) ||
      !get_bool(r, c.request.overlap) || !get_bool(r, c.request.balance) ||
      !get_bool(r, c.request.count_work) || !get_bool(r, c.request.continue_locally) ||
      !get_split(r, c.split) ||
      !get_placement(r, c.placement) || !r.done() || !valid(c.kind) || !valid(c.request.settings) ||
      !valid(c.request.strategy)) {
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
  w.put(report.bvh_bytes);
  w.put_string(report.device);
  w.put(report.load_ms);
  w.put(report.read_ms);
  w.put(report.face_runs_read);
  w.put(report.face_runs);
  w.put(report.build_ms);
  w.put(report.bvh_build_ms);
  w.put(report.upload_ms);
  w.put(report.peak_rss_bytes);
  w.put(report.anonymous_rss_bytes);
  w.put_span(std::span<const CellUpload>(report.own));
  w.put_span(std::span<const CellUpload>(report.replicas));
  return std::move(w.bytes());
}

std::uint64_t WorkerReport::held_bytes() const {
  std::uint64_t bytes = gpu_bytes;
  for (const CellUpload& r : replicas) bytes += r.gpu_bytes;
  return bytes;
}

absl::StatusOr<WorkerReport> decode_worker_report(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  WorkerReport report;
  if (!get_status(r, report.status) || !r.get(report.triangles) || !r.get(report.gpu_bytes) ||
      !r.get(report.bvh_bytes) || !r.get_string(report.device) || !r.get(report.load_ms) ||
      !r.get(report.read_ms) || !r.get(report.face_runs_read) || !r.get(report.face_runs) ||
      !r.get(report.build_ms) || !r.get(report.bvh_build_ms) || !r.get(report.upload_ms) ||
      !r.get(report.peak_rss_bytes) || !r.get(report.anonymous_rss_bytes) ||
      !r.get_vector(report.own) || !r.get_vector(report.replicas) || !r.done()) {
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
  w.put(report.cpu_ms);
  w.put(report.wait_cpu_ms);
  w.put(report.bytes_sent);
  w.put(report.messages_sent);
  w.put_span(std::span<const CellWork>(report.work));
  w.put_span(std::span<const RoundWork>(report.rounds));
  return std::move(w.bytes());
}

absl::StatusOr<CellReport> decode_cell_report(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  CellReport report;
  if (!get_status(r, report.status) || !r.get(report.frame) || !r.get(report.idle_ms) ||
      !r.get(report.busy_ms) || !r.get(report.cpu_ms) || !r.get(report.wait_cpu_ms) ||
      !r.get(report.bytes_sent) || !r.get(report.messages_sent) || !r.get_vector(report.work) ||
      !r.get_vector(report.rounds) || !r.done()) {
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

std::vector<std::byte> encode_batches(std::uint64_t frame, std::span<const RayBatch> batches) {
  ByteWriter w;
  w.put(frame);
  w.put<std::uint64_t>(batches.size());
  for (const RayBatch& b : batches) {
    w.put(b.to_cell);
    w.put(b.from_cell);
    const std::vector<std::byte> ids = encode_ray_ids(b.ids);
    w.put_span(std::span<const std::byte>(ids));
  }
  return std::move(w.bytes());
}

absl::StatusOr<std::vector<RayBatch>> decode_batches(std::span<const std::byte> bytes,
                                                     std::uint64_t frame, std::uint32_t pixels,
                                                     std::uint32_t cells) {
  ByteReader r(bytes);
  std::uint64_t tag = 0;
  if (!r.get(tag)) return absl::DataLossError("ray batches without their frame");
  if (tag != frame) {
    return absl::InternalError(
        fmt::format("ray batches of frame {} arrived during frame {}", tag, frame));
  }
  std::uint64_t count = 0;
  // A batch takes at least its two cells and its length.
  if (!r.get(count) || count > r.rest().size() / 16) return corrupt("ray batches");
  std::vector<RayBatch> batches(count);
  for (RayBatch& b : batches) {
    std::vector<std::byte> ids;
    if (!r.get(b.to_cell) || !r.get(b.from_cell) || !r.get_vector(ids)) {
      return corrupt("ray batches");
    }
    if (b.to_cell >= cells || b.from_cell >= cells) {
      return absl::DataLossError(fmt::format("a ray batch from cell {} to cell {} of {} cells",
                                             b.from_cell, b.to_cell, cells));
    }
    absl::StatusOr<std::vector<std::uint32_t>> decoded = decode_ray_ids(ids, pixels);
    if (!decoded.ok()) return decoded.status();
    b.ids = *std::move(decoded);
  }
  if (!r.done()) return corrupt("ray batches");
  return batches;
}

std::vector<std::byte> encode_round(const RoundMessage& message) {
  ByteWriter w;
  w.put(message.rays_sent);
  w.put<std::uint64_t>(message.failed ? 1 : 0);
  w.put_bytes(message.batches);
  return std::move(w.bytes());
}

absl::StatusOr<RoundMessage> decode_round(std::span<const std::byte> bytes) {
  ByteReader r(bytes);
  RoundMessage message;
  std::uint64_t failed = 0;
  if (!r.get(message.rays_sent) || !r.get(failed)) {
    return absl::DataLossError("a round message without its totals");
  }
  message.failed = failed != 0;
  message.batches.assign(r.rest().begin(), r.rest().end());
  return message;
}

}  // namespace shardcast::worker
