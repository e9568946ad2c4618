#include "worker/counted_work.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace shardcast::worker {
namespace {

// The columns of the fit: the fixed cost (a 1 a sample), then the terms.
constexpr std::size_t kColumns = kWorkTerms + 1;
using Row = std::array<double, kColumns>;

Row row_of(const WorkSample& sample) {
  Row row{};
  row[0] = 1.0;
  const std::array<double, kWorkTerms> terms = work_terms(sample.work, sample.width);
  std::copy(terms.begin(), terms.end(), row.begin() + 1);
  return row;
}

// The least-squares solution over the columns in `active` (the others 0), by the normal
// equations and Gaussian elimination with partial pivoting; the columns are scaled to unit
// norm first, as their magnitudes differ by orders (a frame against its rays).
Row solve(const std::vector<Row>& a, const std::vector<double>& b, const Row& scale,
          const std::array<bool, kColumns>& active) {
  std::vector<std::size_t> cols;
  for (std::size_t j = 0; j < kColumns; ++j) {
    if (active[j]) cols.push_back(j);
  }
  const std::size_t n = cols.size();
  std::vector<std::vector<double>> m(n, std::vector<double>(n + 1, 0.0));
  for (std::size_t i = 0; i < a.size(); ++i) {
    for (std::size_t p = 0; p < n; ++p) {
      const double ap = a[i][cols[p]] / scale[cols[p]];
      for (std::size_t q = 0; q < n; ++q) m[p][q] += ap * a[i][cols[q]] / scale[cols[q]];
      m[p][n] += ap * b[i];
    }
  }
  for (std::size_t k = 0; k < n; ++k) {
    std::size_t pivot = k;
    for (std::size_t r = k + 1; r < n; ++r) {
      if (std::abs(m[r][k]) > std::abs(m[pivot][k])) pivot = r;
    }
    std::swap(m[k], m[pivot]);
    if (std::abs(m[k][k]) < 1e-12) continue;  // a column the others already span
    for (std::size_t r = 0; r < n; ++r) {
      if (r == k) continue;
      const double f = m[r][k] / m[k][k];
      for (std::size_t c = k; c <= n; ++c) m[r][c] -= f * m[k][c];
    }
  }
  Row x{};
  for (std::size_t p = 0; p < n; ++p) {
    x[cols[p]] = std::abs(m[p][p]) < 1e-12 ? 0.0 : m[p][n] / m[p][p] / scale[cols[p]];
  }
  return x;
}

// A^T (b - A x), in the scaled columns.
Row gradient(const std::vector<Row>& a, const std::vector<double>& b, const Row& scale,
             const Row& x) {
  Row w{};
  for (std::size_t i = 0; i < a.size(); ++i) {
    double residual = b[i];
    for (std::size_t j = 0; j < kColumns; ++j) residual -= a[i][j] * x[j];
    for (std::size_t j = 0; j < kColumns; ++j) w[j] += a[i][j] / scale[j] * residual;
  }
  return w;
}

// Lawson and Hanson's non-negative least squares: the x >= 0 that minimises |A x - b|, over
// columns scaled to unit norm (their magnitudes differ by orders: a frame against its rays). A
// column of zeros (a term never counted) stays at 0.
Row nnls(const std::vector<Row>& a, const std::vector<double>& b) {
  Row scale{};
  for (const Row& row : a) {
    for (std::size_t j = 0; j < kColumns; ++j) scale[j] += row[j] * row[j];
  }
  for (double& s : scale) s = s > 0.0 ? std::sqrt(s) : 1.0;
  std::array<bool, kColumns> active{};
  Row x{};
  const double tolerance =
      1e-10 * std::sqrt(std::inner_product(b.begin(), b.end(), b.begin(), 0.0));
  for (std::size_t outer = 0; outer < 4 * kColumns; ++outer) {
    const Row w = gradient(a, b, scale, x);
    std::size_t best = kColumns;
    for (std::size_t j = 0; j < kColumns; ++j) {
      if (!active[j] && w[j] > tolerance && (best == kColumns || w[j] > w[best])) best = j;
    }
    if (best == kColumns) break;
    active[best] = true;
    for (std::size_t inner = 0; inner < 4 * kColumns; ++inner) {
      const Row s = solve(a, b, scale, active);
      bool positive = true;
      for (std::size_t j = 0; j < kColumns; ++j) positive = positive && (!active[j] || s[j] > 0.0);
      if (positive) {
        x = s;
        break;
      }
      // Step from x toward s as far as every active cost stays non-negative, and drop those
      // that reach zero.
      double alpha = 1.0;
      for (std::size_t j = 0; j < kColumns; ++j) {
        if (active[j] && s[j] <= 0.0) alpha = std::min(alpha, x[j] / (x[j] - s[j]));
      }
      for (std::size_t j = 0; j < kColumns; ++j) {
        x[j] += alpha * (s[j] - x[j]);
        if (active[j] && x[j] <= 0.0) {
          active[j] = false;
          x[j] = 0.0;
        }
      }
    }
  }
  return x;
}

}  // namespace

