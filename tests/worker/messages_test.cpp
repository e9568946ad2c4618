// The codec of what the master and the workers say to each other (worker/messages.h), without
// MPI: every message survives a round trip, and bytes that are not a message (any prefix of
// one, a flipped count, trailing bytes, a field that is no value of its type) decode to
// DATA_LOSS, never to a crash, a read past the end or an allocation the bytes cannot back.

#include "worker/messages.h"

#include <gtest/gtest.h>

#include <cstring>
#include <limits>
#include <random>

namespace shardcast::worker {
namespace {

Setup sample_setup() {
  Setup s;
  s.workers = 2;
  s.owners = {1, 0};  // any map of cells to workers
  s.ranks = {1, 3};  // rank 2 was dropped
  s.master_silence_s = 12.5;
  s.scene_path = "/scenes/bunny.ply";
  s.face_index.file_bytes = 987654;
  s.face_index.vertex_offset = 321;
  s.face_index.runs = {{0, 5000, 0, {glm::dvec3(-1.0), glm::dvec3(0.0)}},
                       {16384, 70000, 20000, {glm::dvec3(0.0), glm::dvec3(1.0)}}};
  s.tree.root_box = {glm::dvec3(-1.0), glm::dvec3(1.0)};
  s.tree.nodes = {{0, 0.25, 1, 2, 0}, {-1, 0.0, 0, 0, 0}, {-1, 0.0, 0, 0, 1}};
  s.tree.cells = {{glm::dvec3(-1.0), glm::dvec3(0.25, 1.0, 1.0)},
                  {glm::dvec3(0.25, -1.0, -1.0), glm::dvec3(1.0)}};
  s.origin = {0.5, -0.25, 3.0};
  s.grid_density = 3.5;
  s.memory_budget = 123456789;
  s.traversals = {scene::Traversal::kDda, scene::Traversal::kExtendedAnisotropicChessboard};
  s.warm = {{scene::Traversal::kDda, gpu::Schedule::kMultiPass}};
  s.send_parts = true;
  return s;
}

scene::Mesh sample_part() {
  scene::Mesh m;
  m.positions = {glm::dvec3(0.0), glm::dvec3(1.0, 0.0, 0.0), glm::dvec3(0.0, 1.0, 0.0),
                 glm::dvec3(0.0, 0.0, 1.0)};
  m.normals = {glm::vec3(0.0f, 0.0f, 1.0f), glm::vec3(0.0f, 0.0f, 1.0f),
               glm::vec3(0.0f, 0.0f, 1.0f), glm::vec3(1.0f, 0.0f, 0.0f)};
  m.triangles = {{0, 1, 2}, {0, 2, 3}};
  m.triangle_ids = {17, 40};
  return m;
}

Command sample_command() {
  Command c;
  c.kind = CommandKind::kFrame;
  c.sequence = 7;
  c.world_intact = false;
  c.frame = 42;
  c.request.camera.eye = {1.0, 2.0, 3.0};
  c.request.camera.width = 640;
  c.request.camera.height = 480;
  c.request.settings = {scene::Traversal::kProximityClouds, gpu::Schedule::kMultiPass};
  c.request.strategy = Strategy::kSortLast;
  c.request.overlap = false;
  c.request.balance = false;
  c.request.continue_locally = false;
  c.split.cells = {{{1000, 307200}, {1, 0}}, {}};
  c.split.owners = {0, 0};  // worker 0 owns both cells; worker 1 holds a replica of cell 0
  c.placement.holders = {{0, 1}, {0}};
  return c;
}

std::vector<RayBatch> sample_batches() {
  return {{1, 0, {1, 5, 6, 4000}}, {0, 1, {7}}};
}

CellReport sample_cell_report() {
  CellReport r;
  r.status = WireStatus::of(absl::ResourceExhaustedError("a 4096x4096 frame needs 704 MiB"));
  r.frame.cast_ms = 12.5;
  r.frame.rays_in = 1000;
  r.frame.rays_hit = 600;
  r.frame.rays_passed = 400;
  r.frame.rounds = 3;
  r.idle_ms = 4.0;
  r.busy_ms = 20.0;
  r.cpu_ms = 31.5;
  r.wait_cpu_ms = 6.25;
  r.bytes_sent = 77;
  r.messages_sent = 2;
  r.work = {{0, 600, 200, 10.5}, {1, 400, 200, 21.0}};
  r.rounds = {{1000, 3, 64, 500, 4096, 300, 250}, {250, 1, 20, 100, 0, 100, 0}};
  return r;
}

FinishedPixels sample_pixels() {
  FinishedPixels p;
  p.pixels = {3, 9, 200};
  p.primid = {5, 6, 7};
  p.z = {1.0f, 2.0f, 3.0f};
  p.rgb = {glm::vec3(0.1f), glm::vec3(0.2f), glm::vec3(0.3f)};
  p.t = {1.5f, 2.5f, 3.5f};
  return p;
}

// Every proper prefix of `bytes` (a message cut short on the wire) decodes to DATA_LOSS, and so
// do the bytes with one more byte after them.
template <typename Decode>
void expect_truncations_refused(const std::vector<std::byte>& bytes, Decode decode,
                                const char* what) {
  for (std::size_t n = 0; n < bytes.size(); ++n) {
    const auto decoded = decode(std::span<const std::byte>(bytes.data(), n));
    EXPECT_EQ(decoded.status().code(), absl::StatusCode::kDataLoss) << what << " cut at " << n;
  }
  std::vector<std::byte> longer = bytes;
  longer.push_back(std::byte{0});
  EXPECT_EQ(decode(longer).status().code(), absl::StatusCode::kDataLoss) << what << " + 1 byte";
}

// Random byte flips: whatever decodes is a message of its type (or the decode says DATA_LOSS);
// the sanitizers catch a read past the end or an invalid bool or enum on the way.
template <typename Decode>
void expect_corruptions_survived(const std::vector<std::byte>& bytes, Decode decode) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 2000; ++trial) {
    std::vector<std::byte> spoilt = bytes;
    const int flips = 1 + trial % 3;
    for (int f = 0; f < flips; ++f) {
      spoilt[rng() % spoilt.size()] = static_cast<std::byte>(rng() & 0xff);
    }
    const auto decoded = decode(spoilt);
    if (!decoded.ok()) {
      EXPECT_EQ(decoded.status().code(), absl::StatusCode::kDataLoss);
    }
  }
}

