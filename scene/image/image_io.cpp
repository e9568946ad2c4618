#include "scene/image/image_io.h"

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>
#include <fmt/format.h>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <limits>
#include <glm/vec3.hpp>
#include <memory>
#include <string>

namespace shardcast::scene {
namespace {

// One pixel of the EXR file in OpenImageIO's native per-channel layout (channelformats).
struct ExrPixel {
  float r, g, b, z;
  std::uint32_t primid;
};
static_assert(sizeof(ExrPixel) == 20, "EXR pixels are packed: 4 floats and a uint32");

constexpr std::array<const char*, 5> kExrChannels{"R", "G", "B", "Z", "primid"};

absl::Status write_failure(const std::filesystem::path& path, const std::string& why) {
  return absl::InternalError(fmt::format("{}: cannot write image: {}", path.string(), why));
}

// Opens `path` for writing with `spec` and writes `pixels` in `format`; one error path for every
// image kind. With `proxy`, the bytes go there and `path` only names the format (its extension).
absl::Status write_image(const std::filesystem::path& path, const OIIO::ImageSpec& spec,
                         OIIO::TypeDesc format, const void* pixels,
                         OIIO::Filesystem::IOProxy* proxy = nullptr) {
  std::unique_ptr<OIIO::ImageOutput> out = OIIO::ImageOutput::create(path.string());
  if (!out) return write_failure(path, OIIO::geterror());
  if (proxy != nullptr && !out->set_ioproxy(proxy)) return write_failure(path, out->geterror());
  if (!out->open(path.string(), spec) || !out->write_image(format, pixels) || !out->close()) {
    return write_failure(path, out->geterror());
  }
  return absl::OkStatus();
}

// Writes into memory: the file `name` (its extension names the format) would have held.
absl::StatusOr<std::vector<std::uint8_t>> encode_image(std::string_view name,
                                                       const OIIO::ImageSpec& spec,
                                                       OIIO::TypeDesc format, const void* pixels) {
  std::vector<unsigned char> bytes;
  OIIO::Filesystem::IOVecOutput proxy(bytes);
  if (absl::Status written = write_image(std::filesystem::path(name), spec, format, pixels, &proxy);
      !written.ok()) {
    return written;
  }
  return std::vector<std::uint8_t>(bytes.begin(), bytes.end());
}

absl::StatusOr<std::unique_ptr<OIIO::ImageInput>> open_image(
    const std::filesystem::path& path, OIIO::Filesystem::IOProxy* proxy = nullptr) {
  std::error_code error;
  if (proxy == nullptr && !std::filesystem::exists(path, error)) {
    return absl::NotFoundError(fmt::format("{}: no such image file", path.string()));
  }
  std::unique_ptr<OIIO::ImageInput> in = OIIO::ImageInput::open(path.string(), nullptr, proxy);
  if (!in) {
    return absl::InvalidArgumentError(
        fmt::format("{}: cannot read image: {}", path.string(), OIIO::geterror()));
  }
  const OIIO::ImageSpec& spec = in->spec();
  if (spec.x != 0 || spec.y != 0 || spec.depth != 1 || spec.deep || spec.width <= 0 ||
      spec.height <= 0) {
    return absl::InvalidArgumentError(fmt::format(
        "{}: data window {}x{} at ({}, {}), depth {}{}: not a flat 2D frame", path.string(),
        spec.width, spec.height, spec.x, spec.y, spec.depth, spec.deep ? ", deep" : ""));
  }
  return in;
}

absl::Status read_failure(const std::filesystem::path& path, const std::string& why) {
  return absl::InvalidArgumentError(fmt::format("{}: cannot read image: {}", path.string(), why));
}

}  // namespace

std::uint8_t encode_srgb8(float linear) {
  const double c = std::isnan(linear) ? 0.0 : std::clamp(static_cast<double>(linear), 0.0, 1.0);
  const double s = c <= 0.0031308 ? 12.92 * c : 1.055 * std::pow(c, 1.0 / 2.4) - 0.055;
  return static_cast<std::uint8_t>(std::clamp(std::floor(255.0 * s + 0.5), 0.0, 255.0));
}

namespace {

// encode_srgb8 by table, bit for bit: its pow in double cost ~7 ms for a 640x480 frame, the
// largest part of an interactive frame's encode. encode_srgb8 is monotonic in its argument, so
// it is fixed by the 255 smallest floats at which it reaches 1..255; a float in [0, 1) is
// looked up by its top bits (positive floats order as their bits) for the value at its bucket's
// start, then stepped past the at most few thresholds inside the bucket.
class Srgb8Table {
 public:
  Srgb8Table() {
    for (int b = 1; b <= 255; ++b) {
      std::uint32_t lo = 0, hi = kOneBits;  // encode(lo) < b <= encode(hi)
      while (hi - lo > 1) {
        const std::uint32_t mid = lo + (hi - lo) / 2;
        (encode_srgb8(std::bit_cast<float>(mid)) >= b ? hi : lo) = mid;
      }
      threshold_[b] = std::bit_cast<float>(hi);
    }
    threshold_[0] = 0.0f;
    for (std::uint32_t key = 0; key < kBuckets; ++key) {
      start_[key] = encode_srgb8(std::bit_cast<float>(key << kShift));
    }
  }
  std::uint8_t operator()(float linear) const {
    if (!(linear > 0.0f)) return 0;  // NaN, negatives and zeros
    if (linear >= 1.0f) return 255;
    int b = start_[std::bit_cast<std::uint32_t>(linear) >> kShift];
    while (b < 255 && linear >= threshold_[b + 1]) ++b;
    return static_cast<std::uint8_t>(b);
  }

