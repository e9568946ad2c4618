#include "worker/worker_rank.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <fstream>
#include <memory>
#include <optional>

#include "gpu/renderer.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "scene/timing.h"
#include "worker/cell_frame.h"
#include "worker/collectives.h"
#include "worker/messages.h"

namespace shardcast::worker {
namespace {

// The worker's loaded state; what failed to load is a status every frame reports.
struct LoadedCell {
  absl::Status status;
  std::unique_ptr<gpu::Renderer> renderer;
  std::unique_ptr<gpu::GpuScene> scene;  // null for a cell without triangles; dies first
  WorkerReport report;
};

absl::StatusOr<scene::Mesh> receive_part() {
  MPI_Status probe;
  MPI_Probe(kMasterRank, 0, MPI_COMM_WORLD, &probe);
  int count = 0;
  MPI_Get_count(&probe, MPI_BYTE, &count);
  std::vector<std::byte> bytes(static_cast<std::size_t>(count));
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Irecv(bytes.data(), count, MPI_BYTE, kMasterRank, 0, MPI_COMM_WORLD, &request);
  wait_yielding(request);
  return decode_mesh(bytes);
}

void load(const Setup& setup, std::uint32_t cell, LoadedCell& loaded) {
  const Clock::time_point start = Clock::now();
  const scene::Bounds3d& box = setup.tree.cells[cell];
  const glm::dvec3 margin(gpu::cell_margin(setup.tree.root_box));
  int can_read =
      !setup.send_parts && std::ifstream(setup.scene_path, std::ios::binary).good() ? 1 : 0;
  MPI_Request request = MPI_REQUEST_NULL;
  MPI_Igather(&can_read, 1, MPI_INT, nullptr, 0, MPI_INT, kMasterRank, MPI_COMM_WORLD, &request);
  wait_yielding(request);
  absl::StatusOr<scene::Mesh> part =
      can_read ? scene::read_ply_in_box(setup.scene_path,
                                        scene::Bounds3d(box.lo - margin, box.hi + margin))
               : receive_part();
  if (!part.ok()) {
    loaded.status = part.status();
    return;
  }
  loaded.report.triangles = part->triangle_count();
  absl::StatusOr<std::unique_ptr<gpu::Renderer>> renderer = gpu::Renderer::create();
  if (!renderer.ok()) {
    loaded.status = renderer.status();
    return;
  }
  loaded.renderer = *std::move(renderer);
  loaded.report.device = loaded.renderer->device().renderer;
  if (part->triangle_count() > 0) {
    gpu::SceneUploadOptions options;
    options.scene_box = setup.tree.root_box;
    options.cluster_cells = setup.tree.cells;
    options.cluster_cell = cell;
    options.origin = setup.origin;
    options.grid.density = setup.grid_density;
    options.traversals = setup.traversals;
    options.memory_budget = setup.memory_budget;
    absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene =
        loaded.renderer->upload(*part, options);
    if (!scene.ok()) {
      loaded.status = absl::Status(scene.status().code(),
                                   fmt::format("cell {} ({} triangles): {}", cell,
                                               part->triangle_count(),
                                               std::string(scene.status().message())));
      return;
    }
    loaded.scene = *std::move(scene);
    loaded.report.gpu_bytes = loaded.scene->uploaded_bytes();
    for (const gpu::FrameSettings& settings : setup.warm) {
      if (absl::Status warmed = loaded.renderer->warm(*loaded.scene, settings); !warmed.ok()) {
        loaded.status = warmed;
        return;
      }
    }
  }
  loaded.report.load_ms = milliseconds_since(start);
}

// One frame's part; fills `report` and `finished`. Takes part in every round's exchange even
// after a failure, so the other workers see it and stop too.
void render_part(const Command& command, const Setup& setup, std::uint32_t cell,
                 MPI_Comm workers, LoadedCell& loaded, CellReport& report,
                 FinishedPixels& finished) {
  const Clock::time_point start = Clock::now();
  absl::Status status = loaded.status;
  std::optional<scene::RayRouter> router;
  std::unique_ptr<CellFrame> frame;
  if (status.ok()) {
    absl::StatusOr<scene::RayRouter> created =
        scene::RayRouter::create(setup.tree, setup.origin, command.camera);
    if (created.ok()) {
      router.emplace(*std::move(created));
      frame = std::make_unique<CellFrame>(*loaded.renderer, loaded.scene.get(), cell, *router,
                                          command.settings, command.strategy,
                                          command.overlap);
      frame->start();
    } else {
      status = created.status();
    }
  }
  const std::uint32_t cells = setup.cells;
  const std::uint32_t pixels = command.camera.width * command.camera.height;
  for (std::uint32_t round = 0;; ++round) {
    std::vector<std::vector<std::byte>> outgoing(cells);
    std::uint64_t rays_sent = 0;
    if (status.ok() && frame->has_rays()) {
      absl::StatusOr<std::vector<std::vector<std::uint32_t>>> passed = frame->cast_round();
      if (passed.ok()) {
        for (std::uint32_t to = 0; to < cells; ++to) {
          if ((*passed)[to].empty()) continue;
          outgoing[to] = encode_batch(command.frame, (*passed)[to]);
          rays_sent += (*passed)[to].size();
          report.bytes_sent += outgoing[to].size();
          ++report.messages_sent;
        }
      } else {
        status = passed.status();
      }
    }
    if (command.strategy == Strategy::kSortLast) break;  // one round, nothing to exchange
    const Clock::time_point wait_start = Clock::now();
    const std::vector<std::vector<std::byte>> incoming = all_to_all_bytes(workers, outgoing);
    std::uint64_t totals[2] = {rays_sent, status.ok() ? 0u : 1u};
    MPI_Request request = MPI_REQUEST_NULL;
    MPI_Iallreduce(MPI_IN_PLACE, totals, 2, MPI_UINT64_T, MPI_SUM, workers, &request);
    wait_yielding(request);
    report.idle_ms += milliseconds_since(wait_start);
    for (std::uint32_t from = 0; from < cells && status.ok(); ++from) {
      if (incoming[from].empty()) continue;
      absl::StatusOr<std::vector<std::uint32_t>> ids =
          decode_batch(incoming[from], command.frame, pixels);
      status = ids.ok() ? frame->receive(*ids, from) : ids.status();
    }
    // Every rank sees the same totals, so every rank leaves at the same round.
    if (totals[0] == 0 || totals[1] != 0) break;
    // A ray enters each convex cell at most once.
    if (round > cells + 1 && status.ok()) {
      status = absl::InternalError(
          fmt::format("ray passing did not end after {} rounds", round + 1));
    }
  }
  if (frame) {
    report.frame = frame->stats();
    finished = frame->finished();
  }
  report.status = WireStatus::of(status);
  report.busy_ms = milliseconds_since(start) - report.idle_ms;
}

// A setup that does not decode ends the job: the master and this worker disagree on the protocol.
Setup receive_setup(int rank) {
  const std::vector<std::byte> setup_bytes = broadcast_bytes(MPI_COMM_WORLD, kMasterRank, {});
  absl::StatusOr<Setup> setup = decode_setup(setup_bytes);
  if (!setup.ok()) {
    spdlog::error("worker {}: {}", rank, std::string(setup.status().message()));
    MPI_Abort(MPI_COMM_WORLD, 1);
  }
  return *std::move(setup);
}

void load_and_report(const Setup& setup, std::uint32_t cell, LoadedCell& loaded) {
  load(setup, cell, loaded);
  loaded.report.status = WireStatus::of(loaded.status);
  gather_bytes(MPI_COMM_WORLD, kMasterRank, encode(loaded.report));
}

}  // namespace

int run_worker_rank() {
  int rank = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm workers = MPI_COMM_NULL;
  MPI_Comm_split(MPI_COMM_WORLD, 1, rank, &workers);

  Setup setup = receive_setup(rank);
  if (setup.cells == 0) {  // the master gave up before starting the workers
    MPI_Comm_free(&workers);
    return 0;
  }
  const auto cell = static_cast<std::uint32_t>(rank - 1);
  auto loaded = std::make_unique<LoadedCell>();
  load_and_report(setup, cell, *loaded);

  for (;;) {
    const std::vector<std::byte> command_bytes =
        broadcast_bytes(MPI_COMM_WORLD, kMasterRank, {});
    absl::StatusOr<Command> command = decode_command(command_bytes);
    if (!command.ok()) {
      spdlog::error("worker {}: {}", rank, std::string(command.status().message()));
      MPI_Abort(MPI_COMM_WORLD, 1);
    }
    if (command->kind == CommandKind::kShutdown) break;
    if (command->kind == CommandKind::kOpen) {
      setup = receive_setup(rank);
      loaded = std::make_unique<LoadedCell>();  // the old cell's GPU memory goes first
      load_and_report(setup, cell, *loaded);
      continue;
    }
    CellReport report;
    FinishedPixels finished;
    render_part(*command, setup, cell, workers, *loaded, report, finished);
    gather_bytes(MPI_COMM_WORLD, kMasterRank, encode(report));
    gather_bytes(MPI_COMM_WORLD, kMasterRank, encode(finished));
  }
  MPI_Comm_free(&workers);
  return 0;
}

}  // namespace shardcast::worker
