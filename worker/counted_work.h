#pragma once
// Balance judged by counted work, where ranks share cores. A rank's CPU time counts its polling
// while it waits for the others, so on 2 cores with 9 ranks a light rank's CPU rises toward the
// busy ones' (the same frame repeated reads 1.19 max/mean at 8 workers). What each rank did is
// counted exactly instead (RoundWork, round by round), and weighted by costs fitted where
// nothing is oversubscribed: frames of one worker, which casts the whole scene alone.
//
// A rank's work in a round is the counts' weighted sum (WorkCosts); its frame's work adds a
// fixed cost. Two imbalances follow:
//  - max over mean of the ranks' frame work (imbalance_work);
//  - the rounds form (imbalance_rounds): the sum over the rounds of the busiest rank's work,
//    over the total work / N. A round ends in an exchange that waits for every peer, so this is
//    what a cluster with a core a rank pays.

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "absl/status/statusor.h"

namespace shardcast::worker {

// What a worker did in one round of a frame, counted exactly: the terms its time is made of
// (the cost model of client/bench/scale_model.h fits the same). Round 0 holds the frame's first
// cast, with the routing of its first cells.
struct RoundWork {
  std::uint64_t rays_cast = 0;      // rays the round's casts started
  std::uint64_t band_casts = 0;     // the renderer's casts (bands of rows) they took
  std::uint64_t rows_cast = 0;      // the rows those casts spanned: clears, readback, fragments
  std::uint64_t hits = 0;           // of the rays cast, those that ended at a hit here
  std::uint64_t pixels_routed = 0;  // pixels whose first cells this worker found (round 0)
  std::uint64_t rays_sent = 0;      // passed on at the round's end, to another worker's cast
  std::uint64_t rays_received = 0;  // passed in at the round's end, for the next round
  // With FrameRequest::count_work, the kernels' counts over the rays cast (0 without): the
  // walks' steps (boxes tested by the hierarchy, cells stepped through by the grids), the
  // leaves or listed cells they visited, and their triangle tests.
  std::uint64_t steps = 0;
  std::uint64_t visits = 0;
  std::uint64_t tests = 0;
  // Passed on to a cell this worker casts them in, within the round (local continuation,
  // worker/part_frame.h): cast again this round, neither sent nor received.
  std::uint64_t rays_continued = 0;

  // Field by field: a rank's round is the sum of its cells' rounds.
  RoundWork& operator+=(const RoundWork& other);
};

// The terms a round's work is weighted by, in this order; a row pixel is a pixel of the rows a
// cast spans (its clears and readback), rows_cast times the frame's width.
inline constexpr std::size_t kWorkTerms = 7;
inline constexpr std::array<const char*, kWorkTerms> kWorkTermNames = {
    "ray", "step", "test", "hit", "band_cast", "row_pixel", "pixel_routed"};
std::array<double, kWorkTerms> work_terms(const RoundWork& work, std::uint32_t width);

// Milliseconds of CPU per unit of each term, and per rank and frame.
struct WorkCosts {
  std::array<double, kWorkTerms> ms_per{};
  double ms_per_frame = 0.0;

  double round_ms(const RoundWork& work, std::uint32_t width) const;
};

// One worker's frame: its counts, summed over its rounds, and the CPU it measured.
struct WorkSample {
  RoundWork work;
  std::uint32_t width = 0;
  double cpu_ms = 0.0;
};
// The costs that fit `samples` best in least squares, none negative (Lawson and Hanson's
// active set), leaving out the frames far off the fit (the first at a size pays its targets
// and kernels). INVALID_ARGUMENT for fewer samples than terms, samples that leave every term
// but the fixed cost at zero, or samples of one width.
absl::StatusOr<WorkCosts> fit_work_costs(std::span<const WorkSample> samples);

// A frame's counted work: `rounds[rank][round]`, every rank with the same rounds.
struct FrameWork {
  std::vector<double> rank_ms;  // the fixed cost in each rank's round 0
  double imbalance_work = 1.0;
  double imbalance_rounds = 1.0;
};
FrameWork frame_work(const std::vector<std::vector<RoundWork>>& rounds, std::uint32_t width,
                     const WorkCosts& costs);

}  // namespace shardcast::worker