// The byte offset of the first uint64 count whose value is `count` (a span's length field).
std::size_t offset_of_count(const std::vector<std::byte>& bytes, std::uint64_t count) {
  for (std::size_t i = 0; i + sizeof(count) <= bytes.size(); ++i) {
    std::uint64_t v = 0;
    std::memcpy(&v, bytes.data() + i, sizeof(v));
    if (v == count) return i;
  }
  ADD_FAILURE() << "no count " << count;
  return 0;
}

void set_count(std::vector<std::byte>& bytes, std::size_t offset, std::uint64_t count) {
  std::memcpy(bytes.data() + offset, &count, sizeof(count));
}

TEST(Messages, SetupRoundTrips) {
  const worker::Setup s = sample_setup();
  absl::StatusOr<worker::Setup> back = decode_setup(encode(s));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->workers, s.workers);
  EXPECT_EQ(back->owners, s.owners);
  EXPECT_EQ(back->ranks, s.ranks);
  EXPECT_EQ(back->master_silence_s, s.master_silence_s);
  EXPECT_EQ(back->scene_path, s.scene_path);
  EXPECT_EQ(back->face_index.file_bytes, s.face_index.file_bytes);
  EXPECT_EQ(back->face_index.vertex_offset, s.face_index.vertex_offset);
  ASSERT_EQ(back->face_index.runs.size(), 2u);
  EXPECT_EQ(back->face_index.runs[1].first_face, 16384u);
  EXPECT_EQ(back->face_index.runs[1].offset, 70000u);
  EXPECT_EQ(back->face_index.runs[1].first_triangle, 20000u);
  EXPECT_EQ(back->face_index.runs[1].box, s.face_index.runs[1].box);
  EXPECT_EQ(back->tree.root_box.hi, s.tree.root_box.hi);
  ASSERT_EQ(back->tree.nodes.size(), 3u);
  EXPECT_EQ(back->tree.nodes[0].plane, 0.25);
  EXPECT_EQ(back->tree.nodes[2].cell, 1u);
  EXPECT_EQ(back->tree.cells[1].lo, s.tree.cells[1].lo);
  EXPECT_EQ(back->origin, s.origin);
  EXPECT_EQ(back->grid_density, s.grid_density);
  EXPECT_EQ(back->memory_budget, s.memory_budget);
  EXPECT_EQ(back->traversals, s.traversals);
  EXPECT_EQ(back->warm, s.warm);
  EXPECT_TRUE(back->send_parts);
  // workers == 0: the master's "exit", with no tree.
  absl::StatusOr<worker::Setup> dismissal = decode_setup(encode(worker::Setup{}));
  ASSERT_TRUE(dismissal.ok()) << dismissal.status();
  EXPECT_EQ(dismissal->workers, 0u);
}

