#pragma once
// One worker's part of one cluster frame (the thesis's section 3.2), round by round, without
// MPI: the MPI worker (worker/worker_rank.h) drives it between its exchanges, and the
// in-process cluster of the tests drives every cell's in turn, so both run the same frame logic.
//
// Ray passing: round 1 casts the rays that enter the scene in this cell; a ray that leaves the
// cell without a hit goes, by id, to the cell it enters next (scene/ray_routing.h), which casts
// it over its own window in a later round. A ray ends exactly once: at a hit, or where it leaves
// the scene. Sort-last: one round casts every ray crossing the cell, and the master keeps each
// pixel's nearest (t, primid). Where a cell has several holders (worker/balance.h), each holder's
// CellFrame casts the cell's rays the frame's RaySplit gives it: a ray's answer in a cell does
// not depend on which other rays are cast with it.
//
//   CellFrame frame(renderer, scene, cell, router, request);
//   frame.start(router.first_cells());
//   while (frame.has_rays()) { auto out = frame.cast_round(); ...; frame.receive(ids, from); }
//   frame.finished();  // this cell's finished pixels, for the master

#include <cstdint>
#include <span>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/renderer.h"
#include "scene/frame.h"
#include "scene/ray_routing.h"
#include "worker/messages.h"

namespace shardcast::worker {

class CellFrame {
 public:
  // `scene` is cell `cell`'s upload, or null for a cell without triangles (it has nothing to
  // hit and passes every ray on); `router` is the frame's camera over the same tree and origin.
  // All outlive the CellFrame. `request` is the frame's, its camera the router's (the balance it
  // asks for is the split's). `worker` and `split` say which of the cell's rays are this
  // frame's: those split.worker_of(cell, id) gives to `worker` (without a split, it casts them
  // all).
  // With the request's overlap, a round is cast in bands of rows (worker/bands.h), and a CPU thread routes
  // each band's finished rays while the GPU casts the next (the thesis's CPU/GPU overlap).
  CellFrame(gpu::Renderer& renderer, gpu::GpuScene* scene, std::uint32_t cell,
            const scene::RayRouter& router, const FrameRequest& request,
            const RaySplit* split = nullptr, std::uint32_t worker = 0);
  // Names round 1's rays: those entering the scene here (ray passing: `first_cells` is the
  // router's first_cells(), computed once for all the cells a worker casts) or crossing the cell
  // (sort-last, which ignores it), of this holder's share.
  void start(std::span<const std::uint16_t> first_cells);
  // Rays passed in from `from_cell`, for the next round. Errors: an id outside the frame, or a
  // ray this cell already has pending.
  absl::Status receive(std::span<const std::uint32_t> ids, std::uint32_t from_cell);
  bool has_rays() const { return pending_ != 0; }

  // Casts the pending rays, keeps their hits and ends the rays that leave the scene; returns
  // the rays to pass on, by destination cell (sorted ids; empty for sort-last).
  absl::StatusOr<std::vector<std::vector<std::uint32_t>>> cast_round();

  const FinishedPixels& finished() const { return finished_; }
  const CellFrameStats& stats() const { return stats_; }
  // The last cast_round's counts: its rays, casts, rows and hits (the rest of a RoundWork is
  // the worker's).
  const RoundWork& last_round() const { return last_round_; }
  std::uint32_t cell() const { return cell_; }
  bool mine(std::uint32_t pixel) const {
    return split_ == nullptr || split_->worker_of(cell_, pixel) == worker_;
  }

 private:
  gpu::Renderer& renderer_;
  gpu::GpuScene* scene_;
  std::uint32_t cell_;
  const scene::RayRouter& router_;
  gpu::FrameSettings settings_;
  Strategy strategy_;
  bool overlap_;
  bool count_work_;
  const RaySplit* split_;  // null: this frame casts all the cell's rays
  std::uint32_t worker_;
  std::vector<std::uint16_t> sources_;  // the next round's, per pixel
  std::uint64_t pending_ = 0;
  scene::Frame round_frame_;
  std::vector<float> round_t_;
  FinishedPixels finished_;
  CellFrameStats stats_;
  RoundWork last_round_;

  // The first row of every band of this round, then the end of the last: the rows from the
  // first with a ray to the last.
  std::vector<std::uint32_t> band_rows() const;
  // Keeps the hits of pixels [begin, end) of the round just cast, ends the rays that leave the
  // scene and sorts the others into `passed` by destination.
  void route(std::uint32_t begin, std::uint32_t end,
             std::vector<std::vector<std::uint32_t>>& passed);
};

}  // namespace shardcast::worker
