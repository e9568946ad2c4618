#pragma once
// Empty-space maps over a UniformGrid and the CPU reference traversal that reads them.
//
// The GPU ray caster (Es 2005, Es & Isler 2007, as used in Topcu's thesis section 3.1) walks the
// grid with one of four traversals. This header is their specification: the GLSL kernels
// implement the same rules, and the property test proves on the CPU that every accelerated
// traversal reports exactly the non-empty cells that 3D-DDA reports, in the same order, with
// the same [t_enter, t_exit] per cell.
//
// ## Terms
// Cell c = (cx, cy, cz); "non-empty" means the grid lists at least one triangle in it. Cells
// outside the grid count as empty (a ray leaves the grid there anyway). The octant of a ray
// direction d is the sign vector s, s_k = -1 where d_k < 0, else +1 (a zero component counts
// as +1: the ray never changes cell on that axis, so either sign is safe). Its index is
//   octant = (d.x < 0 ? 1 : 0) | (d.y < 0 ? 2 : 0) | (d.z < 0 ? 4 : 0).
// The box of cells anchored at c with extents (ex, ey, ez) >= 1 in octant s is
//   B_s(c, e) = { c + (s_x a, s_y b, s_z w) : 0 <= a < ex, 0 <= b < ey, 0 <= w < ez },
// c at its corner, reaching ahead in the ray's direction. A ray in cell c whose direction has
// octant s never again has a cell index behind c on any axis, so once B_s(c, e) holds only
// empty cells, every cell the ray crosses before it leaves B_s(c, e) is empty: skipping to the
// point where it leaves is exact, never an approximation.
//
// ## The maps (uint8 per value, saturating at 255 = "255 or more"; 0 exactly for non-empty)
// - kDda: no map (0 bytes).
// - kProximityClouds (Cohen & Sheffer 1994): pc[c] = the chessboard (L-infinity) distance in
//   cells from c to the nearest non-empty cell, max(|dx|, |dy|, |dz|). The cube of side
//   2 pc - 1 centred on c is empty; its part ahead of the ray is B_s(c, (pc, pc, pc)) for
//   every octant, which is what the traverser skips. Layout: values[c], 1 byte per cell
//   (an R8UI buffer texture, or a 3D texture of the grid's resolution).
// - kAnisotropicChessboard (ACD): per octant, acd[c][s] = the chessboard distance from c to the
//   nearest non-empty cell in the closed octant { c + (s_x a, s_y b, s_z w) : a, b, w >= 0 },
//   i.e. the largest r with B_s(c, (r, r, r)) empty. Always >= pc (it ignores what lies behind
//   the ray). Computed by one sweep per octant, r(c) = 1 + min over the 7 cells c + s*delta,
//   delta in {0,1}^3 \ 0. Layout: values[8 * c + octant], 8 bytes per cell (two RGBA8UI texels
//   per cell or an R8UI buffer texture of 8 * cells texels).
// - kExtendedAnisotropicChessboard (EACD, Es & Isler 2007): the ACD cube stretched along each
//   axis separately. With r = acd[c][s], e_k = the largest e >= r such that the box with
//   extent e on axis k and r on the two other axes, B_s(c, r..e..r), is empty (255 where it
//   never meets a non-empty cell). A ray leaves the ACD cube through the face of some axis k
//   and then stays in the box stretched along k until it leaves that, so it may skip to the
//   LATEST of the three stretched boxes' exits. Layout: 4 bytes per (cell, octant),
//   values[4 * (8 * c + octant) + j] with j = 0: r, 1: e_x, 2: e_y, 3: e_z (one RGBA8UI
//   texel per (cell, octant), texel index 8 * c + octant; 32 bytes per cell). Non-empty cells
//   hold (0, 0, 0, 0). The paper's text was not at hand; this is the per-octant, per-axis
//   extension of ACD as described, with the exact definition above, checked by brute force.
//
// At GridOptions' default max_cells (2^24) the largest layout is 2^27 texels, which is
// exactly llvmpipe's MAX_TEXTURE_BUFFER_SIZE; the EACD map of 2^24 cells (512 MiB) does not
// fit one 128 MiB SSBO: above 4M cells an SSBO upload must be split.
//
// ## The traversal (the rule the kernels implement)
// Planes: plane(k, i) of UniformGrid; the ray crosses plane i of axis k at
//   t_k(i) = (plane(k, i) - o_k) * inv_d_k,  inv_d_k = 1 / d_k,
// and axis k is "moving" only where inv_d_k is finite and non-zero; a non-moving axis never
// crosses a plane and nothing divides by zero (GLSL leaves x / 0 undefined: the kernel must
// branch on the component, not rely on infinities). The ray is clipped to the grid by the
// slabs [t_k(0), t_k(n_k)] of moving axes (a non-moving axis needs lo_k <= o_k <= hi_k) and to
// [t_min, t_max]: [t_start, t_end]; if t_start > t_end nothing is visited.
//
// Events: crossing plane i on moving axis k is the event (t_k(i), k); events are ordered by t,
// then by axis (x before y before z). That total order is the whole definition of 3D-DDA:
//   - the first cell has, per moving axis, every plane with t_k(i) <= t_start already crossed
//     (a ray starting on a plane is in the cell ahead of it), and per non-moving axis the last
//     cell whose lower plane is <= o_k (a ray in a plane belongs to the cell above it);
//   - then events are taken in order; an event with t >= t_end, or one that leaves the grid,
//     ends the walk. A ray through an edge or a corner takes its simultaneous crossings one
//     at a time in axis order, so it visits the zero-length cells between them.
// Every cell of the walk is reported (to the visitor, if non-empty) with t_enter = the time
// of the event that entered it (t_start for the first) and t_exit = min(t_end, next event).
// Consecutive cells share their boundary time, so the reported intervals cover [t_start,
// t_end] without gaps: every point of the segment lies in a reported closed cell box.
//
// Skips: in an empty cell c an accelerated traversal reads its map and forms the box (for PC
// and ACD B_s(c, (r, r, r)); for EACD the three stretched boxes), each extent first clamped to
// the grid (e_k <= n_k - c_k going up, <= c_k + 1 going down). A box's exit event is the
// earliest, in the event order, of its far planes' crossings (c_k + e_k going up, c_k - e_k + 1
// going down, moving axes only); for EACD the latest of the three boxes' exit events is used.
// If the exit event has t >= t_end (or none exists) the walk ends. Otherwise the walk moves to
// exactly the state the DDA has after taking every event up to and including the exit event:
// on the exit axis one step past the far plane (ending the walk if that leaves the grid); on
// every other moving axis, the count of its planes inside the box whose events are <= the exit
// event, found by a guess from the position at the exit time and exact corrections against
// the events themselves. The new cell's t_enter is the exit event's t. Because the box is
// empty and each axis moves monotonically, the DDA visits only empty cells in between, so the
// two walks report the same non-empty cells with the same times, bit for bit.

