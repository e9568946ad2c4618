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
#include "worker/cell_frame.h"
#include "worker/messages.h"
#include "worker/transport.h"

namespace shardcast::worker {
namespace {

// A cell this worker holds: its own, or a replica of another worker's.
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
  WorkerReport report;
};

// The parts of `cells`, read from the file by box or, for a worker that cannot read it (or is
// told to be sent its parts), received from the master in the same order. The worker first
// tells the master (a reply to command `sequence`) which it is. nullopt where the master moved
// on meanwhile (a command is waiting). `runs_read`, where given, gets the first part's count of
// the face index's runs read.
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
      parts.push_back(scene::read_ply_in_box(
          setup.scene_path, scene::Bounds3d(box.lo - margin, box.hi + margin), &setup.face_index,
          parts.empty() ? runs_read : nullptr));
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

// False where the master moved on before the part came.
bool load(const Setup& setup, std::uint64_t sequence, std::uint32_t cell, LoadedCell& loaded) {
  const Clock::time_point start = Clock::now();
  const std::uint32_t own[] = {cell};
  scene::PlyRunsRead runs_read;
  std::optional<std::vector<absl::StatusOr<scene::Mesh>>> parts =
      read_parts(setup, sequence, own, &runs_read);
  if (!parts) return false;
  loaded.report.read_ms = milliseconds_since(start);
  loaded.report.face_runs_read = runs_read.read;
  loaded.report.face_runs = runs_read.of;
  absl::StatusOr<scene::Mesh> part = std::move(parts->front());
  if (!part.ok()) {
    loaded.status = part.status();
    return true;
  }
  loaded.report.triangles = part->triangle_count();
  absl::StatusOr<std::unique_ptr<gpu::Renderer>> renderer = gpu::Renderer::create();
  if (!renderer.ok()) {
    loaded.status = renderer.status();
    return true;
  }
  loaded.renderer = *std::move(renderer);
  loaded.report.device = loaded.renderer->device().renderer;
  absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene =
      upload_cell(setup, cell, *part, *loaded.renderer, setup.memory_budget);
  if (!scene.ok()) {
    loaded.status = scene.status();
    return true;
  }
  loaded.report.gpu_bytes = *scene ? (*scene)->footprint_bytes() : 0;
  loaded.report.bvh_bytes = *scene ? (*scene)->bvh_bytes() : 0;
  if (*scene) {
    loaded.report.build_ms = (*scene)->build_ms();
    loaded.report.bvh_build_ms = (*scene)->bvh_build_ms();
    loaded.report.upload_ms = (*scene)->upload_ms();
  }
  loaded.cells.push_back({cell, part->triangle_count(), *std::move(scene)});
  loaded.report.load_ms = milliseconds_since(start);
  loaded.report.peak_rss_bytes = peak_rss_bytes();
  loaded.report.anonymous_rss_bytes = anonymous_rss_bytes();
  return true;
}

// The replicas `placement` gives this worker, in place of those it held. A replica that does
// not load (over the budget, a part that cannot be read) is left out and logged: the master
// plans by what the workers report they hold. False where the master moved on meanwhile.
bool hold(const Setup& setup, std::uint64_t sequence, const Placement& placement,
          std::uint32_t cell, LoadedCell& loaded) {
  const Clock::time_point start = Clock::now();
  if (loaded.cells.size() > 1) loaded.cells.resize(1);  // the old replicas' memory goes first
  loaded.report.replicas.clear();
  const std::vector<std::uint32_t> wanted = placement.replicas_of(cell);
  // Every part is read before any is uploaded. Reading and uploading one part at a time (so the
  // host holds one replica's triangles, not all) measured 25-40 % more CPU a frame at 8 workers
  // on llvmpipe, for the same scenes: where the allocator then puts the uploads matters to the
  // casts. The parts go when the replicas are up.
  std::optional<std::vector<absl::StatusOr<scene::Mesh>>> read =
      read_parts(setup, sequence, wanted);
  if (!read) return false;
  std::vector<absl::StatusOr<scene::Mesh>>& parts = *read;
  if (!loaded.status.ok() || loaded.cells.empty()) return true;
  for (std::size_t k = 0; k < wanted.size(); ++k) {
    const std::uint32_t replica = wanted[k];
    const std::uint64_t held = loaded.report.held_bytes();
    absl::StatusOr<std::unique_ptr<gpu::GpuScene>> scene =
        absl::ResourceExhaustedError("the budget is spent");
    if (!parts[k].ok()) {
      scene = parts[k].status();
    } else if (setup.memory_budget == 0 || held < setup.memory_budget) {
      scene = upload_cell(setup, replica, *parts[k], *loaded.renderer,
                          setup.memory_budget == 0 ? 0 : setup.memory_budget - held);
    }
    if (!scene.ok()) {
      spdlog::warn("worker {}: no replica of cell {}: {}", cell + 1, replica,
                   std::string(scene.status().message()));
      continue;
    }
    const std::uint64_t bytes = *scene ? (*scene)->footprint_bytes() : 0;
    loaded.report.replicas.push_back({replica, parts[k]->triangle_count(), bytes});
    loaded.cells.push_back({replica, parts[k]->triangle_count(), *std::move(scene)});
  }
  share_budget(setup, loaded);
  spdlog::info("worker {}: {} replicas ({}) in {:.0f} ms", cell + 1, loaded.report.replicas.size(),
               gpu::format_bytes(loaded.report.held_bytes() - loaded.report.gpu_bytes),
               milliseconds_since(start));
  return true;
}

// The CellFrames of one frame's part: one for every held cell the split has this worker cast
// rays of, over the frame's router.
struct PartFrames {
  std::optional<scene::RayRouter> router;
  std::vector<std::unique_ptr<CellFrame>> frames;
  std::vector<int> frame_of;        // by cell: its frame's index, or -1
  std::uint64_t pixels_routed = 0;  // by start(): the pixels whose first cells it found

