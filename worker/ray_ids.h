#pragma once
// The wire form of a batch of ray ids (pixel indices, y * width + x) passed between workers.
//
// A batch is a sorted set of ids, and which form is smaller depends on its density: a sparse
// set (rays scattered over the frame) is cheapest as gaps, a dense one (a cell's whole screen
// footprint) as a bitmap, at 1 bit a pixel of its span. The encoder writes both sizes down and
// picks the smaller: a batch costs at most 1 to 5 bytes a gap or 1 bit a pixel of its span,
// whichever is less, plus a few bytes of header.
//
// Layout (LEB128: 7 bits a byte, low group first, high bit set on every byte but the last; at
// most 5 bytes for a 32-bit value, and nothing beyond bit 31):
//   gaps:   0x00, LEB128 count, then for count > 0: LEB128 first id, count - 1 LEB128 gaps
//           (each id minus the one before; 0 is not a gap)
//   bitmap: 0x01, LEB128 first id, LEB128 span (last - first + 1, >= 1), ceil(span / 8) bytes;
//           bit i (byte i / 8, bit i % 8 from the least significant) says whether first + i is
//           in the set. Bits 0 and span - 1 are set and the padding bits are 0, so every set
//           has exactly one bitmap.
// The empty set is the two bytes 0x00 0x00.

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "absl/status/statusor.h"

namespace shardcast::worker {

enum class RayIdEncoding : std::uint8_t { kGaps = 0, kBitmap = 1 };

// `sorted_ids` must be strictly increasing (what the routing produces); the smaller of the two
// forms, gaps where they tie.
std::vector<std::byte> encode_ray_ids(std::span<const std::uint32_t> sorted_ids);

// The sizes each form would take, for logs and tests.
std::size_t gaps_encoded_size(std::span<const std::uint32_t> sorted_ids);
std::size_t bitmap_encoded_size(std::span<const std::uint32_t> sorted_ids);

// The ids of an encoded batch, every one checked below pixel_count. DATA_LOSS naming the
// problem for bytes that are not an encoding (empty, unknown form, truncated or overlong
// LEB128, a zero gap, a bitmap of the wrong length or with stray bits, bytes left over);
// INVALID_ARGUMENT for a well-formed batch with an id >= pixel_count (a batch of another
// frame size).
absl::StatusOr<std::vector<std::uint32_t>> decode_ray_ids(std::span<const std::byte> bytes,
                                                          std::uint32_t pixel_count);

}  // namespace shardcast::worker