 private:
  static constexpr std::uint32_t kOneBits = 0x3F800000u;  // 1.0f
  static constexpr int kShift = 15;
  static constexpr std::uint32_t kBuckets = kOneBits >> kShift;
  std::array<float, 256> threshold_{};
  std::array<std::uint8_t, kBuckets> start_{};
};

}  // namespace

Rgb8Image to_srgb8(const Frame& frame) {
  static const Srgb8Table encode;
  Rgb8Image image{frame.width, frame.height, std::vector<std::uint8_t>(3 * frame.pixel_count())};
  for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
    for (int k = 0; k < 3; ++k) image.rgb[3 * i + k] = encode(frame.rgb[i][k]);
  }
  return image;
}

namespace {

absl::StatusOr<Rgb8Image> read_rgb8(const std::filesystem::path& path,
                                    OIIO::Filesystem::IOProxy* proxy) {
  absl::StatusOr<std::unique_ptr<OIIO::ImageInput>> in = open_image(path, proxy);
  if (!in.ok()) return in.status();
  const OIIO::ImageSpec& spec = (*in)->spec();
  if (spec.nchannels != 3 || spec.format != OIIO::TypeDesc::UINT8) {
    return read_failure(path, fmt::format("{} channels of {}, not 3 of uint8", spec.nchannels,
                                          spec.format.c_str()));
  }
  Rgb8Image image{
      static_cast<std::uint32_t>(spec.width), static_cast<std::uint32_t>(spec.height), {}};
  image.rgb.resize(std::size_t{3} * image.width * image.height);
  if (!(*in)->read_image(0, 0, 0, 3, OIIO::TypeDesc::UINT8, image.rgb.data())) {
    return read_failure(path, (*in)->geterror());
  }
  return image;
}

OIIO::ImageSpec rgb8_spec(const Rgb8Image& image) {
  OIIO::ImageSpec spec(static_cast<int>(image.width), static_cast<int>(image.height), 3,
                       OIIO::TypeDesc::UINT8);
  spec.attribute("oiio:ColorSpace", "sRGB");
  return spec;
}

}  // namespace

std::vector<std::uint8_t> to_rgba8(const Rgb8Image& image) {
  const std::size_t pixels = std::size_t{image.width} * image.height;
  std::vector<std::uint8_t> rgba(4 * pixels, 255);
  for (std::size_t i = 0; i < pixels; ++i) {
    for (int k = 0; k < 3; ++k) rgba[4 * i + k] = image.rgb[3 * i + k];
  }
  return rgba;
}

