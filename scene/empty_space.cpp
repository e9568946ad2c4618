#include "scene/empty_space.h"

#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <span>
#include <string>
#include <thread>

namespace shardcast::scene {

std::string_view to_string(Traversal traversal) {
  switch (traversal) {
    case Traversal::kDda:
      return "dda";
    case Traversal::kProximityClouds:
      return "pc";
    case Traversal::kAnisotropicChessboard:
      return "acd";
    case Traversal::kExtendedAnisotropicChessboard:
      return "eacd";
    case Traversal::kBvh:
      return "bvh";
  }
  return "unknown";
}

absl::StatusOr<Traversal> parse_traversal(std::string_view name) {
  for (Traversal t : kAllTraversals) {
    if (name == to_string(t)) return t;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown traversal \"{}\"; expected dda, pc, acd, eacd or bvh", name));
}

namespace {

constexpr std::uint8_t kFar = 255;  // saturated: "255 cells or more", or "never"

std::uint8_t plus_one(std::uint8_t v) {
  return v == kFar ? kFar : static_cast<std::uint8_t>(v + 1);
}

// The grid seen from one octant: coordinates flipped on the axes where the octant is negative,
// so that every sweep below is written once, for the (+,+,+) octant, with neighbours at +1.
struct OctantFrame {
  glm::ivec3 n;
  int octant;