  absl::Status start(const Command& command, const Setup& setup, std::uint32_t worker,
                     LoadedCell& loaded, CellReport& report) {
    frame_of.assign(setup.cells, -1);
    absl::StatusOr<scene::RayRouter> created =
        scene::RayRouter::create(setup.tree, setup.origin, command.request.camera);
    if (!created.ok()) return created.status();
    router.emplace(*std::move(created));
    const Clock::time_point first_start = Clock::now();
    const std::vector<std::uint16_t> first_cells = command.request.strategy == Strategy::kRayPassing
                                                       ? router->first_cells()
                                                       : std::vector<std::uint16_t>();
    report.frame.routing_ms += milliseconds_since(first_start);
    pixels_routed = first_cells.size();
    for (const HeldCell& held : loaded.cells) {
      if (!command.split.casts(worker, held.cell)) continue;
      frame_of[held.cell] = static_cast<int>(frames.size());
      frames.push_back(std::make_unique<CellFrame>(*loaded.renderer, held.scene.get(), held.cell,
                                                   *router, command.request, &command.split,
                                                   worker));
      frames.back()->start(first_cells);
      // Sort-last finds, for each cell it casts, the pixels whose rays cross it.
      if (command.request.strategy == Strategy::kSortLast) pixels_routed += router->pixel_count();
    }
    for (std::uint32_t c = 0; c < setup.cells; ++c) {
      if (command.split.casts(worker, c) && frame_of[c] < 0) {
        return absl::InternalError(fmt::format(
            "worker {} is to cast rays of cell {}, which it does not hold", worker + 1, c));
      }
    }
    return absl::OkStatus();
  }

  // A round's casts (none once `status` is an error): the rays they pass on, batched by the
  // worker that casts each destination cell's share of them.
  struct Casts {
    std::vector<std::vector<RayBatch>> batches;  // by destination worker
    std::uint64_t rays_sent = 0;
    bool cast_any = false;
    RoundWork work;  // the frames' counts, and rays_sent
  };
  Casts cast_round(const Command& command, std::uint32_t cells, absl::Status& status) {
    Casts out;
    out.batches.resize(cells);
    for (auto& frame : frames) {
      if (!status.ok() || !frame->has_rays()) continue;
      out.cast_any = true;
      absl::StatusOr<std::vector<std::vector<std::uint32_t>>> passed = frame->cast_round();
      out.work += frame->last_round();
      if (!passed.ok()) {
        status = passed.status();
        break;
      }
      for (std::uint32_t to = 0; to < cells; ++to) {
        for (std::uint32_t id : (*passed)[to]) {
          std::vector<RayBatch>& batches = out.batches[command.split.worker_of(to, id)];
          if (batches.empty() || batches.back().to_cell != to ||
              batches.back().from_cell != frame->cell()) {
            batches.push_back({to, frame->cell(), {}});
          }
          batches.back().ids.push_back(id);
        }
        out.rays_sent += (*passed)[to].size();
      }
    }
    out.work.rays_sent = out.rays_sent;
    return out;
  }

  // The rays the round's messages pass in (encode_batches's bytes, by sending worker), counted
  // into `rays_received`.
  absl::Status receive(const std::vector<std::vector<std::byte>>& incoming, const Command& command,
                       std::uint32_t worker, std::uint64_t& rays_received) {
    const std::uint32_t pixels = command.request.camera.width * command.request.camera.height;
    const auto cells = static_cast<std::uint32_t>(frame_of.size());
    for (std::uint32_t from = 0; from < incoming.size(); ++from) {
      if (incoming[from].empty()) continue;
      absl::StatusOr<std::vector<RayBatch>> received =
          decode_batches(incoming[from], command.frame, pixels, cells);
      if (!received.ok()) return received.status();
      for (const RayBatch& batch : *received) {
        if (frame_of[batch.to_cell] < 0) {
          return absl::InternalError(fmt::format(
              "worker {} received rays for cell {} from worker {}, which it does not cast",
              worker + 1, batch.to_cell, from + 1));
        }
        absl::Status status = frames[frame_of[batch.to_cell]]->receive(batch.ids, batch.from_cell);
        if (!status.ok()) return status;
        rays_received += batch.ids.size();
      }
    }
    return absl::OkStatus();
  }

