#include "worker/ray_ids.h"

#include <algorithm>
#include <random>

#include <gtest/gtest.h>

namespace shardcast::worker {
namespace {

constexpr std::uint32_t kPixels = 1024 * 1024;

std::vector<std::byte> bytes_of(std::initializer_list<unsigned> values) {
  std::vector<std::byte> bytes;
  for (unsigned v : values) bytes.push_back(std::byte(v));
  return bytes;
}

// Each pixel of [0, pixels) kept with probability `density`.
std::vector<std::uint32_t> random_ids(double density, std::uint32_t pixels, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::bernoulli_distribution keep(density);
  std::vector<std::uint32_t> ids;
  for (std::uint32_t i = 0; i < pixels; ++i)
    if (keep(rng)) ids.push_back(i);
  return ids;
}

RayIdEncoding form_of(const std::vector<std::byte>& bytes) {
  return static_cast<RayIdEncoding>(std::to_integer<std::uint8_t>(bytes.at(0)));
}

void expect_round_trip(const std::vector<std::uint32_t>& ids, std::uint32_t pixels) {
  const std::vector<std::byte> bytes = encode_ray_ids(ids);
  EXPECT_EQ(bytes.size(), std::min(gaps_encoded_size(ids), bitmap_encoded_size(ids)));
  absl::StatusOr<std::vector<std::uint32_t>> decoded = decode_ray_ids(bytes, pixels);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_EQ(*decoded, ids);
}

TEST(RayIds, SparseSetsUseGapsDenseSetsUseABitmap) {
  struct Case {
    double density;
    RayIdEncoding expected;
  };
  for (const Case& c : {Case{0.0005, RayIdEncoding::kGaps}, Case{0.01, RayIdEncoding::kGaps},
                        Case{0.05, RayIdEncoding::kGaps}, Case{0.3, RayIdEncoding::kBitmap},
                        Case{0.9, RayIdEncoding::kBitmap}, Case{1.0, RayIdEncoding::kBitmap}}) {
    const std::vector<std::uint32_t> ids = random_ids(c.density, kPixels, 7);
    const std::vector<std::byte> bytes = encode_ray_ids(ids);
    EXPECT_EQ(form_of(bytes), c.expected) << "density " << c.density;
    const std::size_t other = c.expected == RayIdEncoding::kGaps ? bitmap_encoded_size(ids)
                                                                 : gaps_encoded_size(ids);
    EXPECT_LE(bytes.size(), other) << "density " << c.density;
    expect_round_trip(ids, kPixels);
  }
}

TEST(RayIds, ManyRandomSetsRoundTrip) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> density_exponent(-5.0, 0.0);
  std::uniform_int_distribution<std::uint32_t> pixels(1, 5000);
  for (std::uint32_t trial = 0; trial < 300; ++trial) {
    const std::uint32_t count = pixels(rng);
    expect_round_trip(random_ids(std::pow(10.0, density_exponent(rng)), count, trial), count);
  }
}

TEST(RayIds, EdgeIds) {
  expect_round_trip({0}, kPixels);
  expect_round_trip({kPixels - 1}, kPixels);
  expect_round_trip({0, kPixels - 1}, kPixels);
  expect_round_trip({0, 1, 2, 3, kPixels - 1}, kPixels);
  expect_round_trip({0}, 1);
  // The largest frame's last pixel and the largest 32-bit id take 4 and 5 LEB128 bytes.
  expect_round_trip({16384u * 16384u - 1}, 16384u * 16384u);
  expect_round_trip({0xFFFFFFFEu}, 0xFFFFFFFFu);
  // A full span is a bitmap of whole bytes and one of a ragged last byte.
  std::vector<std::uint32_t> run(64);
  for (std::uint32_t i = 0; i < run.size(); ++i) run[i] = 1000 + i;
  expect_round_trip(run, kPixels);
  EXPECT_EQ(form_of(encode_ray_ids(run)), RayIdEncoding::kBitmap);
  run.pop_back();
  expect_round_trip(run, kPixels);
}

TEST(RayIds, EmptySetIsTwoBytes) {
  const std::vector<std::byte> bytes = encode_ray_ids({});
  EXPECT_EQ(bytes, bytes_of({0x00, 0x00}));
  absl::StatusOr<std::vector<std::uint32_t>> decoded = decode_ray_ids(bytes, kPixels);
  ASSERT_TRUE(decoded.ok()) << decoded.status();
  EXPECT_TRUE(decoded->empty());
  expect_round_trip({}, 0);
}

TEST(RayIds, CorruptInputIsRefused) {
  struct Case {
    const char* what;
    std::vector<std::byte> bytes;
    absl::StatusCode code;
  };
  const auto data_loss = absl::StatusCode::kDataLoss;
  const auto invalid = absl::StatusCode::kInvalidArgument;
  const std::vector<Case> cases = {
      {"no bytes", {}, data_loss},
      {"unknown form", bytes_of({0x02, 0x00}), data_loss},
      {"gaps without a count", bytes_of({0x00}), data_loss},
      {"truncated count", bytes_of({0x00, 0x80}), data_loss},
      {"count beyond the bytes", bytes_of({0x00, 0x05, 0x01}), data_loss},
      {"huge count", bytes_of({0x00, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F}), data_loss},
      {"truncated first id", bytes_of({0x00, 0x02, 0x81, 0x81}), data_loss},
      {"truncated gap", bytes_of({0x00, 0x02, 0x01, 0x80}), data_loss},
      {"missing gap", bytes_of({0x00, 0x03, 0x01, 0x01}), data_loss},
      {"zero gap", bytes_of({0x00, 0x02, 0x05, 0x00}), data_loss},
      {"LEB128 of six bytes", bytes_of({0x00, 0x01, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00}),
       data_loss},
      {"LEB128 beyond 32 bits", bytes_of({0x00, 0x01, 0x80, 0x80, 0x80, 0x80, 0x10}), data_loss},
      {"LEB128 not in its shortest form", bytes_of({0x00, 0x01, 0x85, 0x00}), data_loss},
      {"bytes left over", bytes_of({0x00, 0x01, 0x05, 0x07}), data_loss},
      {"empty set with bytes left over", bytes_of({0x00, 0x00, 0x00}), data_loss},
      {"first id out of range", bytes_of({0x00, 0x01, 0x80, 0x80, 0x40}), invalid},
      {"id out of range by a gap", bytes_of({0x00, 0x02, 0x01, 0xFF, 0xFF, 0x3F}), invalid},
      {"gap sum wrapping 32 bits",
       bytes_of({0x00, 0x02, 0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F}), invalid},
      {"bitmap without a span", bytes_of({0x01, 0x00}), data_loss},
      {"bitmap of span 0", bytes_of({0x01, 0x00, 0x00}), data_loss},
      {"bitmap too short", bytes_of({0x01, 0x00, 0x10, 0x01}), data_loss},
      {"bitmap too long", bytes_of({0x01, 0x00, 0x08, 0x81, 0x00}), data_loss},
      {"bitmap padding set", bytes_of({0x01, 0x00, 0x03, 0x0D}), data_loss},
      {"bitmap not starting with an id", bytes_of({0x01, 0x00, 0x03, 0x06}), data_loss},
      {"bitmap not ending with an id", bytes_of({0x01, 0x00, 0x03, 0x03}), data_loss},
      {"bitmap beyond the frame", bytes_of({0x01, 0x80, 0x80, 0x40, 0x01, 0x01}), invalid},
      {"bitmap span wrapping 32 bits",
       bytes_of({0x01, 0xFF, 0xFF, 0xFF, 0xFF, 0x0F, 0x02, 0x03}), invalid},
  };
  for (const Case& c : cases) {
    absl::StatusOr<std::vector<std::uint32_t>> decoded = decode_ray_ids(c.bytes, kPixels);
    ASSERT_FALSE(decoded.ok()) << c.what;
    EXPECT_EQ(decoded.status().code(), c.code) << c.what << ": " << decoded.status();
    EXPECT_FALSE(decoded.status().message().empty()) << c.what;
  }
}

TEST(RayIds, TruncatingAnyEncodingIsRefused) {
  for (double density : {0.001, 0.5}) {
    const std::vector<std::byte> bytes = encode_ray_ids(random_ids(density, 20000, 3));
    for (std::size_t size = 0; size < bytes.size(); ++size) {
      const std::span<const std::byte> prefix(bytes.data(), size);
      EXPECT_FALSE(decode_ray_ids(prefix, 20000).ok()) << "prefix of " << size << " bytes";
    }
  }
}

TEST(RayIds, RandomBytesNeverCrash) {
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> length(0, 40);
  std::uniform_int_distribution<int> byte(0, 255);
  std::uniform_int_distribution<int> form(0, 2);
  std::size_t accepted = 0;
  for (int trial = 0; trial < 10000; ++trial) {
    std::vector<std::byte> bytes(static_cast<std::size_t>(length(rng)));
    for (std::byte& b : bytes) b = std::byte(static_cast<unsigned char>(byte(rng)));
    // Mostly valid form bytes, so the fuzzing reaches past the first byte.
    if (!bytes.empty()) bytes[0] = std::byte(static_cast<unsigned char>(form(rng)));
    absl::StatusOr<std::vector<std::uint32_t>> decoded = decode_ray_ids(bytes, 4096);
    if (!decoded.ok()) continue;
    ++accepted;
    // Whatever decodes is a valid set, and re-encodes to the same bytes (one encoding a set).
    EXPECT_TRUE(std::is_sorted(decoded->begin(), decoded->end()));
    EXPECT_TRUE(std::adjacent_find(decoded->begin(), decoded->end()) == decoded->end());
    for (std::uint32_t id : *decoded) EXPECT_LT(id, 4096u);
    if (form_of(bytes) == form_of(encode_ray_ids(*decoded))) {
      EXPECT_EQ(encode_ray_ids(*decoded), bytes);
    }
  }
  EXPECT_GT(accepted, 0u);
}

}  // namespace
}  // namespace shardcast::worker
