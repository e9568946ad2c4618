#include "worker/cell_frame.h"

#include <fmt/format.h>

#include <chrono>

namespace shardcast::worker {
namespace {

using Clock = std::chrono::steady_clock;

double milliseconds_since(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

}  // namespace

std::string_view to_string(Strategy strategy) {
  return strategy == Strategy::kSortLast ? "sort-last" : "passing";
}

absl::StatusOr<Strategy> parse_strategy(std::string_view name) {
  for (Strategy s : {Strategy::kRayPassing, Strategy::kSortLast}) {
    if (name == to_string(s)) return s;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown strategy \"{}\"; expected passing or sort-last", name));
}

CellFrame::CellFrame(gpu::Renderer& renderer, const gpu::GpuScene* scene, std::uint32_t cell,
                     const scene::RayRouter& router, const gpu::FrameSettings& settings,
                     Strategy strategy)
    : renderer_(renderer),
      scene_(scene),
      cell_(cell),
      router_(router),
      settings_(settings),
      strategy_(strategy),
      sources_(router.pixel_count(), gpu::kRayNotCast) {}

void CellFrame::start() {
  const Clock::time_point start = Clock::now();
  const std::uint32_t width = router_.camera().width;
  if (strategy_ == Strategy::kRayPassing) {
    const std::vector<std::uint16_t> first = router_.first_cells();
    for (std::size_t i = 0; i < first.size(); ++i) {
      if (first[i] != cell()) continue;
      sources_[i] = gpu::kRayFromEye;
      ++pending_;
    }
  } else {
    for (std::uint32_t i = 0; i < router_.pixel_count(); ++i) {
      if (!router_.crosses_cell(i % width, i / width, cell())) continue;
      sources_[i] = gpu::kRayFromEye;
      ++pending_;
    }
  }
  stats_.rays_in += pending_;
  stats_.routing_ms += milliseconds_since(start);
}

absl::Status CellFrame::receive(std::span<const std::uint32_t> ids, std::uint32_t from_cell) {
  for (std::uint32_t id : ids) {
    if (id >= sources_.size()) {
      return absl::InvalidArgumentError(fmt::format(
          "cell {} received ray {} from cell {}, outside the {}-pixel frame", cell(), id,
          from_cell, sources_.size()));
    }
    if (sources_[id] != gpu::kRayNotCast) {
      return absl::InternalError(fmt::format(
          "cell {} received ray {} from cell {} while it already had it", cell(), id, from_cell));
    }
    sources_[id] = gpu::ray_from_cell(from_cell);
  }
  pending_ += ids.size();
  stats_.rays_in += ids.size();
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::vector<std::uint32_t>>> CellFrame::cast_round() {
  std::vector<std::vector<std::uint32_t>> passed(router_.tree().cell_count());
  if (pending_ == 0) return passed;
  ++stats_.rounds;
  if (scene_ != nullptr) {
    const Clock::time_point cast_start = Clock::now();
    const gpu::CastRequest request{strategy_ == Strategy::kSortLast ? gpu::CastMode::kSortLast
                                                                    : gpu::CastMode::kRayPassing,
                                   sources_};
    absl::StatusOr<gpu::FrameStats> cast =
        renderer_.cast(*scene_, router_.camera(), settings_, request, round_frame_,
                       strategy_ == Strategy::kSortLast ? &round_t_ : nullptr);
    if (!cast.ok()) return cast.status();
    stats_.cast_ms += milliseconds_since(cast_start);
    stats_.upload_ms += cast->setup_ms;
  } else {
    round_frame_.resize(router_.camera().width, router_.camera().height);
    round_frame_.clear();
  }

  const Clock::time_point routing_start = Clock::now();
  std::vector<std::uint32_t> without_hit;
  for (std::uint32_t i = 0; i < sources_.size(); ++i) {
    if (sources_[i] == gpu::kRayNotCast) continue;
    sources_[i] = gpu::kRayNotCast;
    if (round_frame_.primid[i] == scene::kNoTriangle) {
      without_hit.push_back(i);
      continue;
    }
    finished_.pixels.push_back(i);
    finished_.primid.push_back(round_frame_.primid[i]);
    finished_.z.push_back(round_frame_.z[i]);
    finished_.rgb.push_back(round_frame_.rgb[i]);
    if (strategy_ == Strategy::kSortLast) finished_.t.push_back(round_t_[i]);
    ++stats_.rays_hit;
  }
  pending_ = 0;
  if (strategy_ == Strategy::kSortLast) {
    stats_.rays_left += without_hit.size();
  } else {
    const std::vector<std::uint16_t> next = router_.next_cells(without_hit, cell());
    for (std::size_t k = 0; k < without_hit.size(); ++k) {
      if (next[k] == scene::kNoCell) {
        ++stats_.rays_left;
      } else {
        passed[next[k]].push_back(without_hit[k]);
        ++stats_.rays_passed;
      }
    }
  }
  stats_.routing_ms += milliseconds_since(routing_start);
  return passed;
}

}  // namespace shardcast::worker