  std::size_t index(int x, int y, int z) const {
    return static_cast<std::size_t>(x) +
           static_cast<std::size_t>(n.x) *
               (static_cast<std::size_t>(y) +
                static_cast<std::size_t>(n.y) * static_cast<std::size_t>(z));
  }
  // The grid's own linear index of the frame's cell (x, y, z).
  std::size_t grid_index(int x, int y, int z) const {
    return index((octant & 1) ? n.x - 1 - x : x, (octant & 2) ? n.y - 1 - y : y,
                 (octant & 4) ? n.z - 1 - z : z);
  }
  std::size_t cells() const { return index(0, 0, n.z); }
};

// Per-thread scratch, all in frame order.
struct OctantScratch {
  std::vector<std::uint8_t> occupied;  // 1 where the cell is non-empty
  std::vector<std::uint8_t> chessboard;
  std::vector<std::uint8_t> square;  // 2D chessboard distance in the planes across one axis
  std::array<std::vector<std::uint8_t>, 3> stretch;  // EACD's e_x, e_y, e_z
};

void load_occupancy(const GridOccupancy& grid, const OctantFrame& f, OctantScratch& s) {
  s.occupied.resize(f.cells());
  for (int z = 0; z < f.n.z; ++z)
    for (int y = 0; y < f.n.y; ++y)
      for (int x = 0; x < f.n.x; ++x)
        s.occupied[f.index(x, y, z)] = grid.occupied(f.grid_index(x, y, z)) ? 1 : 0;
}

// ACD in the frame: r = 0 on non-empty cells, else 1 + the minimum over the 7 cells at
// +{0,1}^3 \ 0 (cells outside the grid are empty: they impose nothing). Why it is exact: the
// cube of side r at c is c plus the cubes of side r - 1 at those 7 neighbours.
void sweep_chessboard(const OctantFrame& f, OctantScratch& s) {
  s.chessboard.resize(f.cells());
  std::vector<std::uint8_t>& r = s.chessboard;
  const std::size_t sy = static_cast<std::size_t>(f.n.x);
  const std::size_t sz = sy * static_cast<std::size_t>(f.n.y);
  for (int z = f.n.z - 1; z >= 0; --z) {
    for (int y = f.n.y - 1; y >= 0; --y) {
      for (int x = f.n.x - 1; x >= 0; --x) {
        const std::size_t c = f.index(x, y, z);
        if (s.occupied[c]) {
          r[c] = 0;
          continue;
        }
        const bool px = x + 1 < f.n.x, py = y + 1 < f.n.y, pz = z + 1 < f.n.z;
        std::uint8_t m = kFar;
        if (px) m = std::min(m, r[c + 1]);
        if (py) m = std::min(m, r[c + sy]);
        if (px && py) m = std::min(m, r[c + sy + 1]);
        if (pz) {
          m = std::min(m, r[c + sz]);
          if (px) m = std::min(m, r[c + sz + 1]);
          if (py) m = std::min(m, r[c + sz + sy]);
          if (px && py) m = std::min(m, r[c + sz + sy + 1]);
        }
        r[c] = plus_one(m);
      }
    }
  }
}

// The 2D analogue in the planes across `axis`: the largest square (the two other axes) of
// empty cells anchored at the cell, by the same recurrence over 3 neighbours.
void sweep_square(const OctantFrame& f, int axis, OctantScratch& s) {
  s.square.resize(f.cells());
  std::vector<std::uint8_t>& q = s.square;
  const std::array<std::size_t, 3> stride = {
      1, static_cast<std::size_t>(f.n.x),
      static_cast<std::size_t>(f.n.x) * static_cast<std::size_t>(f.n.y)};
  const int u = (axis + 1) % 3, v = (axis + 2) % 3;
  for (int z = f.n.z - 1; z >= 0; --z) {
    for (int y = f.n.y - 1; y >= 0; --y) {
      for (int x = f.n.x - 1; x >= 0; --x) {
        const glm::ivec3 p(x, y, z);
        const std::size_t c = f.index(x, y, z);
        if (s.occupied[c]) {
          q[c] = 0;
          continue;
        }
        const bool pu = p[u] + 1 < f.n[u], pv = p[v] + 1 < f.n[v];
        std::uint8_t m = kFar;
        if (pu) m = std::min(m, q[c + stride[u]]);
        if (pv) m = std::min(m, q[c + stride[v]]);
        if (pu && pv) m = std::min(m, q[c + stride[u] + stride[v]]);
        q[c] = plus_one(m);
      }
    }
  }
}

// EACD's stretch along `axis`, for every cell: with r = the cell's ACD value, the first cell
// j >= i on the line with square[j] < r ends the stretched box (square[j] >= r says the r x r
// cross-section at j is empty), so e = j - i, or 255 if there is none. The first such j is a
// "prefix minimum" of square[] seen from i, so a monotone stack swept from the far end holds
// it; values fall strictly from the top (i itself, square[i] >= r) down, so the answer is the
// first entry below r, a few entries down (at most square[i] - r + 1).
void sweep_stretch(const OctantFrame& f, int axis, OctantScratch& s) {
  std::vector<std::uint8_t>& out = s.stretch[axis];
  out.resize(f.cells());
  const std::array<std::size_t, 3> stride = {
      1, static_cast<std::size_t>(f.n.x),
      static_cast<std::size_t>(f.n.x) * static_cast<std::size_t>(f.n.y)};
  const int u = (axis + 1) % 3, v = (axis + 2) % 3;
  const int length = f.n[axis];
  std::array<std::uint8_t, 256> stack_value;
  std::array<int, 256> stack_position;
  for (int b = 0; b < f.n[v]; ++b) {
    for (int a = 0; a < f.n[u]; ++a) {
      glm::ivec3 p(0);
      p[u] = a;
      p[v] = b;
      const std::size_t line = f.index(p.x, p.y, p.z);
      int top = 0;  // entries in the stack
      for (int i = length - 1; i >= 0; --i) {
        const std::size_t c = line + static_cast<std::size_t>(i) * stride[axis];
        const std::uint8_t here = s.square[c];
        while (top > 0 && stack_value[top - 1] >= here) --top;
        stack_value[top] = here;
        stack_position[top] = i;
        ++top;

        const std::uint8_t r = s.chessboard[c];
        std::uint8_t stretch = 0;
        if (r > 0) {
          int below = top - 1;
          while (below >= 0 && stack_value[below] >= r) --below;
          stretch = below < 0 ? kFar
                              : static_cast<std::uint8_t>(std::min(255, stack_position[below] - i));
        }
        out[c] = stretch;
      }
    }
  }
}

void build_octant(const GridOccupancy& grid, Traversal traversal, int octant, OctantScratch& scratch,
                  std::vector<std::uint8_t>& values) {
  const OctantFrame f{grid.resolution, octant};
  load_occupancy(grid, f, scratch);
  sweep_chessboard(f, scratch);
  if (traversal == Traversal::kExtendedAnisotropicChessboard) {
    for (int axis = 0; axis < 3; ++axis) {
      sweep_square(f, axis, scratch);
      sweep_stretch(f, axis, scratch);
    }
  }
  // All of the octant's values go out in one pass: the layout interleaves the octants, so any
  // pass over one octant's entries touches every cache line of the map.
  const auto o = static_cast<std::size_t>(octant);
  for (int z = 0; z < f.n.z; ++z) {
    for (int y = 0; y < f.n.y; ++y) {
      for (int x = 0; x < f.n.x; ++x) {
        const std::size_t c = f.index(x, y, z);
        const std::uint8_t r = scratch.chessboard[c];
        const std::size_t cell = f.grid_index(x, y, z);
        switch (traversal) {
          case Traversal::kProximityClouds:
            values[cell] = std::min(values[cell], r);
            break;
          case Traversal::kAnisotropicChessboard:
            values[8 * cell + o] = r;
            break;
          case Traversal::kExtendedAnisotropicChessboard: {
            std::uint8_t* entry = &values[4 * (8 * cell + o)];
            entry[0] = r;
            for (int k = 0; k < 3; ++k) entry[1 + k] = scratch.stretch[k][c];
            break;
          }
          case Traversal::kDda:
          case Traversal::kBvh:
            break;
        }
      }
    }
  }
}

}  // namespace