TEST(Messages, EveryOtherMessageRoundTrips) {
  const scene::Mesh part = sample_part();
  absl::StatusOr<scene::Mesh> mesh = decode_mesh(encode(part));
  ASSERT_TRUE(mesh.ok()) << mesh.status();
  EXPECT_EQ(mesh->positions, part.positions);
  EXPECT_EQ(mesh->normals, part.normals);
  EXPECT_EQ(mesh->triangles, part.triangles);
  EXPECT_EQ(mesh->triangle_ids, part.triangle_ids);

  const Command c = sample_command();
  absl::StatusOr<Command> command = decode_command(encode(c));
  ASSERT_TRUE(command.ok()) << command.status();
  EXPECT_EQ(command->kind, CommandKind::kFrame);
  EXPECT_EQ(command->sequence, 7u);
  EXPECT_FALSE(command->world_intact);
  EXPECT_EQ(command->frame, 42u);
  EXPECT_EQ(command->request.camera.eye, c.request.camera.eye);
  EXPECT_EQ(command->request.camera.width, 640u);
  EXPECT_EQ(command->request.settings, c.request.settings);
  EXPECT_EQ(command->request.strategy, Strategy::kSortLast);
  EXPECT_FALSE(command->request.overlap);
  EXPECT_FALSE(command->request.balance);
  EXPECT_FALSE(command->request.continue_locally);
  EXPECT_EQ(command->split.owners, c.split.owners);
  EXPECT_EQ(command->split.worker_of(1, 5), 0u);  // no pieces: its owner's
  ASSERT_EQ(command->split.cells.size(), 2u);
  EXPECT_EQ(command->split.cells[0].ends, c.split.cells[0].ends);
  EXPECT_EQ(command->split.cells[0].workers, c.split.cells[0].workers);
  EXPECT_TRUE(command->split.cells[1].ends.empty());
  EXPECT_EQ(command->placement.holders, c.placement.holders);

  WorkerReport w;
  w.status = WireStatus::of(absl::NotFoundError("no such file"));
  w.triangles = 3674;
  w.gpu_bytes = 1 << 20;
  w.bvh_bytes = 3 << 18;
  w.device = "llvmpipe (LLVM 15.0.6, 256 bits)";
  w.load_ms = 240.5;
  w.read_ms = 61.25;
  w.face_runs_read = 1527;
  w.face_runs = 6106;
  w.build_ms = 120.75;
  w.bvh_build_ms = 80.25;
  w.upload_ms = 30.5;
  w.peak_rss_bytes = 7'000'000'000;  // past 32 bits: a 100M-triangle cell's worker
  w.anonymous_rss_bytes = 5'000'000'000;
  w.own = {{0, 1000, 1 << 19}, {2, 2674, 1 << 19}};
  w.replicas = {{1, 1800, 1 << 19}};
  absl::StatusOr<WorkerReport> worker = decode_worker_report(encode(w));
  ASSERT_TRUE(worker.ok()) << worker.status();
  EXPECT_EQ(worker->status.status(), absl::NotFoundError("no such file"));
  EXPECT_EQ(worker->triangles, 3674u);
  EXPECT_EQ(worker->gpu_bytes, w.gpu_bytes);
  EXPECT_EQ(worker->bvh_bytes, w.bvh_bytes);
  EXPECT_EQ(worker->device, w.device);
  EXPECT_EQ(worker->load_ms, 240.5);
  EXPECT_EQ(worker->read_ms, 61.25);
  EXPECT_EQ(worker->face_runs_read, 1527u);
  EXPECT_EQ(worker->face_runs, 6106u);
  EXPECT_EQ(worker->bvh_build_ms, 80.25);
  EXPECT_EQ(worker->build_ms, 120.75);
  EXPECT_EQ(worker->upload_ms, 30.5);
  EXPECT_EQ(worker->peak_rss_bytes, 7'000'000'000u);
  EXPECT_EQ(worker->anonymous_rss_bytes, 5'000'000'000u);
  ASSERT_EQ(worker->own.size(), 2u);
  EXPECT_EQ(worker->own[1].cell, 2u);
  EXPECT_EQ(worker->own[1].triangles, 2674u);
  ASSERT_EQ(worker->replicas.size(), 1u);
  EXPECT_EQ(worker->replicas[0].cell, 1u);
  EXPECT_EQ(worker->held_bytes(), (1u << 20) + (1u << 19));

  absl::StatusOr<CellReport> cell = decode_cell_report(encode(sample_cell_report()));
  ASSERT_TRUE(cell.ok()) << cell.status();
  EXPECT_EQ(cell->status.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(cell->frame.rays_passed, 400u);
  EXPECT_EQ(cell->frame.rounds, 3);
  EXPECT_EQ(cell->bytes_sent, 77u);
  EXPECT_EQ(cell->cpu_ms, 31.5);
  EXPECT_EQ(cell->wait_cpu_ms, 6.25);
  EXPECT_EQ(cell->work_cpu_ms(), 25.25);
  ASSERT_EQ(cell->work.size(), 2u);
  EXPECT_EQ(cell->work[1].cell, 1u);
  EXPECT_EQ(cell->work[1].cpu_ms, 21.0);
  ASSERT_EQ(cell->rounds.size(), 2u);
  EXPECT_EQ(cell->rounds[0].pixels_routed, 4096u);
  EXPECT_EQ(cell->rounds[0].rays_received, 250u);
  EXPECT_EQ(cell->rounds[1].rows_cast, 20u);

  const FinishedPixels p = sample_pixels();
  absl::StatusOr<FinishedPixels> pixels = decode_finished(encode(p));
  ASSERT_TRUE(pixels.ok()) << pixels.status();
  EXPECT_EQ(pixels->pixels, p.pixels);
  EXPECT_EQ(pixels->primid, p.primid);
  EXPECT_EQ(pixels->rgb, p.rgb);
  EXPECT_EQ(pixels->t, p.t);

  const std::vector<RayBatch> sent = sample_batches();
  absl::StatusOr<std::vector<RayBatch>> batches = decode_batches(encode_batches(9, sent), 9, 4096, 2);
  ASSERT_TRUE(batches.ok()) << batches.status();
  ASSERT_EQ(batches->size(), 2u);
  EXPECT_EQ((*batches)[0].to_cell, 1u);
  EXPECT_EQ((*batches)[0].from_cell, 0u);
  EXPECT_EQ((*batches)[0].ids, sent[0].ids);
  EXPECT_EQ((*batches)[1].ids, sent[1].ids);
}

TEST(Messages, TruncatedOrLongerMessagesAreDataLoss) {
  expect_truncations_refused(encode(sample_setup()), decode_setup, "setup");
  expect_truncations_refused(encode(sample_part()), decode_mesh, "mesh part");
  expect_truncations_refused(encode(sample_command()), decode_command, "command");
  expect_truncations_refused(encode(sample_cell_report()), decode_cell_report, "cell report");
  expect_truncations_refused(encode(sample_pixels()), decode_finished, "finished pixels");
  WorkerReport w;
  w.device = "llvmpipe";
  w.replicas = {{1, 2, 3}};
  expect_truncations_refused(encode(w), decode_worker_report, "worker report");
  expect_truncations_refused(
      encode_batches(9, sample_batches()),
      [](std::span<const std::byte> b) { return decode_batches(b, 9, 4096, 2); }, "ray batches");
}

TEST(Messages, CorruptMessagesAreDataLossNeverACrash) {
  expect_corruptions_survived(encode(sample_setup()), decode_setup);
  expect_corruptions_survived(encode(sample_part()), decode_mesh);
  expect_corruptions_survived(encode(sample_command()), decode_command);
  expect_corruptions_survived(encode(sample_cell_report()), decode_cell_report);
  expect_corruptions_survived(encode(sample_pixels()), decode_finished);
  // Spoilt batches may also name another frame (INTERNAL) or a pixel beyond the frame
  // (INVALID_ARGUMENT); nothing else, and never a crash.
  std::mt19937 rng(11);
  const std::vector<std::byte> batches = encode_batches(9, sample_batches());
  for (int trial = 0; trial < 2000; ++trial) {
    std::vector<std::byte> spoilt = batches;
    spoilt[rng() % spoilt.size()] = static_cast<std::byte>(rng() & 0xff);
    const absl::StatusCode code = decode_batches(spoilt, 9, 4096, 2).status().code();
    EXPECT_TRUE(code == absl::StatusCode::kOk || code == absl::StatusCode::kDataLoss ||
                code == absl::StatusCode::kInternal ||
                code == absl::StatusCode::kInvalidArgument)
        << code;
  }
}

TEST(Messages, ACountBeyondTheBytesAllocatesNothing) {
  // The pixel count says 2^60: refused before anything of that size is allocated.
  std::vector<std::byte> bytes = encode(sample_pixels());
  set_count(bytes, offset_of_count(bytes, 3), std::uint64_t{1} << 60);
  EXPECT_EQ(decode_finished(bytes).status().code(), absl::StatusCode::kDataLoss);
  bytes = encode(sample_part());
  set_count(bytes, offset_of_count(bytes, 4), std::numeric_limits<std::uint64_t>::max());
  EXPECT_EQ(decode_mesh(bytes).status().code(), absl::StatusCode::kDataLoss);
}

TEST(Messages, InconsistentFieldsAreDataLoss) {
  // A part whose triangle names a vertex it does not have.
  scene::Mesh part = sample_part();
  part.triangles[1].z = 4;
  EXPECT_EQ(decode_mesh(encode(part)).status().code(), absl::StatusCode::kDataLoss);
  // Normals for some vertices only.
  part = sample_part();
  part.normals.pop_back();
  EXPECT_EQ(decode_mesh(encode(part)).status().code(), absl::StatusCode::kDataLoss);
  // A setup for three workers with two cells.
  worker::Setup setup = sample_setup();
  setup.workers = 3;
  setup.ranks = {1, 3, 4};
  EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss);
  // Owners that leave a worker without a cell, name one beyond the workers, or are not one a
  // cell.
  for (const std::vector<std::uint32_t>& owners :
       {std::vector<std::uint32_t>{1, 1}, {0, 2}, {0, 1, 1}}) {
    setup = sample_setup();
    setup.owners = owners;
    EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss)
        << owners.size();
  }
  // A setup whose workers are not one a cell.
  setup = sample_setup();
  setup.ranks.pop_back();
  EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss);
  // A tree whose walk loops (a child above its parent) or ends in no cell.
  setup = sample_setup();
  setup.tree.nodes[0].right = 0;
  EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss);
  setup = sample_setup();
  setup.tree.nodes[2].cell = 2;
  EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss);
  // Finished pixels whose arrays disagree.
  FinishedPixels pixels = sample_pixels();
  pixels.z.pop_back();
  EXPECT_EQ(decode_finished(encode(pixels)).status().code(), absl::StatusCode::kDataLoss);
}

