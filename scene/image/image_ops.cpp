#include "scene/image/image_ops.h"

#include <algorithm>
#include <cmath>

#include <fmt/format.h>

namespace shardcast::scene {

absl::StatusOr<double> psnr(const Rgb8Image& a, const Rgb8Image& b) {
  if (a.width != b.width || a.height != b.height) {
    return absl::InternalError(fmt::format("PSNR of a {}x{} and a {}x{} image", a.width, a.height,
                                           b.width, b.height));
  }
  double sum = 0.0;
  for (std::size_t i = 0; i < a.rgb.size(); ++i) {
    const double d = static_cast<double>(a.rgb[i]) - static_cast<double>(b.rgb[i]);
    sum += d * d;
  }
  const double mse = sum / static_cast<double>(std::max<std::size_t>(a.rgb.size(), 1));
  return mse == 0.0 ? 99.0 : 10.0 * std::log10(255.0 * 255.0 / mse);
}

Rgb8Image downsample(const Rgb8Image& image, std::uint32_t factor) {
  Rgb8Image out;
  out.width = image.width / factor;
  out.height = image.height / factor;
  out.rgb.resize(std::size_t{out.width} * out.height * 3);
  for (std::uint32_t y = 0; y < out.height; ++y) {
    for (std::uint32_t x = 0; x < out.width; ++x) {
      for (int c = 0; c < 3; ++c) {
        std::uint32_t sum = 0;
        for (std::uint32_t j = 0; j < factor; ++j) {
          for (std::uint32_t i = 0; i < factor; ++i) {
            sum += image.rgb[(std::size_t{y * factor + j} * image.width + x * factor + i) * 3 +
                             static_cast<std::size_t>(c)];
          }
        }
        out.rgb[(std::size_t{y} * out.width + x) * 3 + static_cast<std::size_t>(c)] =
            static_cast<std::uint8_t>((sum + factor * factor / 2) / (factor * factor));
      }
    }
  }
  return out;
}

Rgb8Image resize_bilinear(const Rgb8Image& image, std::uint32_t width, std::uint32_t height) {
  Rgb8Image out;
  out.width = width;
  out.height = height;
  out.rgb.resize(std::size_t{width} * height * 3);
  if (image.width == 0 || image.height == 0) return out;
  // The source coordinate of a target pixel's centre, and its two neighbours and weight.
  struct Tap {
    std::uint32_t lo, hi;
    float weight;  // of hi
  };
  const auto taps = [](std::uint32_t to, std::uint32_t from) {
    std::vector<Tap> t(to);
    for (std::uint32_t i = 0; i < to; ++i) {
      const double x = (i + 0.5) * static_cast<double>(from) / to - 0.5;
      const double lo = std::floor(x);
      const auto clamp = [&](double v) {
        return static_cast<std::uint32_t>(std::clamp(v, 0.0, static_cast<double>(from - 1)));
      };
      t[i] = {clamp(lo), clamp(lo + 1.0), static_cast<float>(x - lo)};
    }
    return t;
  };
  const std::vector<Tap> xs = taps(width, image.width), ys = taps(height, image.height);
  const auto at = [&](std::uint32_t x, std::uint32_t y, int c) {
    return static_cast<float>(
        image.rgb[(std::size_t{y} * image.width + x) * 3 + static_cast<std::size_t>(c)]);
  };
  for (std::uint32_t y = 0; y < height; ++y) {
    const Tap ty = ys[y];
    for (std::uint32_t x = 0; x < width; ++x) {
      const Tap tx = xs[x];
      for (int c = 0; c < 3; ++c) {
        const float top = at(tx.lo, ty.lo, c) + tx.weight * (at(tx.hi, ty.lo, c) - at(tx.lo, ty.lo, c));
        const float bottom =
            at(tx.lo, ty.hi, c) + tx.weight * (at(tx.hi, ty.hi, c) - at(tx.lo, ty.hi, c));
        out.rgb[(std::size_t{y} * width + x) * 3 + static_cast<std::size_t>(c)] =
            static_cast<std::uint8_t>(std::lround(top + ty.weight * (bottom - top)));
      }
    }
  }
  return out;
}

}  // namespace shardcast::scene