GridOccupancy GridOccupancy::of(const UniformGrid& grid) {
  GridOccupancy occupancy;
  occupancy.resolution = grid.resolution;
  const std::size_t cells = grid.cell_count();
  occupancy.bits.assign((cells + 63) / 64, 0);
  for (std::size_t c = 0; c < cells; ++c) {
    if (!grid.cell_empty(c)) occupancy.bits[c >> 6] |= std::uint64_t{1} << (c & 63);
  }
  return occupancy;
}

EmptySpaceMap build_empty_space_map(const GridOccupancy& grid, Traversal traversal,
                                    int threads) {
  EmptySpaceMap map;
  map.traversal = traversal;
  map.resolution = grid.resolution;
  if (traversal == Traversal::kDda) return map;
  const std::size_t cells = grid.cell_count();
  map.values.assign(cells * EmptySpaceMap::bytes_per_cell(traversal),
                    traversal == Traversal::kProximityClouds ? kFar : 0);

  // Proximity clouds is the minimum over the octants of ACD: the nearest non-empty cell lies in
  // some closed octant, at the same chessboard distance. Each thread takes its minimum into a
  // private copy; ACD and EACD threads write disjoint bytes.
  const int workers = std::clamp(threads, 1, 8);
  std::vector<std::vector<std::uint8_t>> partial(
      traversal == Traversal::kProximityClouds ? static_cast<std::size_t>(workers) : 0, map.values);
  {
    std::vector<std::jthread> pool;
    for (int w = 0; w < workers; ++w) {
      pool.emplace_back([&, w] {
        OctantScratch scratch;
        std::vector<std::uint8_t>& out =
            traversal == Traversal::kProximityClouds ? partial[w] : map.values;
        for (int octant = w; octant < 8; octant += workers)
          build_octant(grid, traversal, octant, scratch, out);
      });
    }
  }
  for (const std::vector<std::uint8_t>& p : partial)
    for (std::size_t c = 0; c < cells; ++c) map.values[c] = std::min(map.values[c], p[c]);
  return map;
}

namespace {

// A plane crossing: (t, axis), ordered by t and then axis. kAfterAllAxes as the axis of a bound
// makes every crossing at that t count as taken (the start of the walk).
struct Event {
  double t;
  int axis;
};
constexpr int kAfterAllAxes = 3;
bool taken_by(const Event& e, const Event& bound) {
  return e.t < bound.t || (e.t == bound.t && e.axis <= bound.axis);
}
bool earlier(const Event& a, const Event& b) {
  return a.t < b.t || (a.t == b.t && a.axis < b.axis);
}

class Walk {
 public:
  Walk(const UniformGrid& grid, const glm::dvec3& origin, const glm::dvec3& direction)
      : grid_(grid), origin_(origin), direction_(direction) {
    for (int k = 0; k < 3; ++k) {
      step_[k] = direction[k] < 0.0 ? -1 : 1;
      inv_direction_[k] = 1.0 / direction[k];
      moving_[k] = direction[k] != 0.0 && std::isfinite(inv_direction_[k]);
      const double extent = grid.box.hi[k] - grid.box.lo[k];
      cells_per_unit_[k] = extent > 0.0 ? grid.resolution[k] / extent : 0.0;
    }
  }

