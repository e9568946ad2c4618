#include "server/interaction.h"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

namespace shardcast::server {
namespace {

constexpr double kDefaultTargetMs = 50.0;
constexpr double kDefaultMaxReduction = 8.0;
constexpr double kDefaultRestMs = 100.0;
constexpr double kMostTargetMs = 60000.0;
constexpr double kMostReduction = 64.0;
constexpr double kMostRestMs = 10000.0;
// Each frame's weight relative to the one before it in the cost fit: about the last 4 frames
// count.
constexpr double kForgetting = 0.75;
// The share of the way to the predicted reduction a frame moves (geometrically).
constexpr double kDamping = 0.5;
// The share of the target the model aims at: the headroom keeps frames within the target
// despite a frame's noise (on a shared machine, 5-10 %).
constexpr double kAim = 0.9;
// Below this the reduction is 1: a frame ~3 % short of the target is not worth its blur.
constexpr double kLeastReduction = 1.03;

absl::StatusOr<double> checked(double value, double fallback, double most, double least,
                               const char* name) {
  if (value == 0.0) return fallback;
  if (!std::isfinite(value) || value < least || value > most) {
    return absl::InvalidArgumentError(
        fmt::format("{} {} is not 0 (the default) or in [{}, {}]", name, value, least, most));
  }
  return value;
}

}  // namespace

absl::StatusOr<InteractionOptions> interaction_options(const shardcast::v1::InteractRequest& r) {
  absl::StatusOr<double> target =
      checked(r.target_frame_ms(), kDefaultTargetMs, kMostTargetMs, 1.0, "target_frame_ms");
  if (!target.ok()) return target.status();
  absl::StatusOr<double> reduction =
      checked(r.max_reduction(), kDefaultMaxReduction, kMostReduction, 1.0, "max_reduction");
  if (!reduction.ok()) return reduction.status();
  absl::StatusOr<double> rest = checked(r.rest_ms(), kDefaultRestMs, kMostRestMs, 1.0, "rest_ms");
  if (!rest.ok()) return rest.status();
  return InteractionOptions{*target, *reduction,
                            std::chrono::milliseconds(static_cast<std::int64_t>(*rest))};
}

double ReductionGovernor::next(std::uint64_t pixels) {
  if (options_.max_reduction <= 1.0 || w_ == 0.0) return 1.0;
  const double p_mean = p_ / w_, t_mean = t_ / w_;
  const double variance = pp_ / w_ - p_mean * p_mean;
  double per_pixel = 0.0, fixed = 0.0;
  // Frames of one size (or nearly) fit no slope: all of their cost is then taken per pixel,
  // which over-reduces by the fixed part and is corrected once sizes differ.
  if (variance > 1e-4 * p_mean * p_mean) {
    per_pixel = std::max(0.0, (pt_ / w_ - p_mean * t_mean) / variance);
    fixed = std::max(0.0, t_mean - per_pixel * p_mean);
  }
  if (per_pixel == 0.0) {
    per_pixel = t_mean / std::max(p_mean, 1.0);
    fixed = 0.0;
  }
  const double room = kAim * options_.target_frame_ms - fixed;
  const double full_ms = per_pixel * static_cast<double>(pixels);
  const double wanted = room > 0.0 ? std::sqrt(std::max(full_ms / room, 1.0))
                                   : options_.max_reduction;
  reduction_ = std::pow(reduction_, 1.0 - kDamping) * std::pow(wanted, kDamping);
  reduction_ = std::clamp(reduction_, 1.0, options_.max_reduction);
  return reduction_ < kLeastReduction ? 1.0 : reduction_;
}

void ReductionGovernor::observe(std::uint64_t pixels, double frame_ms) {
  if (!std::isfinite(frame_ms) || frame_ms < 0.0) return;
  const double p = static_cast<double>(pixels);
  w_ = kForgetting * w_ + 1.0;
  p_ = kForgetting * p_ + p;
  t_ = kForgetting * t_ + frame_ms;
  pp_ = kForgetting * pp_ + p * p;
  pt_ = kForgetting * pt_ + p * frame_ms;
}

}  // namespace shardcast::server