absl::Status write_png(const std::filesystem::path& path, const Frame& frame) {
  const Rgb8Image image = to_srgb8(frame);
  return write_image(path, rgb8_spec(image), OIIO::TypeDesc::UINT8, image.rgb.data());
}

absl::StatusOr<Rgb8Image> read_png(const std::filesystem::path& path) {
  return read_rgb8(path, nullptr);
}

namespace {

// The conventions' EXR layout of a frame: the spec and its pixels.
std::pair<OIIO::ImageSpec, std::vector<ExrPixel>> exr_image(const Frame& frame) {
  OIIO::ImageSpec spec(static_cast<int>(frame.width), static_cast<int>(frame.height),
                       static_cast<int>(kExrChannels.size()), OIIO::TypeDesc::FLOAT);
  spec.channelnames.assign(kExrChannels.begin(), kExrChannels.end());
  spec.channelformats = {OIIO::TypeDesc::FLOAT, OIIO::TypeDesc::FLOAT, OIIO::TypeDesc::FLOAT,
                         OIIO::TypeDesc::FLOAT, OIIO::TypeDesc::UINT};
  spec.z_channel = 3;
  spec.attribute("compression", "zip");

  std::vector<ExrPixel> pixels(frame.pixel_count());
  for (std::size_t i = 0; i < pixels.size(); ++i) {
    pixels[i] =
        ExrPixel{frame.rgb[i].r, frame.rgb[i].g, frame.rgb[i].b, frame.z[i], frame.primid[i]};
  }
  return {std::move(spec), std::move(pixels)};
}

absl::StatusOr<Frame> read_exr(const std::filesystem::path& path,
                               OIIO::Filesystem::IOProxy* proxy) {
  absl::StatusOr<std::unique_ptr<OIIO::ImageInput>> in = open_image(path, proxy);
  if (!in.ok()) return in.status();
  const OIIO::ImageSpec& spec = (*in)->spec();

  std::array<int, kExrChannels.size()> channel{};
  for (std::size_t k = 0; k < kExrChannels.size(); ++k) {
    channel[k] = spec.channelindex(kExrChannels[k]);
    if (channel[k] < 0) {
      return read_failure(path, fmt::format("no channel '{}'", kExrChannels[k]));
    }
    const OIIO::TypeDesc expected =
        k + 1 == kExrChannels.size() ? OIIO::TypeDesc::UINT : OIIO::TypeDesc::FLOAT;
    const OIIO::TypeDesc stored = spec.channelformat(channel[k]);
    if (stored != expected) {
      return read_failure(path, fmt::format("channel '{}' is stored as {}, not {}", kExrChannels[k],
                                            stored.c_str(), expected.c_str()));
    }
  }

  Frame frame(static_cast<std::uint32_t>(spec.width), static_cast<std::uint32_t>(spec.height));
  // One channel at a time, each straight into its array in its stored type (no conversion, so
  // primid 0xFFFFFFFF and Z = +inf come back bit for bit).
  auto read_channel = [&](int c, OIIO::TypeDesc type, void* data, OIIO::stride_t stride) {
    return (*in)->read_image(0, 0, c, c + 1, type, data, stride);
  };
  constexpr auto kRgbStride = static_cast<OIIO::stride_t>(sizeof(glm::vec3));
  const bool ok =
      read_channel(channel[0], OIIO::TypeDesc::FLOAT, &frame.rgb[0].r, kRgbStride) &&
      read_channel(channel[1], OIIO::TypeDesc::FLOAT, &frame.rgb[0].g, kRgbStride) &&
      read_channel(channel[2], OIIO::TypeDesc::FLOAT, &frame.rgb[0].b, kRgbStride) &&
      read_channel(channel[3], OIIO::TypeDesc::FLOAT, frame.z.data(), OIIO::AutoStride) &&
      read_channel(channel[4], OIIO::TypeDesc::UINT, frame.primid.data(), OIIO::AutoStride);
  if (!ok) return read_failure(path, (*in)->geterror());
  return frame;
}

}  // namespace