  // Clips [t_min, t_max] to the grid and finds the first cell; false if the ray misses.
  bool start(double t_min, double t_max) {
    t_start_ = t_min;
    t_end_ = t_max;
    for (int k = 0; k < 3; ++k) {
      if (moving_[k]) {
        const double t0 = crossing(k, 0), t1 = crossing(k, grid_.resolution[k]);
        t_start_ = std::max(t_start_, std::min(t0, t1));
        t_end_ = std::min(t_end_, std::max(t0, t1));
      } else if (origin_[k] < grid_.box.lo[k] || origin_[k] > grid_.box.hi[k]) {
        return false;
      }
    }
    if (!(t_start_ <= t_end_)) return false;
    for (int k = 0; k < 3; ++k) {
      const int n = grid_.resolution[k];
      if (moving_[k]) {
        const int base = step_[k] > 0 ? 0 : n - 1;
        cell_[k] = base + step_[k] * crossings(k, base, n - 1, {t_start_, kAfterAllAxes});
      } else {
        // The last cell whose lower plane is <= o_k: a ray in a plane belongs to the cell above.
        int i = static_cast<int>(
            std::clamp(std::floor((origin_[k] - grid_.box.lo[k]) * cells_per_unit_[k]), 0.0,
                       static_cast<double>(n - 1)));
        while (i < n - 1 && grid_.plane(k, i + 1) <= origin_[k]) ++i;
        while (i > 0 && grid_.plane(k, i) > origin_[k]) --i;
        cell_[k] = i;
      }
      update_next(k);
    }
    t_enter_ = t_start_;
    return true;
  }

  std::size_t cell_index() const { return grid_.linear_index(cell_.x, cell_.y, cell_.z); }
  const glm::ivec3& cell() const { return cell_; }
  double t_enter() const { return t_enter_; }
  double t_exit() const { return std::min(t_end_, next_event().t); }
  int octant() const { return direction_octant(direction_); }

  // The DDA step: takes the next event. False when the walk is over.
  bool advance() {
    const Event next = next_event();
    if (!(next.t < t_end_)) return false;
    cell_[next.axis] += step_[next.axis];
    if (cell_[next.axis] < 0 || cell_[next.axis] >= grid_.resolution[next.axis]) return false;
    t_enter_ = next.t;
    update_next(next.axis);
    return true;
  }

  // Skips the empty boxes anchored at the current cell with the given extents (each >= 1),
  // leaving through the latest of their exits. False when the walk is over.
  bool skip(std::span<const glm::ivec3> boxes) {
    Event best{-std::numeric_limits<double>::infinity(), 0};
    glm::ivec3 best_extent(1);
    for (const glm::ivec3& box : boxes) {
      glm::ivec3 extent(1);
      Event exit{std::numeric_limits<double>::infinity(), kAfterAllAxes};
      for (int k = 0; k < 3; ++k) {
        const int room = step_[k] > 0 ? grid_.resolution[k] - cell_[k] : cell_[k] + 1;
        extent[k] = std::min(box[k], room);
        if (!moving_[k]) continue;
        const Event far{crossing(k, far_plane(k, extent[k])), k};
        if (earlier(far, exit)) exit = far;
      }
      if (earlier(best, exit)) {
        best = exit;
        best_extent = extent;
      }
    }
    if (!(best.t < t_end_)) return false;
    for (int k = 0; k < 3; ++k) {
      if (!moving_[k] || k == best.axis) continue;
      cell_[k] += step_[k] * crossings(k, cell_[k], best_extent[k] - 1, best);
    }
    const int k = best.axis;
    cell_[k] += step_[k] * best_extent[k];
    if (cell_[k] < 0 || cell_[k] >= grid_.resolution[k]) return false;
    for (int j = 0; j < 3; ++j) update_next(j);
    t_enter_ = best.t;
    return true;
  }

 private:
  double crossing(int k, int plane) const {
    return (grid_.plane(k, plane) - origin_[k]) * inv_direction_[k];
  }
  // The plane through which a walk on axis k enters cell i, and the one `extent` cells ahead of
  // the current cell through which it leaves a box.
  int entry_plane(int k, int i) const { return step_[k] > 0 ? i : i + 1; }
  int far_plane(int k, int extent) const {
    return step_[k] > 0 ? cell_[k] + extent : cell_[k] - extent + 1;
  }