TEST(Messages, BoolsAndEnumsOutsideTheirValuesAreDataLoss) {
  // Without a split or a placement, the command's last flag (local continuation) is followed by
  // their three counts (the split's owners and cells, the placement's cells); a 2 there is no
  // bool.
  Command plain = sample_command();
  plain.split = {};
  plain.placement = {};
  std::vector<std::byte> bytes = encode(plain);
  bytes[bytes.size() - 1 - 3 * sizeof(std::uint64_t)] = std::byte{2};
  EXPECT_EQ(decode_command(bytes).status().code(), absl::StatusCode::kDataLoss);
  // Its first four bytes are the kind.
  bytes = encode(sample_command());
  const std::uint32_t kind = 7;
  std::memcpy(bytes.data(), &kind, sizeof(kind));
  EXPECT_EQ(decode_command(bytes).status().code(), absl::StatusCode::kDataLoss);
  worker::Setup setup = sample_setup();
  setup.traversals.push_back(static_cast<scene::Traversal>(9));
  EXPECT_EQ(decode_setup(encode(setup)).status().code(), absl::StatusCode::kDataLoss);
  Command command = sample_command();
  command.request.strategy = static_cast<Strategy>(5);
  EXPECT_EQ(decode_command(encode(command)).status().code(), absl::StatusCode::kDataLoss);
}

