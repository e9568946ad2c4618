#include "worker/ray_ids.h"

#include <bit>
#include <cstdint>

#include <fmt/format.h>

namespace shardcast::worker {
namespace {

constexpr std::size_t kMaxLeb128Bytes = 5;  // 35 bits hold a 32-bit value

std::size_t leb128_size(std::uint32_t value) {
  std::size_t bytes = 1;
  for (; value >= 0x80; value >>= 7) ++bytes;
  return bytes;
}

void put_leb128(std::vector<std::byte>& out, std::uint32_t value) {
  for (; value >= 0x80; value >>= 7) out.push_back(std::byte((value & 0x7F) | 0x80));
  out.push_back(std::byte(value));
}

// Reads the encoding front to back; every read is checked against the bytes left.
class Reader {
 public:
  explicit Reader(std::span<const std::byte> bytes) : bytes_(bytes) {}

  std::size_t position() const { return position_; }
  std::size_t remaining() const { return bytes_.size() - position_; }
  std::span<const std::byte> take(std::size_t count) {
    const std::span<const std::byte> part = bytes_.subspan(position_, count);
    position_ += count;
    return part;
  }

  absl::StatusOr<std::uint32_t> leb128(const char* what) {
    const std::size_t start = position_;
    std::uint32_t value = 0;
    for (std::size_t k = 0; k < kMaxLeb128Bytes; ++k) {
      if (position_ == bytes_.size()) {
        return absl::DataLossError(fmt::format(
            "ray id batch: {} truncated at byte {} (a LEB128 value started at byte {})", what,
            position_, start));
      }
      const auto byte = std::to_integer<std::uint32_t>(bytes_[position_++]);
      // The fifth byte holds bits 28..31: anything above them does not fit 32 bits.
      if (k == kMaxLeb128Bytes - 1 && byte > 0x0F) {
        return absl::DataLossError(fmt::format(
            "ray id batch: {} at byte {} overflows 32 bits", what, start));
      }
      value |= (byte & 0x7F) << (7 * k);
      if ((byte & 0x80) == 0) {
        // A zero last byte adds nothing: only the shortest form is accepted, so every set
        // has one encoding.
        if (k > 0 && byte == 0) {
          return absl::DataLossError(fmt::format(
              "ray id batch: {} at byte {} is not in its shortest form", what, start));
        }
        return value;
      }
    }
    return absl::DataLossError(
        fmt::format("ray id batch: {} at byte {} is longer than 32 bits", what, start));
  }

