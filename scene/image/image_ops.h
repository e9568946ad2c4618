#pragma once
// Comparing and resampling 8-bit images: what the benchmarks need to say how far a frame is
// from another (PSNR), and to show a frame of another size the way shardcast-view does.

#include <cstdint>

#include "absl/status/statusor.h"
#include "scene/image/image_io.h"

namespace shardcast::scene {

// PSNR in dB of two images of the same size (INTERNAL otherwise: a bug of the caller); 99 dB
// for identical images, so tables and plots stay finite.
absl::StatusOr<double> psnr(const Rgb8Image& a, const Rgb8Image& b);

// Box-filters an image down by an integer factor (the remainder rows and columns dropped).
Rgb8Image downsample(const Rgb8Image& image, std::uint32_t factor);

// Bilinear resampling to width x height with pixel centres aligned and edges clamped: what
// OpenGL's GL_LINEAR does when shardcast-view stretches a reduced frame over its window.
Rgb8Image resize_bilinear(const Rgb8Image& image, std::uint32_t width, std::uint32_t height);

}  // namespace shardcast::scene