#include <absl/functional/function_ref.h>
#include <absl/status/statusor.h>

#include <cstddef>
#include <cstdint>
#include <glm/vec3.hpp>
#include <glm/vec4.hpp>
#include <span>
#include <string_view>
#include <vector>

#include "scene/grid.h"

namespace shardcast::scene {

// The caster's traversals: the thesis's four walks of the uniform grid, and a bounding volume
// hierarchy (scene/bvh_layout.h), which walks no grid and has no map here.
enum class Traversal : std::uint8_t {
  kDda,                            // Amanatides & Woo 1987
  kProximityClouds,                // Cohen & Sheffer 1994
  kAnisotropicChessboard,          // ACD
  kExtendedAnisotropicChessboard,  // EACD, Es & Isler 2007
  kBvh,                            // Aila & Laine 2009's walk of a binned-SAH hierarchy
};

// The grid traversals, in the enum's order.
inline const std::vector<Traversal> kGridTraversals = {
    Traversal::kDda, Traversal::kProximityClouds, Traversal::kAnisotropicChessboard,
    Traversal::kExtendedAnisotropicChessboard};
// Every traversal, in the enum's order.
inline const std::vector<Traversal> kAllTraversals = {
    Traversal::kDda, Traversal::kProximityClouds, Traversal::kAnisotropicChessboard,
    Traversal::kExtendedAnisotropicChessboard, Traversal::kBvh};

// "dda", "pc", "acd", "eacd", "bvh".
std::string_view to_string(Traversal traversal);
// The inverse of to_string; InvalidArgument names the accepted spellings.
absl::StatusOr<Traversal> parse_traversal(std::string_view name);
// Whether any of `traversals` walks the grid (all but the hierarchy do): else no grid is built.
inline bool walks_a_grid(std::span<const Traversal> traversals) {
  for (Traversal t : traversals) {
    if (t != Traversal::kBvh) return true;
  }
  return false;
}

inline int direction_octant(const glm::dvec3& d) {
  return (d.x < 0.0 ? 1 : 0) | (d.y < 0.0 ? 2 : 0) | (d.z < 0.0 ? 4 : 0);
}

struct EmptySpaceMap {
  Traversal traversal = Traversal::kDda;
  glm::ivec3 resolution{1};          // the grid's
  std::vector<std::uint8_t> values;  // layout per traversal, see the top of this file