  void update_next(int k) {
    next_t_[k] = moving_[k] ? crossing(k, step_[k] > 0 ? cell_[k] + 1 : cell_[k])
                            : std::numeric_limits<double>::infinity();
  }
  Event next_event() const {
    Event next{next_t_[0], 0};
    for (int k = 1; k < 3; ++k)
      if (next_t_[k] < next.t) next = {next_t_[k], k};
    return next;
  }

  // On moving axis k, walking from cell `from`: how many of the next `limit` cells are entered
  // by events taken by `bound`. Events on one axis are monotone in the cell (every step of
  // plane() and of the crossing rounds monotonically), so a guess from the position at
  // bound.t, corrected against the events themselves, gives the exact count.
  int crossings(int k, int from, int limit, const Event& bound) const {
    if (limit <= 0) return 0;
    const double x = origin_[k] + bound.t * direction_[k];
    const double guess_cell = std::floor((x - grid_.box.lo[k]) * cells_per_unit_[k]);
    const double guess = step_[k] > 0 ? guess_cell - from : from - guess_cell;
    int m = guess >= limit ? limit : (guess > 0.0 ? static_cast<int>(guess) : 0);
    auto taken = [&](int count) {
      return taken_by({crossing(k, entry_plane(k, from + step_[k] * count)), k}, bound);
    };
    while (m < limit && taken(m + 1)) ++m;
    while (m > 0 && !taken(m)) --m;
    return m;
  }

  const UniformGrid& grid_;
  glm::dvec3 origin_, direction_;
  glm::dvec3 inv_direction_{0.0};
  glm::dvec3 cells_per_unit_{0.0};
  glm::ivec3 step_{1};
  std::array<bool, 3> moving_{};
  glm::ivec3 cell_{0};
  glm::dvec3 next_t_{0.0};
  double t_start_ = 0.0, t_end_ = 0.0, t_enter_ = 0.0;
};

}  // namespace

TraversalStats traverse(const UniformGrid& grid, const EmptySpaceMap& map, const glm::dvec3& origin,
                        const glm::dvec3& direction, double t_min, double t_max,
                        absl::FunctionRef<bool(const CellVisit&)> visitor) {
  if (map.resolution != grid.resolution ||
      map.values.size() != grid.cell_count() * EmptySpaceMap::bytes_per_cell(map.traversal)) {
    std::fputs(
        fmt::format("traverse: {} map of {}x{}x{} ({} bytes) used with a {}x{}x{} grid\n",
                    to_string(map.traversal), map.resolution.x, map.resolution.y, map.resolution.z,
                    map.values.size(), grid.resolution.x, grid.resolution.y, grid.resolution.z)
            .c_str(),
        stderr);
    std::abort();
  }
  TraversalStats stats;
  Walk walk(grid, origin, direction);
  if (!walk.start(t_min, t_max)) return stats;
  const int octant = walk.octant();
  for (;;) {
    ++stats.steps;
    const std::size_t cell = walk.cell_index();
    if (!grid.cell_empty(cell)) {
      if (!visitor(CellVisit{cell, walk.cell(), walk.t_enter(), walk.t_exit()})) return stats;
    } else if (EmptySpaceMap::bytes_per_cell(map.traversal) != 0) {
      std::array<glm::ivec3, 3> boxes;
      std::size_t box_count = 1;
      switch (map.traversal) {
        case Traversal::kProximityClouds:
          boxes[0] = glm::ivec3(map.proximity(cell));
          break;
        case Traversal::kAnisotropicChessboard:
          boxes[0] = glm::ivec3(map.chessboard(cell, octant));
          break;
        case Traversal::kExtendedAnisotropicChessboard: {
          const glm::u8vec4 e = map.extended(cell, octant);
          boxes = {glm::ivec3(e[1], e[0], e[0]), glm::ivec3(e[0], e[2], e[0]),
                   glm::ivec3(e[0], e[0], e[3])};
          box_count = 3;
          break;
        }
        case Traversal::kDda:
        case Traversal::kBvh:
          break;
      }
      ++stats.skips;
      if (!walk.skip(std::span<const glm::ivec3>(boxes.data(), box_count))) return stats;
      continue;
    }
    if (!walk.advance()) return stats;
  }
}

}  // namespace shardcast::scene