TEST(Messages, BatchesOfAnotherFrameSizeOrCellCountAreRefused) {
  const std::vector<RayBatch> batches = {{1, 0, {1, 2, 3}}};
  EXPECT_EQ(decode_batches(encode_batches(8, batches), 9, 4096, 2).status().code(),
            absl::StatusCode::kInternal);
  EXPECT_EQ(decode_batches(encode_batches(9, batches), 9, 3, 2).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(decode_batches(encode_batches(9, batches), 9, 4096, 1).status().code(),
            absl::StatusCode::kDataLoss);
  const std::vector<std::byte> frame_only(4);
  EXPECT_EQ(decode_batches(frame_only, 9, 4096, 2).status().code(), absl::StatusCode::kDataLoss);
}

// A round's message carries its totals and the receiver's batches, and a message too short for
// its totals is no message: the worker that gets one fails the frame everywhere.
TEST(Messages, RoundMessagesRoundTripAndNeedTheirTotals) {
  const std::vector<RayBatch> batches = {{1, 0, {1, 2, 3}}};
  const RoundMessage sent{17, true, encode_batches(9, batches)};
  const absl::StatusOr<RoundMessage> got = decode_round(encode_round(sent));
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->rays_sent, 17u);
  EXPECT_TRUE(got->failed);
  EXPECT_EQ(got->batches, sent.batches);
  const absl::StatusOr<RoundMessage> empty = decode_round(encode_round({0, false, {}}));
  ASSERT_TRUE(empty.ok());
  EXPECT_FALSE(empty->failed);
  EXPECT_TRUE(empty->batches.empty());
  const std::vector<std::byte> short_of_totals(12);
  EXPECT_EQ(decode_round(short_of_totals).status().code(), absl::StatusCode::kDataLoss);

  RoundTotals totals;
  EXPECT_TRUE(totals.over());  // no ray left
  totals.rays_sent = 3;
  EXPECT_FALSE(totals.over());
  totals.failed = 1;
  EXPECT_TRUE(totals.over());
}

