// scene/image: the sRGB encoding of frames (by table) equal to the conventions' formula, and the
// image comparisons and resampling the benchmarks rest on: PSNR's scale, the box filter, and
// bilinear resizing as GL_LINEAR does it (centres aligned, edges clamped).

#include <gtest/gtest.h>

#include <bit>
#include <cstdint>
#include <limits>

#include "scene/image/image_io.h"
#include "scene/image/image_ops.h"

namespace {

using shardcast::scene::Rgb8Image;

Rgb8Image grey(std::uint32_t w, std::uint32_t h, const std::vector<std::uint8_t>& values) {
  Rgb8Image image{w, h, {}};
  for (std::uint8_t v : values) image.rgb.insert(image.rgb.end(), {v, v, v});
  return image;
}

// to_srgb8 encodes by table; every value must come out as encode_srgb8 (the formula) gives it:
// a sweep over the floats of [0, 1] by their bits, each table threshold's neighbours, and the
// values outside.
TEST(ImageOps, FramesEncodeToSrgb8ExactlyAsTheFormula) {
  std::vector<float> values = {0.0f, -0.0f, -1.0f, 1.0f, 2.0f,
                               std::numeric_limits<float>::infinity(),
                               -std::numeric_limits<float>::infinity(),
                               std::numeric_limits<float>::quiet_NaN(),
                               std::numeric_limits<float>::denorm_min(), 0.0031308f};
  for (std::uint32_t bits = 0; bits <= 0x3F800000u; bits += 97) {
    values.push_back(std::bit_cast<float>(bits));
  }
  // Around every step of the encoding: found by the formula itself, two floats either side.
  for (int b = 1; b <= 255; ++b) {
    std::uint32_t lo = 0, hi = 0x3F800000u;
    while (hi - lo > 1) {
      const std::uint32_t mid = lo + (hi - lo) / 2;
      (shardcast::scene::encode_srgb8(std::bit_cast<float>(mid)) >= b ? hi : lo) = mid;
    }
    for (std::uint32_t d = 0; d < 4; ++d) values.push_back(std::bit_cast<float>(hi - 2 + d));
  }
  shardcast::scene::Frame frame(static_cast<std::uint32_t>((values.size() + 2) / 3), 1);
  for (std::size_t i = 0; i < 3 * frame.pixel_count(); ++i) {
    frame.rgb[i / 3][static_cast<int>(i % 3)] = values[std::min(i, values.size() - 1)];
  }
  const Rgb8Image image = shardcast::scene::to_srgb8(frame);
  std::size_t wrong = 0;
  for (std::size_t i = 0; i < values.size(); ++i) {
    if (image.rgb[i] != shardcast::scene::encode_srgb8(values[i]) && wrong++ < 5) {
      ADD_FAILURE() << "value " << values[i] << " (bits " << std::bit_cast<std::uint32_t>(values[i])
                    << "): " << int(image.rgb[i]) << ", the formula "
                    << int(shardcast::scene::encode_srgb8(values[i]));
    }
  }
  EXPECT_EQ(wrong, 0u);
}

TEST(ImageOps, PsnrIsCappedForIdenticalImagesAndFallsWithTheError) {
  const Rgb8Image a = grey(2, 1, {10, 200});
  EXPECT_EQ(*shardcast::scene::psnr(a, a), 99.0);
  // Every channel off by 1: MSE 1, so 20 log10(255).
  EXPECT_NEAR(*shardcast::scene::psnr(a, grey(2, 1, {11, 201})), 48.1308, 1e-3);
  EXPECT_LT(*shardcast::scene::psnr(a, grey(2, 1, {20, 210})),
            *shardcast::scene::psnr(a, grey(2, 1, {11, 201})));
  EXPECT_FALSE(shardcast::scene::psnr(a, grey(1, 2, {10, 200})).ok());
}

TEST(ImageOps, DownsampleAveragesBlocks) {
  const Rgb8Image d = shardcast::scene::downsample(grey(2, 2, {0, 10, 20, 30}), 2);
  ASSERT_EQ(d.width, 1u);
  EXPECT_EQ(d.rgb[0], 15);
}

TEST(ImageOps, ResizeBilinearKeepsCornersAndInterpolatesBetweenCentres) {
  // Two pixels 0 and 100 stretched to four: centres at 0.25, 0.75 of the way; the outer
  // quarter-pixels clamp to the edge values.
  const Rgb8Image wide = shardcast::scene::resize_bilinear(grey(2, 1, {0, 100}), 4, 1);
  ASSERT_EQ(wide.width, 4u);
  ASSERT_EQ(wide.rgb.size(), 12u);
  EXPECT_EQ(wide.rgb[0], 0);
  EXPECT_EQ(wide.rgb[3], 25);
  EXPECT_EQ(wide.rgb[6], 75);
  EXPECT_EQ(wide.rgb[9], 100);
  // The same size is the same image.
  const Rgb8Image same = grey(3, 2, {1, 2, 3, 4, 5, 6});
  EXPECT_EQ(shardcast::scene::resize_bilinear(same, 3, 2).rgb, same.rgb);
}

}  // namespace
