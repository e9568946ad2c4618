// Balance judged by counted work (worker/counted_work.h): the costs fitted to frames of one
// worker come back where the frames' CPU is exactly linear in the counts, stay non-negative
// where it is not, and the frame's work and its two imbalances are the weighted counts'.

#include "worker/counted_work.h"

#include <gtest/gtest.h>

#include <random>

namespace shardcast::worker {
namespace {

WorkCosts known_costs() {
  WorkCosts c;
  c.ms_per_frame = 0.7;
  // ray, step, test, hit, band cast, row pixel, pixel routed
  c.ms_per = {2e-4, 3e-6, 1.5e-6, 5e-5, 0.4, 2e-6, 1e-5};
  return c;
}

// Frames of varied size and content, their CPU exactly the costs' sum.
std::vector<WorkSample> samples_of(const WorkCosts& costs, int count, std::uint32_t seed) {
  std::mt19937 random(seed);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  std::vector<WorkSample> out;
  for (int i = 0; i < count; ++i) {
    WorkSample s;
    s.width = std::uint32_t{64} << (i % 4);
    const double pixels = static_cast<double>(s.width) * s.width;
    s.work.rays_cast = static_cast<std::uint64_t>(pixels * (0.2 + 0.8 * unit(random)));
    const auto rays = static_cast<double>(s.work.rays_cast);
    s.work.steps = static_cast<std::uint64_t>(rays * (5 + 60 * unit(random)));
    s.work.tests = static_cast<std::uint64_t>(rays * (2 + 40 * unit(random)));
    s.work.hits = static_cast<std::uint64_t>(rays * unit(random));
    s.work.band_casts = 1 + static_cast<std::uint64_t>(3 * unit(random));
    s.work.rows_cast = static_cast<std::uint64_t>(s.width * (0.3 + 0.7 * unit(random)));
    s.work.pixels_routed = static_cast<std::uint64_t>(pixels);
    s.cpu_ms = costs.ms_per_frame + costs.round_ms(s.work, s.width);
    out.push_back(s);
  }
  return out;
}

// Two frames pay what their counts do not say (the first at a size: targets made, kernels
// compiled): the fit leaves them out.
TEST(CountedWork, TheFitRecoversCostsThatExplainTheFrames) {
  const WorkCosts truth = known_costs();
  std::vector<WorkSample> samples = samples_of(truth, 48, 1);
  samples[0].cpu_ms += 170.0;
  samples[13].cpu_ms += 11.0;
  absl::StatusOr<WorkCosts> fitted = fit_work_costs(samples);
  ASSERT_TRUE(fitted.ok()) << fitted.status();
  EXPECT_NEAR(fitted->ms_per_frame, truth.ms_per_frame, 1e-6);
  for (std::size_t k = 0; k < kWorkTerms; ++k) {
    EXPECT_NEAR(fitted->ms_per[k], truth.ms_per[k], 1e-6 * truth.ms_per[k] + 1e-12)
        << kWorkTermNames[k];
  }
}

TEST(CountedWork, NoCostIsNegativeAndATermNeverCountedCostsNothing) {
  WorkCosts truth = known_costs();
  truth.ms_per[1] = 0.0;  // steps: counted, but free
  std::vector<WorkSample> samples = samples_of(truth, 48, 2);
  std::mt19937 random(3);
  std::normal_distribution<double> noise(0.0, 0.05);
  for (WorkSample& s : samples) {
    s.work.tests = 0;  // tests: never counted (a batch without --count-work)
    s.cpu_ms = truth.ms_per_frame + truth.round_ms(s.work, s.width) + noise(random);
  }
  absl::StatusOr<WorkCosts> fitted = fit_work_costs(samples);
  ASSERT_TRUE(fitted.ok()) << fitted.status();
  EXPECT_GE(fitted->ms_per_frame, 0.0);
  for (std::size_t k = 0; k < kWorkTerms; ++k)
    EXPECT_GE(fitted->ms_per[k], 0.0) << kWorkTermNames[k];
  EXPECT_EQ(fitted->ms_per[2], 0.0);
  // What the fit predicts stays within the noise of what was measured.
  double worst = 0.0;
  for (const WorkSample& s : samples) {
    worst = std::max(worst,
                     std::abs(fitted->ms_per_frame + fitted->round_ms(s.work, s.width) - s.cpu_ms));
  }
  EXPECT_LT(worst, 0.5);
}

TEST(CountedWork, TheFitRefusesWhatCannotBeFitted) {
  EXPECT_EQ(fit_work_costs(samples_of(known_costs(), 4, 4)).status().code(),
            absl::StatusCode::kInvalidArgument);
  std::vector<WorkSample> idle(12);
  for (WorkSample& s : idle) s.cpu_ms = 1.0;
  EXPECT_EQ(fit_work_costs(idle).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(CountedWork, AFramesWorkAndItsImbalances) {
  WorkCosts costs;
  costs.ms_per_frame = 1.0;
  costs.ms_per[0] = 0.01;  // a ray
  const auto rays = [](std::uint64_t n) {
    RoundWork w;
    w.rays_cast = n;
    return w;
  };
  // Rank 0: 300 rays then 100; rank 1: 100 then 300. Each 4 ms of rays and the fixed 1 ms.
  const FrameWork work = frame_work({{rays(300), rays(100)}, {rays(100), rays(300)}}, 64, costs);
  ASSERT_EQ(work.rank_ms.size(), 2u);
  EXPECT_DOUBLE_EQ(work.rank_ms[0], 5.0);
  EXPECT_DOUBLE_EQ(work.rank_ms[1], 5.0);
  EXPECT_DOUBLE_EQ(work.imbalance_work, 1.0);
  // Each round waits for its busiest rank: (1 + 3) + 3 = 7 ms, against a mean of 5.
  EXPECT_DOUBLE_EQ(work.imbalance_rounds, 7.0 / 5.0);
  // Rounds of one rank alone: the frame form and the rounds form agree.
  const FrameWork lopsided = frame_work({{rays(400)}, {rays(0)}}, 64, costs);
  EXPECT_DOUBLE_EQ(lopsided.imbalance_work, 5.0 / 3.0);
  EXPECT_DOUBLE_EQ(lopsided.imbalance_rounds, 5.0 / 3.0);
}

}  // namespace
}  // namespace shardcast::worker