// A split or placement that names a worker the cluster does not have, pieces out of order, or
// a cell whose first holder is not its own worker, is no message.
TEST(Messages, InconsistentSplitsAndPlacementsAreDataLoss) {
  Command c = sample_command();
  c.split.cells[0].workers = {2, 0};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  c = sample_command();
  c.split.cells[0].ends = {307200, 1000};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  c = sample_command();
  c.split.cells[0].workers = {1};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  c = sample_command();
  c.placement.holders[1] = {};  // a cell without a primary
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  // Owners beyond the cells (there are no more workers than cells), or not one a cell.
  c = sample_command();
  c.split.owners = {0, 7};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  c = sample_command();
  c.split.owners = {0};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
  c = sample_command();
  c.placement.holders[0] = {0, 5};
  EXPECT_EQ(decode_command(encode(c)).status().code(), absl::StatusCode::kDataLoss);
}

TEST(Messages, StrategyNamesRoundTrip) {
  for (Strategy s : {Strategy::kRayPassing, Strategy::kSortLast}) {
    absl::StatusOr<Strategy> parsed = parse_strategy(to_string(s));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, s);
  }
  const absl::StatusOr<Strategy> bogus = parse_strategy("bogus");
  EXPECT_EQ(bogus.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bogus.status().message().find("passing or sort-last"), std::string_view::npos);
}

}  // namespace
}  // namespace shardcast::worker