  // Bytes per grid cell: 0, 1, 8, 32 (0 for bvh: no map).
  static constexpr std::size_t bytes_per_cell(Traversal traversal) {
    switch (traversal) {
      case Traversal::kDda:
        return 0;
      case Traversal::kProximityClouds:
        return 1;
      case Traversal::kAnisotropicChessboard:
        return 8;
      case Traversal::kExtendedAnisotropicChessboard:
        return 32;
      case Traversal::kBvh:
        return 0;
    }
    return 0;
  }
  std::size_t byte_size() const { return values.size(); }

  std::uint8_t proximity(std::size_t cell) const { return values[cell]; }
  std::uint8_t chessboard(std::size_t cell, int octant) const {
    return values[8 * cell + static_cast<std::size_t>(octant)];
  }
  // (r, e_x, e_y, e_z) of an EACD map.
  glm::u8vec4 extended(std::size_t cell, int octant) const {
    const std::uint8_t* v = &values[4 * (8 * cell + static_cast<std::size_t>(octant))];
    return {v[0], v[1], v[2], v[3]};
  }
};

// Which cells of a grid list a triangle, a bit each: all that the maps are built from. A GPU
// scene keeps this (1/32 of the grid's offsets) so that it can build a map when a frame first
// asks for it, after the grid's lists have gone to the GPU.
struct GridOccupancy {
  glm::ivec3 resolution{1};
  std::vector<std::uint64_t> bits;  // bit c % 64 of word c / 64: cell c is non-empty

  static GridOccupancy of(const UniformGrid& grid);
  bool occupied(std::size_t cell) const { return (bits[cell >> 6] >> (cell & 63)) & 1u; }
  std::size_t cell_count() const {
    return static_cast<std::size_t>(resolution.x) * resolution.y * resolution.z;
  }
  std::size_t byte_size() const { return bits.size() * sizeof(std::uint64_t); }
};

// Builds the map of `traversal` for a grid of that occupancy (an empty map for kDda). O(cells)
// work per octant (ACD: 8 sweeps of 7 reads; EACD adds per octant and axis a 2D sweep and a
// monotone-stack sweep); octants are shared among `threads` threads.
EmptySpaceMap build_empty_space_map(const GridOccupancy& occupancy, Traversal traversal,
                                    int threads = 2);
inline EmptySpaceMap build_empty_space_map(const UniformGrid& grid, Traversal traversal,
                                           int threads = 2) {
  return build_empty_space_map(GridOccupancy::of(grid), traversal, threads);
}

// What the visitor gets for each non-empty cell, in ray order.
struct CellVisit {
  std::size_t cell;  // linear index
  glm::ivec3 coords;
  double t_enter;  // the ray parameter where it enters the cell (see the rules above)
  double t_exit;
};

struct TraversalStats {
  std::uint64_t steps = 0;  // cells the walk stood in (each one map or offsets read)
  std::uint64_t skips = 0;  // steps that skipped an empty box
};

// Walks the ray origin + t * direction, t in [t_min, t_max], through `grid`, using `map`
// (built for this grid; its traversal picks the method), and calls `visitor` for every
// non-empty cell in order until it returns false. `direction` need not be unit length; all
// inputs must be finite.
TraversalStats traverse(const UniformGrid& grid, const EmptySpaceMap& map, const glm::dvec3& origin,
                        const glm::dvec3& direction, double t_min, double t_max,
                        absl::FunctionRef<bool(const CellVisit&)> visitor);

}  // namespace shardcast::scene