 private:
  std::span<const std::byte> bytes_;
  std::size_t position_ = 0;
};

absl::Status out_of_range(std::uint64_t id, std::uint32_t pixel_count) {
  return absl::InvalidArgumentError(
      fmt::format("ray id batch: id {} is not a pixel of a {}-pixel frame", id, pixel_count));
}

absl::StatusOr<std::vector<std::uint32_t>> decode_gaps(Reader& reader,
                                                       std::uint32_t pixel_count) {
  absl::StatusOr<std::uint32_t> count = reader.leb128("the id count");
  if (!count.ok()) return count.status();
  std::vector<std::uint32_t> ids;
  if (*count == 0) return ids;
  // Every value takes at least one byte: a count beyond the bytes left is corrupt, and is
  // refused before it sizes anything.
  if (*count > reader.remaining()) {
    return absl::DataLossError(fmt::format(
        "ray id batch: {} ids claimed but only {} bytes left", *count, reader.remaining()));
  }
  ids.reserve(*count);
  absl::StatusOr<std::uint32_t> first = reader.leb128("the first id");
  if (!first.ok()) return first.status();
  if (*first >= pixel_count) return out_of_range(*first, pixel_count);
  ids.push_back(*first);
  for (std::uint32_t i = 1; i < *count; ++i) {
    const std::size_t at = reader.position();
    absl::StatusOr<std::uint32_t> gap = reader.leb128("a gap");
    if (!gap.ok()) return gap.status();
    if (*gap == 0) {
      return absl::DataLossError(fmt::format(
          "ray id batch: zero gap at byte {} (ids must increase)", at));
    }
    const std::uint64_t id = std::uint64_t{ids.back()} + *gap;
    if (id >= pixel_count) return out_of_range(id, pixel_count);
    ids.push_back(static_cast<std::uint32_t>(id));
  }
  return ids;
}

absl::StatusOr<std::vector<std::uint32_t>> decode_bitmap(Reader& reader,
                                                         std::uint32_t pixel_count) {
  absl::StatusOr<std::uint32_t> first = reader.leb128("the first id");
  if (!first.ok()) return first.status();
  absl::StatusOr<std::uint32_t> span = reader.leb128("the bitmap span");
  if (!span.ok()) return span.status();
  if (*span == 0) return absl::DataLossError("ray id batch: bitmap of span 0");
  const std::size_t bitmap_bytes = (std::size_t{*span} + 7) / 8;
  if (reader.remaining() != bitmap_bytes) {
    return absl::DataLossError(fmt::format(
        "ray id batch: a bitmap of span {} takes {} bytes, {} are left", *span, bitmap_bytes,
        reader.remaining()));
  }
  const std::uint64_t last = std::uint64_t{*first} + *span - 1;
  if (last >= pixel_count) return out_of_range(last, pixel_count);
  const std::span<const std::byte> bitmap = reader.take(bitmap_bytes);

  const unsigned used_bits = static_cast<unsigned>((*span - 1) % 8) + 1;  // in the last byte
  const auto last_byte = std::to_integer<unsigned>(bitmap.back());
  if ((last_byte >> used_bits) != 0) {
    return absl::DataLossError("ray id batch: bitmap padding bits are set");
  }
  if ((std::to_integer<unsigned>(bitmap.front()) & 1u) == 0 ||
      (last_byte & (1u << (used_bits - 1))) == 0) {
    return absl::DataLossError("ray id batch: bitmap does not start and end with an id");
  }
  std::size_t count = 0;
  for (const std::byte b : bitmap)
    count += static_cast<std::size_t>(std::popcount(std::to_integer<unsigned>(b)));
  std::vector<std::uint32_t> ids;
  ids.reserve(count);
  for (std::size_t i = 0; i < bitmap.size(); ++i) {
    for (auto bits = std::to_integer<unsigned>(bitmap[i]); bits != 0; bits &= bits - 1) {
      const auto bit = static_cast<std::uint32_t>(std::countr_zero(bits));
      ids.push_back(*first + static_cast<std::uint32_t>(8 * i) + bit);
    }
  }
  return ids;
}

}  // namespace

std::size_t gaps_encoded_size(std::span<const std::uint32_t> sorted_ids) {
  std::size_t size = 1 + leb128_size(static_cast<std::uint32_t>(sorted_ids.size()));
  if (sorted_ids.empty()) return size;
  size += leb128_size(sorted_ids.front());
  for (std::size_t i = 1; i < sorted_ids.size(); ++i)
    size += leb128_size(sorted_ids[i] - sorted_ids[i - 1]);
  return size;
}

std::size_t bitmap_encoded_size(std::span<const std::uint32_t> sorted_ids) {
  if (sorted_ids.empty()) return SIZE_MAX;  // a bitmap names at least one id
  const std::uint32_t span = sorted_ids.back() - sorted_ids.front() + 1;
  return 1 + leb128_size(sorted_ids.front()) + leb128_size(span) + (std::size_t{span} + 7) / 8;
}

std::vector<std::byte> encode_ray_ids(std::span<const std::uint32_t> sorted_ids) {
  const std::size_t gaps_size = gaps_encoded_size(sorted_ids);
  const std::size_t bitmap_size = bitmap_encoded_size(sorted_ids);
  std::vector<std::byte> out;
  if (gaps_size <= bitmap_size) {
    out.reserve(gaps_size);
    out.push_back(std::byte{static_cast<std::uint8_t>(RayIdEncoding::kGaps)});
    put_leb128(out, static_cast<std::uint32_t>(sorted_ids.size()));
    if (sorted_ids.empty()) return out;
    put_leb128(out, sorted_ids.front());
    for (std::size_t i = 1; i < sorted_ids.size(); ++i)
      put_leb128(out, sorted_ids[i] - sorted_ids[i - 1]);
    return out;
  }
  const std::uint32_t first = sorted_ids.front();
  const std::uint32_t span = sorted_ids.back() - first + 1;
  out.reserve(bitmap_size);
  out.push_back(std::byte{static_cast<std::uint8_t>(RayIdEncoding::kBitmap)});
  put_leb128(out, first);
  put_leb128(out, span);
  const std::size_t header = out.size();
  out.resize(header + (std::size_t{span} + 7) / 8, std::byte{0});
  for (const std::uint32_t id : sorted_ids) {
    const std::uint32_t bit = id - first;
    out[header + bit / 8] |= std::byte(1u << (bit % 8));
  }
  return out;
}

absl::StatusOr<std::vector<std::uint32_t>> decode_ray_ids(std::span<const std::byte> bytes,
                                                          std::uint32_t pixel_count) {
  if (bytes.empty()) return absl::DataLossError("ray id batch: no bytes");
  Reader reader(bytes);
  const auto form = std::to_integer<std::uint8_t>(reader.take(1).front());
  absl::StatusOr<std::vector<std::uint32_t>> ids;
  if (form == static_cast<std::uint8_t>(RayIdEncoding::kGaps)) {
    ids = decode_gaps(reader, pixel_count);
  } else if (form == static_cast<std::uint8_t>(RayIdEncoding::kBitmap)) {
    ids = decode_bitmap(reader, pixel_count);
  } else {
    return absl::DataLossError(fmt::format("ray id batch: unknown form {}", form));
  }
  if (ids.ok() && reader.remaining() != 0) {
    return absl::DataLossError(fmt::format("ray id batch: {} bytes left over after the ids",
                                           reader.remaining()));
  }
  return ids;
}

}  // namespace shardcast::worker