  // What every frame cast and finished, into the part's report and pixels.
  void add_to(CellReport& report, FinishedPixels& finished) const {
    for (const auto& frame : frames) {
      const CellFrameStats& s = frame->stats();
      report.frame.cast_ms += s.cast_ms;
      report.frame.routing_ms += s.routing_ms;
      report.frame.upload_ms += s.upload_ms;
      report.frame.cpu_ms += s.cpu_ms;
      report.frame.rays_in += s.rays_in;
      report.frame.rays_hit += s.rays_hit;
      report.frame.rays_left += s.rays_left;
      report.frame.rays_passed += s.rays_passed;
      report.work.push_back({frame->cell(), s.rays_in, s.rays_passed, s.cpu_ms});
      const FinishedPixels& f = frame->finished();
      finished.pixels.insert(finished.pixels.end(), f.pixels.begin(), f.pixels.end());
      finished.primid.insert(finished.primid.end(), f.primid.begin(), f.primid.end());
      finished.z.insert(finished.z.end(), f.z.begin(), f.z.end());
      finished.rgb.insert(finished.rgb.end(), f.rgb.begin(), f.rgb.end());
      finished.t.insert(finished.t.end(), f.t.begin(), f.t.end());
    }
  }
};

// One round's exchange with every worker: the round's message to each (its totals and the
// batches for it) and theirs in, their batches' bytes left in `incoming`. Nothing where the
// frame was given up (the master sent a command meanwhile).
std::optional<RoundTotals> exchange(const Command& command, const Setup& setup,
                                    std::uint32_t worker, std::uint32_t round,
                                    const PartFrames::Casts& casts, bool failed, CellReport& report,
                                    std::vector<std::vector<std::byte>>& incoming,
                                    absl::Status& status) {
  const std::uint32_t cells = setup.cells;
  std::vector<std::vector<std::byte>> outgoing(cells);
  for (std::uint32_t to = 0; to < cells; ++to) {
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
  for (std::uint32_t from = 0; from < cells; ++from) {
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
  PartFrames part;
  if (status.ok()) status = part.start(command, setup, worker, loaded, report);
  for (std::uint32_t round = 0;; ++round) {
    const PartFrames::Casts casts = part.cast_round(command, setup.cells, status);
    report.frame.rounds += casts.cast_any ? 1 : 0;
    RoundWork& work = report.rounds.emplace_back(casts.work);
    if (round == 0) work.pixels_routed = part.pixels_routed;
    if (command.request.strategy == Strategy::kSortLast) break;  // one round, nothing to exchange
    std::vector<std::vector<std::byte>> incoming;
    const std::optional<RoundTotals> totals =
        exchange(command, setup, worker, round, casts, !status.ok(), report, incoming, status);
    if (!totals) return false;
    if (status.ok()) status = part.receive(incoming, command, worker, work.rays_received);
    // Every rank sees the same totals, so every rank leaves at the same round.
    if (totals->over()) break;
    // A ray enters each convex cell at most once.
    if (round > setup.cells + 1 && status.ok()) {
      status =
          absl::InternalError(fmt::format("ray passing did not end after {} rounds", round + 1));
    }
  }
  part.add_to(report, finished);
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

// Loads this worker's cell and replies with its report; false where the master moved on.
bool load_and_report(const Setup& setup, std::uint64_t sequence, std::uint32_t cell,
                     LoadedCell& loaded) {
  if (!load(setup, sequence, cell, loaded)) return false;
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
  std::uint32_t cell = 0;
  auto loaded = std::make_unique<LoadedCell>();
  // Where a rank was lost, MPI_Finalize would wait for it forever.
  const auto leave = [&](int code, bool world_intact) {
    return WorkerExit{
        code, world_intact &&
                  (setup.cells == 0 || setup.ranks.size() + 1 == static_cast<std::size_t>(world))};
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
        if (setup.cells == 0) return leave(0, true);  // the master gave up before any scene loaded
        const auto self = std::find(setup.ranks.begin(), setup.ranks.end(), rank);
        if (self == setup.ranks.end()) {
          spdlog::warn("worker {}: not among the master's workers any more; exiting", rank);
          return {kExitDropped, false};
        }
        cell = static_cast<std::uint32_t>(self - setup.ranks.begin());
        set_master_silence_limit(std::chrono::duration<double>(setup.master_silence_s));
        loaded = std::make_unique<LoadedCell>();  // the old cell's GPU memory goes first
        load_and_report(setup, command->sequence, cell, *loaded);
        continue;
      }
      case CommandKind::kHold:
        if (hold(setup, command->sequence, command->placement, cell, *loaded)) {
          loaded->report.status = WireStatus::of(loaded->status);
          send_reply(command->sequence, encode(loaded->report));
        }
        continue;
      case CommandKind::kFrame: {
        CellReport report;
        FinishedPixels finished;
        if (render_part(*command, setup, cell, *loaded, report, finished) &&
            send_reply(command->sequence, encode(report)) == WaitEnd::kDone) {
          send_reply(command->sequence, encode(finished));
        }
        continue;
      }
    }
  }
}

}  // namespace shardcast::worker
