#include "worker/worker_rank.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <optional>

#include "gpu/renderer.h"
#include "scene/ply.h"
#include "scene/ray_routing.h"
#include "scene/timing.h"
#include "worker/messages.h"
#include "worker/part_frame.h"
#include "worker/transport.h"

namespace shardcast::worker {
namespace {

// A cell (a BSP leaf) this worker holds: one of its own, or a replica of another worker's.
struct HeldCell {
  std::uint32_t cell = 0;
  std::uint64_t triangles = 0;
  std::unique_ptr<gpu::GpuScene> scene;  // null for a cell without triangles
};

// The worker's loaded state; what failed to load is a status every frame reports.
struct LoadedCell {
  absl::Status status;
  std::unique_ptr<gpu::Renderer> renderer;
  std::vector<HeldCell> cells;  // its own first; they die before the renderer
  std::size_t own = 0;          // of `cells`, its own (the first ones)
  WorkerReport report;
};

// The parts of `cells`, read from the file by box or, for a worker that cannot read it (or is
// told to be sent its parts), received from the master in the same order. The worker first
// tells the master (a reply to command `sequence`) which it is. nullopt where the master moved
// on meanwhile (a command is waiting). `runs_read`, where given, gets the face index's runs the
// parts' reads parsed, of the index's runs.
std::optional<std::vector<absl::StatusOr<scene::Mesh>>> read_parts(
    const Setup& setup, std::uint64_t sequence, std::span<const std::uint32_t> cells,
    scene::PlyRunsRead* runs_read = nullptr) {
  const glm::dvec3 margin(gpu::cell_margin(setup.tree.root_box));
  const bool readable =
      !setup.send_parts && std::ifstream(setup.scene_path, std::ios::binary).good();
  const std::byte can_read = readable ? std::byte{1} : std::byte{0};
  if (send_reply(sequence, std::span(&can_read, 1)) == WaitEnd::kGivenUp) return std::nullopt;
  std::vector<absl::StatusOr<scene::Mesh>> parts;
  for (std::uint32_t cell : cells) {
    const scene::Bounds3d& box = setup.tree.cells[cell];
    if (can_read == std::byte{1}) {
      scene::PlyRunsRead part_runs;
      parts.push_back(scene::read_ply_in_box(setup.scene_path,
                                             scene::Bounds3d(box.lo - margin, box.hi + margin),
                                             &setup.face_index, &part_runs));
      if (runs_read != nullptr) {
        runs_read->read += part_runs.read;
        runs_read->of = part_runs.of;
      }
      continue;
    }
    std::optional<std::vector<std::byte>> bytes = receive_part();
    if (!bytes) return std::nullopt;
    parts.push_back(decode_mesh(*bytes));
  }
  return parts;
}

// Cell `cell`'s upload (null for no triangles) under `budget`, its kernels warmed.
absl::StatusOr<std::unique_ptr<gpu::GpuScene>> upload_cell(const Setup& setup, std::uint32_t cell,
                                                           const scene::Mesh& part,
                                                           gpu::Renderer& renderer,
                                                           std::uint64_t budget) {
  if (part.triangle_count() == 0) return std::unique_ptr<gpu::GpuScene>();
  gpu::SceneUploadOptions options;
  options.scene_box = setup.tree.root_box;
  options.cluster_cells = setup.tree.cells;
  options.cluster_cell = cell;
  options.origin = setup.origin;
  options.grid.density = setup.grid_density;
  options.traversals = setup.traversals;
  options.memory_budget = budget;
  absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene = renderer.upload(part, options);
  if (!scene.ok()) {
    return absl::Status(scene.status().code(),
                        fmt::format("cell {} ({} triangles): {}", cell, part.triangle_count(),
                                    std::string(scene.status().message())));
  }
  for (const gpu::FrameSettings& settings : setup.warm) {
    if (absl::Status warmed = renderer.warm(**scene, settings); !warmed.ok()) return warmed;
  }
  return scene;
}

// Every held scene's budget less the other held scenes' footprints (each holds no more maps
// than its footprint counts), so that a frame's targets are checked against all of them.
void share_budget(const Setup& setup, LoadedCell& loaded) {
  if (setup.memory_budget == 0) return;
  std::uint64_t held = 0;
  for (const HeldCell& c : loaded.cells) held += c.scene ? c.scene->footprint_bytes() : 0;
  for (HeldCell& c : loaded.cells) {
    if (!c.scene) continue;
    const std::uint64_t others = held - c.scene->footprint_bytes();
    c.scene->set_memory_budget(setup.memory_budget > others ? setup.memory_budget - others : 1);
  }
}

// Loads this worker's own cells: the leaves the setup's owners give it. False where the master
// moved on before the parts came.
bool load(const Setup& setup, std::uint64_t sequence, std::uint32_t worker, LoadedCell& loaded) {
  const Clock::time_point start = Clock::now();
  std::vector<std::uint32_t> own;
  for (std::uint32_t c = 0; c < setup.owners.size(); ++c) {
    if (setup.owners[c] == worker) own.push_back(c);
  }
  scene::PlyRunsRead runs_read;
  std::optional<std::vector<absl::StatusOr<scene::Mesh>>> parts =
      read_parts(setup, sequence, own, &runs_read);
  if (!parts) return false;
  loaded.report.read_ms = milliseconds_since(start);
  loaded.report.face_runs_read = runs_read.read;
  loaded.report.face_runs = runs_read.of;
  for (const absl::StatusOr<scene::Mesh>& part : *parts) {
    if (!part.ok()) {
      loaded.status = part.status();
      return true;
    }
  }
  absl::StatusOr<std::unique_ptr<gpu::Renderer>> renderer = gpu::Renderer::create();
  if (!renderer.ok()) {
    loaded.status = renderer.status();
    return true;
  }
  loaded.renderer = *std::move(renderer);
  loaded.report.device = loaded.renderer->device().renderer;
  for (std::size_t k = 0; k < own.size(); ++k) {
    const scene::Mesh& part = *(*parts)[k];
    // A leaf's budget is what the leaves before it left.
    const std::uint64_t held = loaded.report.gpu_bytes;
    std::uint64_t budget = setup.memory_budget;
    if (budget != 0) budget = budget > held ? budget - held : 1;
    absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene =
        upload_cell(setup, own[k], part, *loaded.renderer, budget);
    if (!scene.ok()) {
      loaded.status = scene.status();
      return true;
    }
    const std::uint64_t bytes = *scene ? (*scene)->footprint_bytes() : 0;
    loaded.report.triangles += part.triangle_count();
    loaded.report.gpu_bytes += bytes;
    loaded.report.own.push_back({own[k], part.triangle_count(), bytes});
    if (*scene) {
      loaded.report.bvh_bytes += (*scene)->bvh_bytes();
      loaded.report.build_ms += (*scene)->build_ms();
      loaded.report.bvh_build_ms += (*scene)->bvh_build_ms();
      loaded.report.upload_ms += (*scene)->upload_ms();
    }
    loaded.cells.push_back({own[k], part.triangle_count(), *std::move(scene)});
  }
  loaded.own = loaded.cells.size();
  share_budget(setup, loaded);
  loaded.report.load_ms = milliseconds_since(start);
  loaded.report.peak_rss_bytes = peak_rss_bytes();
  loaded.report.anonymous_rss_bytes = anonymous_rss_bytes();
  return true;
}

// The leaves `placement` gives this worker (its own and its replicas), in place of those it
// held: a leaf it holds already stays loaded (whatever it was before: a replica that becomes
// its own, as a leaf migrates), the others go, and those it lacks are read and uploaded. A
// leaf that does not load (over the budget, a part that cannot be read) is left out and
// logged: the master plans by what the workers report they hold, and never gives a worker's
// last copy of a leaf away before another holder has reported it. False where the master moved
// on meanwhile.
bool hold(const Setup& setup, std::uint64_t sequence, const Placement& placement,
          std::uint32_t worker, LoadedCell& loaded) {
  const Clock::time_point start = Clock::now();
  const std::vector<std::uint32_t> wanted = placement.cells_of(worker);
  // What goes, goes first: its memory is the new leaves'.
  std::erase_if(loaded.cells, [&](const HeldCell& c) {
    return std::find(wanted.begin(), wanted.end(), c.cell) == wanted.end();
  });
  std::vector<std::uint32_t> missing;
  for (std::uint32_t cell : wanted) {
    if (std::none_of(loaded.cells.begin(), loaded.cells.end(),
                     [&](const HeldCell& c) { return c.cell == cell; })) {
      missing.push_back(cell);
    }
  }
  // Every part is read before any is uploaded. Reading and uploading one part at a time (so the
  // host holds one replica's triangles, not all) measured 25-40 % more CPU a frame at 8 workers
  // on llvmpipe, for the same scenes: where the allocator then puts the uploads matters to the
  // casts. The parts go when the leaves are up.
  std::optional<std::vector<absl::StatusOr<scene::Mesh>>> read =
      read_parts(setup, sequence, missing);
  if (!read) return false;
  std::vector<absl::StatusOr<scene::Mesh>>& parts = *read;
  if (!loaded.status.ok() || !loaded.renderer) return true;
  for (std::size_t k = 0; k < missing.size(); ++k) {
    std::uint64_t held = 0;
    for (const HeldCell& c : loaded.cells) held += c.scene ? c.scene->footprint_bytes() : 0;
    absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene =
        absl::ResourceExhaustedError("the budget is spent");
    if (!parts[k].ok()) {
      scene = parts[k].status();
    } else if (setup.memory_budget == 0 || held < setup.memory_budget) {
      scene = upload_cell(setup, missing[k], *parts[k], *loaded.renderer,
                          setup.memory_budget == 0 ? 0 : setup.memory_budget - held);
    }
    if (!scene.ok()) {
      spdlog::warn("worker {}: no copy of cell {}: {}", worker + 1, missing[k],
                   std::string(scene.status().message()));
      continue;
    }
    loaded.cells.push_back({missing[k], parts[k]->triangle_count(), *std::move(scene)});
  }
  // Its own leaves first, each list in increasing order, and the report's lists the same.
  const std::vector<std::uint32_t> own = placement.own_cells(worker);
  const auto is_own = [&](std::uint32_t cell) {
    return std::find(own.begin(), own.end(), cell) != own.end();
  };
  std::sort(loaded.cells.begin(), loaded.cells.end(), [&](const HeldCell& a, const HeldCell& b) {
    const bool a_own = is_own(a.cell), b_own = is_own(b.cell);
    return a_own != b_own ? a_own : a.cell < b.cell;
  });
  loaded.own = 0;
  loaded.report.own.clear();
  loaded.report.replicas.clear();
  loaded.report.triangles = 0;
  loaded.report.gpu_bytes = 0;
  for (const HeldCell& c : loaded.cells) {
    const CellUpload upload{c.cell, c.triangles, c.scene ? c.scene->footprint_bytes() : 0};
    if (is_own(c.cell)) {
      ++loaded.own;
      loaded.report.own.push_back(upload);
      loaded.report.triangles += c.triangles;
      loaded.report.gpu_bytes += upload.gpu_bytes;
    } else {
      loaded.report.replicas.push_back(upload);
    }
  }
  share_budget(setup, loaded);
  spdlog::info("worker {}: {} leaves of its own and {} replicas ({} in all), {} read, in {:.0f} ms",
               worker + 1, loaded.report.own.size(), loaded.report.replicas.size(),
               gpu::format_bytes(loaded.report.held_bytes()), missing.size(),
               milliseconds_since(start));
  return true;
}

// The rays the round's messages pass in (encode_batches's bytes, by sending worker), counted
// into `rays_received`.
absl::Status receive(PartFrame& part, const std::vector<std::vector<std::byte>>& incoming,
                     const Command& command, const Setup& setup, std::uint64_t& rays_received) {
  const std::uint32_t pixels = command.request.camera.width * command.request.camera.height;
  const auto cells = static_cast<std::uint32_t>(setup.tree.cell_count());
  for (std::uint32_t from = 0; from < incoming.size(); ++from) {
    if (incoming[from].empty()) continue;
    absl::StatusOr<std::vector<RayBatch>> received =
        decode_batches(incoming[from], command.frame, pixels, cells);
    if (!received.ok()) return received.status();
    if (absl::Status status = part.receive(*received, from, rays_received); !status.ok()) {
      return status;
    }
  }
  return absl::OkStatus();
}

// One round's exchange with every worker: the round's message to each (its totals and the
// batches for it) and theirs in, their batches' bytes left in `incoming`. Nothing where the
// frame was given up (the master sent a command meanwhile).
std::optional<RoundTotals> exchange(const Command& command, const Setup& setup,
                                    std::uint32_t worker, std::uint32_t round,
                                    const PartFrame::Casts& casts, bool failed, CellReport& report,
                                    std::vector<std::vector<std::byte>>& incoming,
                                    absl::Status& status) {
  const std::uint32_t workers = setup.workers;
  std::vector<std::vector<std::byte>> outgoing(workers);
  for (std::uint32_t to = 0; to < workers; ++to) {
    RoundMessage message{casts.rays_sent, failed, {}};
    if (!casts.batches[to].empty()) {
      message.batches = encode_batches(command.frame, casts.batches[to]);
      report.bytes_sent += message.batches.size();
      ++report.messages_sent;
    }
    outgoing[to] = encode_round(message);
  }
  const Clock::time_point wait_start = Clock::now();
  const double wait_cpu_start = process_cpu_ms();
  std::optional<std::vector<std::vector<std::byte>>> exchanged =
      exchange_round(setup.ranks, worker, command.frame, round, std::move(outgoing));
  report.wait_cpu_ms += process_cpu_ms() - wait_cpu_start;
  if (!exchanged) return std::nullopt;
  incoming = *std::move(exchanged);
  RoundTotals totals;
  for (std::uint32_t from = 0; from < workers; ++from) {
    absl::StatusOr<RoundMessage> message = decode_round(incoming[from]);
    if (!message.ok()) {
      ++totals.failed;  // the frame fails everywhere
      status.Update(absl::InternalError(
          fmt::format("worker {} sent a round message without its totals", from + 1)));
      incoming[from].clear();
      continue;
    }
    totals.rays_sent += message->rays_sent;
    totals.failed += message->failed ? 1 : 0;
    incoming[from] = std::move(message->batches);
  }
  report.idle_ms += milliseconds_since(wait_start);
  return totals;
}

// One frame's part; fills `report` and `finished`. Takes part in every round's exchange even
// after a failure, so the other workers see it and stop too. False where the frame was given
// up (the master sent a command meanwhile): nothing is to be reported.
bool render_part(const Command& command, const Setup& setup, std::uint32_t worker,
                 LoadedCell& loaded, CellReport& report, FinishedPixels& finished) {
  const Clock::time_point start = Clock::now();
  const double cpu_start = process_cpu_ms();
  absl::Status status = loaded.status;
  std::vector<HeldScene> held;
  for (const HeldCell& c : loaded.cells) held.push_back({c.cell, c.scene.get()});
  std::optional<PartFrame> part;  // none where the cells did not load
  if (status.ok()) {
    part.emplace(*loaded.renderer, command.request, command.split, worker);
    status = part->start(setup.tree, setup.origin, held, report.frame.routing_ms);
  }
  for (std::uint32_t round = 0;; ++round) {
    PartFrame::Casts casts;
    if (part) {
      casts = part->cast_round(setup.workers, status);
    } else {
      casts.batches.resize(setup.workers);
    }
    report.frame.rounds += casts.cast_any ? 1 : 0;
    RoundWork& work = report.rounds.emplace_back(casts.work);
    if (round == 0 && part) work.pixels_routed = part->pixels_routed();
    if (command.request.strategy == Strategy::kSortLast) break;  // one round, nothing to exchange
    std::vector<std::vector<std::byte>> incoming;
    const std::optional<RoundTotals> totals =
        exchange(command, setup, worker, round, casts, !status.ok(), report, incoming, status);
    if (!totals) return false;
    if (status.ok() && part) status = receive(*part, incoming, command, setup, work.rays_received);
    // Every rank sees the same totals, so every rank leaves at the same round.
    if (totals->over()) break;
    // A ray enters each convex cell at most once.
    if (round > setup.tree.cell_count() + 1 && status.ok()) {
      status =
          absl::InternalError(fmt::format("ray passing did not end after {} rounds", round + 1));
    }
  }
  if (part) part->add_to(report, finished);
  report.status = WireStatus::of(status);
  report.busy_ms = milliseconds_since(start) - report.idle_ms;
  report.cpu_ms = process_cpu_ms() - cpu_start;
  return true;
}

// A message that does not decode ends the job: the master and this worker disagree on the
// protocol.
[[noreturn]] void protocol_error(int rank, const absl::Status& status) {
  spdlog::error("worker {}: {}", rank, std::string(status.message()));
  MPI_Abort(MPI_COMM_WORLD, 1);
  std::abort();
}

// Loads this worker's cells and replies with its report; false where the master moved on.
bool load_and_report(const Setup& setup, std::uint64_t sequence, std::uint32_t worker,
                     LoadedCell& loaded) {
  if (!load(setup, sequence, worker, loaded)) return false;
  loaded.report.status = WireStatus::of(loaded.status);
  return send_reply(sequence, encode(loaded.report)) == WaitEnd::kDone;
}

}  // namespace

WorkerExit run_worker_rank() {
  int rank = 0;
  int world = 0;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &world);
  Setup setup;
  std::uint32_t worker = 0;
  auto loaded = std::make_unique<LoadedCell>();
  // Where a rank was lost, MPI_Finalize would wait for it forever.
  const auto leave = [&](int code, bool world_intact) {
    return WorkerExit{code,
                      world_intact && (setup.workers == 0 ||
                                       setup.ranks.size() + 1 == static_cast<std::size_t>(world))};
  };
  for (;;) {
    std::optional<std::vector<std::byte>> bytes = receive_command();
    if (!bytes) {
      spdlog::error("worker {}: the master has been silent for {:.0f} s: it is gone; exiting", rank,
                    setup.master_silence_s);
      return {kExitMasterGone, false};
    }
    absl::StatusOr<Command> command = decode_command(*bytes);
    if (!command.ok()) protocol_error(rank, command.status());
    switch (command->kind) {
      case CommandKind::kShutdown:
        // The answer tells the master this rank is leaving (a stopped one never answers).
        send_reply(command->sequence, {});
        return leave(0, command->world_intact);
      case CommandKind::kDrop:
        spdlog::warn("worker {}: dropped by the master (it was taken for lost); exiting", rank);
        return {kExitDropped, false};
      case CommandKind::kOpen: {
        std::optional<std::vector<std::byte>> setup_bytes = receive_command();
        if (!setup_bytes) continue;
        absl::StatusOr<Setup> next = decode_setup(*setup_bytes);
        if (!next.ok()) protocol_error(rank, next.status());
        setup = *std::move(next);
        if (setup.workers == 0)
          return leave(0, true);  // the master gave up before any scene loaded
        const auto self = std::find(setup.ranks.begin(), setup.ranks.end(), rank);
        if (self == setup.ranks.end()) {
          spdlog::warn("worker {}: not among the master's workers any more; exiting", rank);
          return {kExitDropped, false};
        }
        worker = static_cast<std::uint32_t>(self - setup.ranks.begin());
        set_master_silence_limit(std::chrono::duration<double>(setup.master_silence_s));
        loaded = std::make_unique<LoadedCell>();  // the old cells' GPU memory goes first
        load_and_report(setup, command->sequence, worker, *loaded);
        continue;
      }
      case CommandKind::kHold:
        if (hold(setup, command->sequence, command->placement, worker, *loaded)) {
          loaded->report.status = WireStatus::of(loaded->status);
          send_reply(command->sequence, encode(loaded->report));
        }
        continue;
      case CommandKind::kFrame: {
        CellReport report;
        FinishedPixels finished;
        if (render_part(*command, setup, worker, *loaded, report, finished) &&
            send_reply(command->sequence, encode(report)) == WaitEnd::kDone) {
          send_reply(command->sequence, encode(finished));
        }
        continue;
      }
    }
  }
}

}  // namespace shardcast::worker
