#pragma once
// One worker's part of one cluster frame: a CellFrame (worker/cell_frame.h) for every cell it
// holds that the frame's split has it cast rays of, over one router, round by round, without
// MPI. The MPI worker (worker/worker_rank.cpp) exchanges each round's batches with its peers;
// the in-process cluster of the tests hands them over itself, so both run the same part.
//
// A worker may cast several cells: its own (one, or the leaves of its BSP cell, scene/bsp.h)
// and replicas of others'. With the request's local continuation, a ray passed from one of them
// to another that this worker casts it in goes on in the same round, without waiting for the
// exchange: at K leaves a cell, most rays cross leaves of one worker, and each exchange is a
// round every worker waits for. Off, it goes through the exchange like any other.
//
//   PartFrame part(renderer, request, split, worker);
//   part.start(tree, origin, held);
//   for (;;) { auto casts = part.cast_round(workers, status); ...exchange...;
//              part.receive(batches, from); }
//   part.add_to(report, finished);

#include <cstdint>
#include <glm/vec3.hpp>
#include <memory>
#include <optional>
#include <span>
#include <vector>

#include "absl/status/status.h"
#include "gpu/renderer.h"
#include "scene/bsp.h"
#include "scene/ray_routing.h"
#include "worker/cell_frame.h"
#include "worker/messages.h"

namespace shardcast::worker {

// A cell a worker holds and its upload (null for a cell without triangles).
struct HeldScene {
  std::uint32_t cell = 0;
  gpu::GpuScene* scene = nullptr;
};

class PartFrame {
 public:
  // `request` and `split` are the frame's, and outlive the part; `worker` is this worker.
  PartFrame(gpu::Renderer& renderer, const FrameRequest& request, const RaySplit& split,
            std::uint32_t worker);
  PartFrame(const PartFrame&) = delete;
  PartFrame& operator=(const PartFrame&) = delete;

  // Round 1's rays of every held cell the split has this worker cast (`held` outlives the
  // part). INTERNAL where the split gives it rays of a cell it does not hold. `routing_ms` gets
  // the first cells' routing.
  absl::Status start(const scene::BspTree& tree, const glm::dvec3& origin,
                     std::span<const HeldScene> held, double& routing_ms);

  // A round's casts: the rays they pass on, batched by the worker that casts each destination
  // cell's share of them, and the round's counts (rays_sent, rays_continued included). Nothing
  // is cast once `status` is an error; an error of a cast goes into it.
  struct Casts {
    std::vector<std::vector<RayBatch>> batches;  // by destination worker
    std::uint64_t rays_sent = 0;
    bool cast_any = false;
    RoundWork work;
  };
  Casts cast_round(std::uint32_t workers, absl::Status& status);

  // Rays another worker (`from`, for messages) passed in, for the next round, counted into
  // `rays_received`. INTERNAL for rays of a cell this worker does not cast.
  absl::Status receive(std::span<const RayBatch> batches, std::uint32_t from,
                       std::uint64_t& rays_received);

  // The pixels whose first cells start() found (round 0's pixels_routed).
  std::uint64_t pixels_routed() const { return pixels_routed_; }
  // What every cell frame cast and finished, into the part's report and pixels.
  void add_to(CellReport& report, FinishedPixels& finished) const;

 private:
  gpu::Renderer& renderer_;
  const FrameRequest& request_;
  const RaySplit& split_;
  std::uint32_t worker_;
  std::optional<scene::RayRouter> router_;
  std::vector<std::unique_ptr<CellFrame>> frames_;
  std::vector<int> frame_of_;  // by cell: its frame's index, or -1
  std::uint64_t pixels_routed_ = 0;
};

}  // namespace shardcast::worker
