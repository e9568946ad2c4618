#include "worker/cell_frame.h"

#include <fmt/format.h>

#include <algorithm>
#include <future>

#include "scene/timing.h"

namespace shardcast::worker {

CellFrame::CellFrame(gpu::Renderer& renderer, const gpu::GpuScene* scene, std::uint32_t cell,
                     const scene::RayRouter& router, const gpu::FrameSettings& settings,
                     Strategy strategy, bool overlap)
    : renderer_(renderer),
      scene_(scene),
      cell_(cell),
      router_(router),
      settings_(settings),
      strategy_(strategy),
      overlap_(overlap),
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
  const std::uint32_t cells = static_cast<std::uint32_t>(router_.tree().cell_count());
  std::vector<std::vector<std::uint32_t>> passed(cells);
  if (pending_ == 0) return passed;
  ++stats_.rounds;
  const std::uint32_t width = router_.camera().width;
  const std::uint32_t height = router_.camera().height;
  if (scene_ == nullptr) {
    // Nothing to hit: every ray goes on.
    round_frame_.resize(width, height);
    round_frame_.clear();
    route(0, width * height, passed);
    pending_ = 0;
    return passed;
  }
  const std::uint32_t bands = overlap_ ? std::min(kOverlapBands, height) : 1;
  std::vector<std::vector<std::vector<std::uint32_t>>> band_passed(
      bands, std::vector<std::vector<std::uint32_t>>(cells));
  std::future<void> routing;  // the previous band's
  for (std::uint32_t band = 0; band < bands; ++band) {
    const std::uint32_t first_row = band * height / bands;
    const std::uint32_t end_row = (band + 1) * height / bands;
    const auto begin = first_row * width;
    const auto end = end_row * width;
    if (std::all_of(sources_.begin() + begin, sources_.begin() + end,
                    [](std::uint16_t s) { return s == gpu::kRayNotCast; })) {
      continue;
    }
    const Clock::time_point cast_start = Clock::now();
    const gpu::CastRequest request{strategy_ == Strategy::kSortLast ? gpu::CastMode::kSortLast
                                                                    : gpu::CastMode::kRayPassing,
                                   sources_, first_row, end_row};
    absl::StatusOr<gpu::FrameStats> cast =
        renderer_.cast(*scene_, router_.camera(), settings_, request, round_frame_,
                       strategy_ == Strategy::kSortLast ? &round_t_ : nullptr);
    if (routing.valid()) routing.get();
    if (!cast.ok()) return cast.status();
    stats_.cast_ms += milliseconds_since(cast_start);
    stats_.upload_ms += cast->setup_ms;
    // Band `band` is routed while the loop casts the next one: the routing touches only this
    // band's pixels, the cast only the next band's.
    auto task = [this, begin, end, &out = band_passed[band]] { route(begin, end, out); };
    if (overlap_) {
      routing = std::async(std::launch::async, task);
    } else {
      task();
    }
  }
  if (routing.valid()) routing.get();
  pending_ = 0;
  for (const auto& band : band_passed) {
    for (std::uint32_t to = 0; to < cells; ++to) {
      passed[to].insert(passed[to].end(), band[to].begin(), band[to].end());
    }
  }
  return passed;
}

void CellFrame::route(std::uint32_t begin, std::uint32_t end,
                      std::vector<std::vector<std::uint32_t>>& passed) {
  const Clock::time_point routing_start = Clock::now();
  std::vector<std::uint32_t> without_hit;
  for (std::uint32_t i = begin; i < end; ++i) {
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
  if (strategy_ == Strategy::kSortLast) {
    stats_.rays_left += without_hit.size();
  } else {
    const std::vector<std::uint16_t> next =
        router_.next_cells(without_hit, cell(), overlap_ ? 1 : 2);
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
}

}  // namespace shardcast::worker
