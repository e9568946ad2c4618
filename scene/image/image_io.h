#pragma once
// Frame files of shared/conventions.md, through OpenImageIO (kept inside image/image_io.cpp):
//  - a color frame: 8-bit sRGB PNG, row 0 at the top;
//  - a frame with its data channels: one OpenEXR file with float32 R, G, B (linear), float32 Z
//    and uint32 primid, exactly those channel names, row 0 at the top.
// Errors are absl::Status values whose message names the file.

#include <cstdint>
#include <filesystem>
#include <span>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "scene/frame.h"

namespace shardcast::scene {

// The sRGB transfer function (IEC 61966-2-1) of a linear value, to 8 bits: clamped to [0, 1]
// (NaN as 0), encoded in double, then round(255 * s) with halves rounded up.
std::uint8_t encode_srgb8(float linear);

// An 8-bit RGB image, row 0 at the top, 3 bytes per pixel.
struct Rgb8Image {
  std::uint32_t width = 0;
  std::uint32_t height = 0;
  std::vector<std::uint8_t> rgb;
};
Rgb8Image to_srgb8(const Frame& frame);
// The same pixels as RGBA8 (alpha 255), 4 bytes per pixel.
std::vector<std::uint8_t> to_rgba8(const Rgb8Image& image);

absl::Status write_png(const std::filesystem::path& path, const Frame& frame);
// Any 3-channel 8-bit image OpenImageIO reads (a PNG of write_png, for tests and checkers).
absl::StatusOr<Rgb8Image> read_png(const std::filesystem::path& path);

absl::Status write_exr(const std::filesystem::path& path, const Frame& frame);
// An OpenEXR file with channels R, G, B, Z stored as float32 and primid as uint32 (other
// channels are ignored); a missing channel or another storage type is INVALID_ARGUMENT.
absl::StatusOr<Frame> read_exr(const std::filesystem::path& path);

// STEM.png and STEM.exr in `dir`: the two files every renderer writes for a view.
absl::Status write_frame_files(const std::filesystem::path& dir, std::string_view stem,
                               const Frame& frame);

// The same files in memory, for the service's frames: the bytes write_png (of an 8-bit image),
// a JPEG at `quality` (1..100) and write_exr would write, and back. `format` names the 8-bit
// format: "png" or "jpg".
absl::StatusOr<std::vector<std::uint8_t>> encode_png(const Rgb8Image& image);
absl::StatusOr<std::vector<std::uint8_t>> encode_jpeg(const Rgb8Image& image, int quality);
absl::StatusOr<std::vector<std::uint8_t>> encode_exr(const Frame& frame);
absl::StatusOr<Rgb8Image> decode_rgb8(std::span<const std::uint8_t> bytes, std::string_view format);
absl::StatusOr<Frame> decode_exr(std::span<const std::uint8_t> bytes);

// The data channels as pictures: Z from white (nearest hit) to dark grey (farthest), and a
// colour per triangle id; misses black in both.
Rgb8Image depth_image(const Frame& frame);
Rgb8Image primid_image(const Frame& frame);

}  // namespace shardcast::scene