absl::Status write_exr(const std::filesystem::path& path, const Frame& frame) {
  const auto [spec, pixels] = exr_image(frame);
  // TypeUnknown: the buffer is in the spec's native per-channel formats, stored as they are.
  return write_image(path, spec, OIIO::TypeUnknown, pixels.data());
}

absl::StatusOr<Frame> read_exr(const std::filesystem::path& path) {
  return read_exr(path, nullptr);
}

absl::Status write_frame_files(const std::filesystem::path& dir, std::string_view stem,
                               const Frame& frame) {
  const std::string name(stem);
  if (absl::Status png = write_png(dir / (name + ".png"), frame); !png.ok()) return png;
  return write_exr(dir / (name + ".exr"), frame);
}

absl::StatusOr<std::vector<std::uint8_t>> encode_png(const Rgb8Image& image) {
  return encode_image("frame.png", rgb8_spec(image), OIIO::TypeDesc::UINT8, image.rgb.data());
}

absl::StatusOr<std::vector<std::uint8_t>> encode_jpeg(const Rgb8Image& image, int quality) {
  if (quality < 1 || quality > 100) {
    return absl::InvalidArgumentError(fmt::format("JPEG quality {} is not in 1..100", quality));
  }
  OIIO::ImageSpec spec = rgb8_spec(image);
  spec.attribute("Compression", fmt::format("jpeg:{}", quality));
  return encode_image("frame.jpg", spec, OIIO::TypeDesc::UINT8, image.rgb.data());
}

absl::StatusOr<std::vector<std::uint8_t>> encode_exr(const Frame& frame) {
  const auto [spec, pixels] = exr_image(frame);
  return encode_image("frame.exr", spec, OIIO::TypeUnknown, pixels.data());
}

absl::StatusOr<Rgb8Image> decode_rgb8(std::span<const std::uint8_t> bytes,
                                      std::string_view format) {
  OIIO::Filesystem::IOMemReader proxy(bytes.data(), bytes.size());
  return read_rgb8(fmt::format("frame.{}", format), &proxy);
}

absl::StatusOr<Frame> decode_exr(std::span<const std::uint8_t> bytes) {
  OIIO::Filesystem::IOMemReader proxy(bytes.data(), bytes.size());
  return read_exr("frame.exr", &proxy);
}

namespace {

// A hue per value, far apart for neighbouring ids (a multiplicative hash), never black.
glm::u8vec3 id_colour(std::uint32_t id) {
  const std::uint32_t h = id * 2654435761u;
  return {static_cast<std::uint8_t>(64 + (h >> 24) % 192),
          static_cast<std::uint8_t>(64 + (h >> 16) % 192),
          static_cast<std::uint8_t>(64 + (h >> 8) % 192)};
}

}  // namespace

Rgb8Image depth_image(const Frame& frame) {
  Rgb8Image image{frame.width, frame.height, std::vector<std::uint8_t>(3 * frame.pixel_count())};
  float near = std::numeric_limits<float>::infinity();
  float far = 0.0f;
  for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
    if (frame.primid[i] == kNoTriangle) continue;
    near = std::min(near, frame.z[i]);
    far = std::max(far, frame.z[i]);
  }
  const float span = far > near ? far - near : 1.0f;
  for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
    if (frame.primid[i] == kNoTriangle) continue;
    // Near white, far dark grey: a hit is never black, so misses stay distinguishable.
    const float v = 1.0f - 0.8f * (frame.z[i] - near) / span;
    const auto level = static_cast<std::uint8_t>(std::lround(255.0f * v));
    for (int k = 0; k < 3; ++k) image.rgb[3 * i + k] = level;
  }
  return image;
}

Rgb8Image primid_image(const Frame& frame) {
  Rgb8Image image{frame.width, frame.height, std::vector<std::uint8_t>(3 * frame.pixel_count())};
  for (std::size_t i = 0; i < frame.pixel_count(); ++i) {
    if (frame.primid[i] == kNoTriangle) continue;
    const glm::u8vec3 c = id_colour(frame.primid[i]);
    for (int k = 0; k < 3; ++k) image.rgb[3 * i + k] = c[k];
  }
  return image;
}

}  // namespace shardcast::scene
