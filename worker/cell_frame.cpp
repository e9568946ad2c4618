#include "worker/cell_frame.h"

#include <fmt/format.h>

#include <algorithm>
#include <future>

#include "scene/timing.h"
#include "worker/bands.h"

namespace shardcast::worker {

CellFrame::CellFrame(gpu::Renderer& renderer, gpu::GpuScene* scene, std::uint32_t cell,
                     const scene::RayRouter& router, const FrameRequest& request,
                     const RaySplit* split, std::uint32_t worker)
    : renderer_(renderer),
      scene_(scene),
      cell_(cell),
      router_(router),
      settings_(request.settings),
      strategy_(request.strategy),
      overlap_(request.overlap),
      count_work_(request.count_work),
      split_(split),
      worker_(worker),
      sources_(router.pixel_count(), gpu::kRayNotCast) {}

void CellFrame::start(std::span<const std::uint16_t> first) {
  const Clock::time_point start = Clock::now();
  const std::uint32_t width = router_.camera().width;
  if (strategy_ == Strategy::kRayPassing) {
    for (std::size_t i = 0; i < first.size(); ++i) {
      if (first[i] != cell() || !mine(static_cast<std::uint32_t>(i))) continue;
      sources_[i] = gpu::kRayFromEye;
      ++pending_;
    }
  } else {
    for (std::uint32_t i = 0; i < router_.pixel_count(); ++i) {
      if (!mine(i) || !router_.crosses_cell(i % width, i / width, cell())) continue;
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
    if (!mine(id)) {
      return absl::InternalError(fmt::format(
          "cell {} on worker {} received ray {} from cell {}, which the frame's split gives "
          "worker {}", cell(), worker_, id, from_cell, split_->worker_of(cell_, id)));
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
  last_round_ = RoundWork{};
  if (pending_ == 0) return passed;
  ++stats_.rounds;
  last_round_.rays_cast = pending_;
  const double cpu_start = process_cpu_ms();
  struct CpuSpent {  // however the round returns
    double start;
    double& total;
    ~CpuSpent() { total += process_cpu_ms() - start; }
  } cpu_spent{cpu_start, stats_.cpu_ms};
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
  const std::vector<std::uint32_t> rows = band_rows();
  const auto bands = static_cast<std::uint32_t>(rows.size() - 1);
  std::vector<std::vector<std::vector<std::uint32_t>>> band_passed(
      bands, std::vector<std::vector<std::uint32_t>>(cells));
  std::future<void> routing;  // the previous band's
  for (std::uint32_t band = 0; band < bands; ++band) {
    const std::uint32_t first_row = rows[band];
    const std::uint32_t end_row = rows[band + 1];
    const auto begin = first_row * width;
    const auto end = end_row * width;
    if (std::all_of(sources_.begin() + begin, sources_.begin() + end,
                    [](std::uint16_t s) { return s == gpu::kRayNotCast; })) {
      continue;
    }
    const Clock::time_point cast_start = Clock::now();
    const gpu::CastRequest request{strategy_ == Strategy::kSortLast ? gpu::CastMode::kSortLast
                                                                    : gpu::CastMode::kRayPassing,
                                   sources_, first_row, end_row, count_work_};
    absl::StatusOr<gpu::FrameStats> cast =
        renderer_.cast(*scene_, router_.camera(), settings_, request, round_frame_,
                       strategy_ == Strategy::kSortLast ? &round_t_ : nullptr);
    ++last_round_.band_casts;
    last_round_.rows_cast += end_row - first_row;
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

std::vector<std::uint32_t> CellFrame::band_rows() const {
  const std::uint32_t width = router_.camera().width;
  const std::uint32_t height = router_.camera().height;
  // The rows that hold the round's rays: a cast's clears, readback and routing are per row.
  std::vector<std::uint32_t> per_row(height, 0);
  std::uint32_t first = height, last = 0;
  for (std::uint32_t y = 0; y < height; ++y) {
    const auto row = sources_.begin() + std::size_t{y} * width;
    per_row[y] = static_cast<std::uint32_t>(
        std::count_if(row, row + width, [](std::uint16_t s) { return s != gpu::kRayNotCast; }));
    if (per_row[y] == 0) continue;
    first = std::min(first, y);
    last = y;
  }
  if (first == height) return {0, 0};
  const auto bands =
      static_cast<std::uint32_t>(overlap_ ? overlap_bands(pending_, last + 1 - first) : 1);
  // Cut where the pending rays divide evenly, so every band is worth its cast.
  std::vector<std::uint32_t> rows = {first};
  std::uint64_t seen = 0;
  for (std::uint32_t y = first; y < last && rows.size() < bands; ++y) {
    seen += per_row[y];
    if (seen * bands >= pending_ * rows.size()) rows.push_back(y + 1);
  }
  rows.push_back(last + 1);
  return rows;
}

void CellFrame::route(std::uint32_t begin, std::uint32_t end,
                      std::vector<std::vector<std::uint32_t>>& passed) {
  const Clock::time_point routing_start = Clock::now();
  std::vector<std::uint32_t> without_hit;
  for (std::uint32_t i = begin; i < end; ++i) {
    if (sources_[i] == gpu::kRayNotCast) continue;
    sources_[i] = gpu::kRayNotCast;
    if (count_work_) {
      // The counting kernel's colour: whole counts, exact in a float below 2^24.
      const glm::vec3& counts = round_frame_.rgb[i];
      last_round_.steps += static_cast<std::uint64_t>(counts.x);
      last_round_.visits += static_cast<std::uint64_t>(counts.y);
      last_round_.tests += static_cast<std::uint64_t>(counts.z);
    }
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
    ++last_round_.hits;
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
