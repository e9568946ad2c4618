#include "worker/part_frame.h"

#include <fmt/format.h>

#include "scene/timing.h"

namespace shardcast::worker {

PartFrame::PartFrame(gpu::Renderer& renderer, const FrameRequest& request, const RaySplit& split,
                     std::uint32_t worker)
    : renderer_(renderer), request_(request), split_(split), worker_(worker) {}

absl::Status PartFrame::start(const scene::BspTree& tree, const glm::dvec3& origin,
                              std::span<const HeldScene> held, double& routing_ms) {
  frame_of_.assign(tree.cell_count(), -1);
  absl::StatusOr<scene::RayRouter> created =
      scene::RayRouter::create(tree, origin, request_.camera);
  if (!created.ok()) return created.status();
  router_.emplace(*std::move(created));
  const Clock::time_point first_start = Clock::now();
  const std::vector<std::uint16_t> first_cells = request_.strategy == Strategy::kRayPassing
                                                     ? router_->first_cells()
                                                     : std::vector<std::uint16_t>();
  routing_ms += milliseconds_since(first_start);
  pixels_routed_ = first_cells.size();
  for (const HeldScene& h : held) {
    if (h.cell >= frame_of_.size() || !split_.casts(worker_, h.cell)) continue;
    frame_of_[h.cell] = static_cast<int>(frames_.size());
    frames_.push_back(std::make_unique<CellFrame>(renderer_, h.scene, h.cell, *router_, request_,
                                                  &split_, worker_));
    frames_.back()->start(first_cells);
    // Sort-last finds, for each cell it casts, the pixels whose rays cross it.
    if (request_.strategy == Strategy::kSortLast) pixels_routed_ += router_->pixel_count();
  }
  for (std::uint32_t c = 0; c < frame_of_.size(); ++c) {
    if (split_.casts(worker_, c) && frame_of_[c] < 0) {
      return absl::InternalError(fmt::format(
          "worker {} is to cast rays of cell {}, which it does not hold", worker_ + 1, c));
    }
  }
  return absl::OkStatus();
}

PartFrame::Casts PartFrame::cast_round(std::uint32_t workers, absl::Status& status) {
  Casts out;
  out.batches.resize(workers);
  // A ray enters each convex cell at most once, so the sweeps end: each continues at least one
  // ray into a cell it has not been in.
  for (bool again = true; again && status.ok();) {
    again = false;
    for (auto& frame : frames_) {
      if (!status.ok() || !frame->has_rays()) continue;
      out.cast_any = true;
      absl::StatusOr<std::vector<std::vector<std::uint32_t>>> passed = frame->cast_round();
      out.work += frame->last_round();
      if (!passed.ok()) {
        status = passed.status();
        break;
      }
      for (std::uint32_t to = 0; to < passed->size() && status.ok(); ++to) {
        std::vector<std::uint32_t> here;
        for (std::uint32_t id : (*passed)[to]) {
          const std::uint32_t caster = split_.worker_of(to, id);
          if (caster == worker_ && request_.continue_locally) {
            here.push_back(id);
            continue;
          }
          if (caster >= workers) {
            status = absl::InternalError(fmt::format("cell {}'s ray {} is split to worker {} of {}",
                                                     to, id, caster + 1, workers));
            break;
          }
          // A batch's ids increase (ray_ids.h); a cell cast again this round starts a new one.
          std::vector<RayBatch>& batches = out.batches[caster];
          if (batches.empty() || batches.back().to_cell != to ||
              batches.back().from_cell != frame->cell() || batches.back().ids.back() >= id) {
            batches.push_back({to, frame->cell(), {}});
          }
          batches.back().ids.push_back(id);
          ++out.rays_sent;
        }
        if (here.empty() || !status.ok()) continue;
        if (frame_of_[to] < 0) {
          status = absl::InternalError(fmt::format(
              "worker {} is to cast rays of cell {}, which it does not hold", worker_ + 1, to));
          break;
        }
        status = frames_[frame_of_[to]]->receive(here, frame->cell());
        out.work.rays_continued += here.size();
        again = true;
      }
    }
  }
  out.work.rays_sent = out.rays_sent;
  return out;
}

absl::Status PartFrame::receive(std::span<const RayBatch> batches, std::uint32_t from,
                                std::uint64_t& rays_received) {
  for (const RayBatch& batch : batches) {
    if (batch.to_cell >= frame_of_.size() || frame_of_[batch.to_cell] < 0) {
      return absl::InternalError(
          fmt::format("worker {} received rays for cell {} from worker {}, which it does not cast",
                      worker_ + 1, batch.to_cell, from + 1));
    }
    absl::Status status = frames_[frame_of_[batch.to_cell]]->receive(batch.ids, batch.from_cell);
    if (!status.ok()) return status;
    rays_received += batch.ids.size();
  }
  return absl::OkStatus();
}

void PartFrame::add_to(CellReport& report, FinishedPixels& finished) const {
  for (const auto& frame : frames_) {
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

}  // namespace shardcast::worker