RoundWork& RoundWork::operator+=(const RoundWork& other) {
  rays_cast += other.rays_cast;
  band_casts += other.band_casts;
  rows_cast += other.rows_cast;
  hits += other.hits;
  pixels_routed += other.pixels_routed;
  rays_sent += other.rays_sent;
  rays_continued += other.rays_continued;
  rays_received += other.rays_received;
  steps += other.steps;
  visits += other.visits;
  tests += other.tests;
  return *this;
}

std::array<double, kWorkTerms> work_terms(const RoundWork& work, std::uint32_t width) {
  return {static_cast<double>(work.rays_cast),    static_cast<double>(work.steps),
          static_cast<double>(work.tests),        static_cast<double>(work.hits),
          static_cast<double>(work.band_casts),   static_cast<double>(work.rows_cast) * width,
          static_cast<double>(work.pixels_routed)};
}

double WorkCosts::round_ms(const RoundWork& work, std::uint32_t width) const {
  const std::array<double, kWorkTerms> terms = work_terms(work, width);
  return std::inner_product(terms.begin(), terms.end(), ms_per.begin(), 0.0);
}

absl::StatusOr<WorkCosts> fit_work_costs(std::span<const WorkSample> samples) {
  if (samples.size() < kColumns) {
    return absl::InvalidArgumentError(
        "fitting the work's costs needs at least one frame a term and one for the fixed cost");
  }
  std::vector<Row> a;
  std::vector<double> b;
  for (const WorkSample& sample : samples) {
    a.push_back(row_of(sample));
    b.push_back(sample.cpu_ms);
  }
  bool any_term = false;
  for (const Row& row : a) {
    for (std::size_t j = 1; j < kColumns; ++j) any_term = any_term || row[j] > 0.0;
  }
  if (!any_term) {
    return absl::InvalidArgumentError("the frames counted no work: nothing to fit costs to");
  }
  if (std::all_of(samples.begin(), samples.end(),
                  [&](const WorkSample& s) { return s.width == samples[0].width; })) {
    return absl::InvalidArgumentError(
        "the work's costs cannot be fitted to frames of one size: the fixed cost and the costs "
        "per pixel are then one figure (fit frames of several sizes, a --cameras file)");
  }
  // A frame that pays what the counts do not say (the first at a size: its targets made, its
  // kernels compiled) is far off any fit: such frames are left out, by their residual's
  // distance from the median in median absolute deviations, and the rest fitted again.
  Row x = nnls(a, b);
  for (int pass = 0; pass < 3; ++pass) {
    std::vector<double> residual(a.size());
    for (std::size_t i = 0; i < a.size(); ++i) {
      residual[i] = b[i] - std::inner_product(a[i].begin(), a[i].end(), x.begin(), 0.0);
    }
    std::vector<double> sorted = residual;
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double middle = sorted[sorted.size() / 2];
    for (double& r : sorted) r = std::abs(r - middle);
    std::nth_element(sorted.begin(), sorted.begin() + sorted.size() / 2, sorted.end());
    const double spread = 1.4826 * sorted[sorted.size() / 2];
    std::vector<Row> kept_a;
    std::vector<double> kept_b;
    for (std::size_t i = 0; i < a.size(); ++i) {
      if (std::abs(residual[i] - middle) <= 4.0 * spread + 1e-9) {
        kept_a.push_back(a[i]);
        kept_b.push_back(b[i]);
      }
    }
    if (kept_a.size() == a.size() || kept_a.size() < kColumns) break;
    a = std::move(kept_a);
    b = std::move(kept_b);
    x = nnls(a, b);
  }
  WorkCosts costs;
  costs.ms_per_frame = x[0];
  std::copy(x.begin() + 1, x.end(), costs.ms_per.begin());
  return costs;
}

FrameWork frame_work(const std::vector<std::vector<RoundWork>>& rounds, std::uint32_t width,
                     const WorkCosts& costs) {
  FrameWork out;
  std::size_t round_count = 0;
  for (const auto& rank : rounds) round_count = std::max(round_count, rank.size());
  std::vector<double> busiest(round_count, 0.0);
  for (const auto& rank : rounds) {
    double ms = 0.0;
    for (std::size_t r = 0; r < rank.size(); ++r) {
      // The fixed cost is paid in round 0.
      const double round_ms = costs.round_ms(rank[r], width) + (r == 0 ? costs.ms_per_frame : 0.0);
      busiest[r] = std::max(busiest[r], round_ms);
      ms += round_ms;
    }
    out.rank_ms.push_back(rank.empty() ? costs.ms_per_frame : ms);
  }
  const double total = std::accumulate(out.rank_ms.begin(), out.rank_ms.end(), 0.0);
  if (out.rank_ms.empty() || total <= 0.0) return out;
  const double mean = total / static_cast<double>(out.rank_ms.size());
  out.imbalance_work = *std::max_element(out.rank_ms.begin(), out.rank_ms.end()) / mean;
  out.imbalance_rounds = std::accumulate(busiest.begin(), busiest.end(), 0.0) / mean;
  return out;
}

}  // namespace shardcast::worker
