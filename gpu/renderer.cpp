#include "gpu/renderer.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstddef>
#include <glm/geometric.hpp>
#include <limits>

#include "gpu/kernels/layout.h"
#include "gpu/log.h"
#include "gpu/multi_pass.h"
#include "gpu/single_pass.h"
#include "scene/timing.h"

namespace shardcast::gpu {

static_assert(static_cast<int>(scene::Traversal::kDda) == SC_TRAVERSAL_DDA);
static_assert(static_cast<int>(scene::Traversal::kProximityClouds) ==
              SC_TRAVERSAL_PROXIMITY_CLOUDS);
static_assert(static_cast<int>(scene::Traversal::kAnisotropicChessboard) ==
              SC_TRAVERSAL_ANISOTROPIC_CHESSBOARD);
static_assert(static_cast<int>(scene::Traversal::kExtendedAnisotropicChessboard) ==
              SC_TRAVERSAL_EXTENDED_ANISOTROPIC_CHESSBOARD);
static_assert(static_cast<int>(scene::Traversal::kBvh) == SC_TRAVERSAL_BVH);

namespace {

glm::dvec4 point4(const glm::dvec3& v) { return glm::dvec4(v, 0.0); }

// A rectangle of image pixels: columns [x0, x1), rows [y0, y1).
struct PixelRect {
  std::uint32_t x0 = 0;
  std::uint32_t x1 = 0;
  std::uint32_t y0 = 0;
  std::uint32_t y1 = 0;

  bool empty() const { return x0 >= x1 || y0 >= y1; }
  GLsizei width() const { return static_cast<GLsizei>(x1 - x0); }
  GLsizei height() const { return static_cast<GLsizei>(y1 - y0); }
};

// The pixels of `rect` of a target into the same pixels of `out`, a whole image's array of
// `image_width` pixels a row, in bands of rows each under GLsizei's 2 GiB (a 16384^2 RGB float
// frame is 3 GiB). The other pixels of `out` are left as they are.
void read_rect(GLuint texture, GLenum format, GLenum type, std::uint32_t image_width,
               const PixelRect& rect, std::size_t bytes_per_pixel, void* out) {
  const std::size_t row_bytes = std::size_t{image_width} * bytes_per_pixel;
  const std::size_t rows_per_band = std::max<std::size_t>(1, (std::size_t{1} << 30) / row_bytes);
  auto* bytes = static_cast<std::byte*>(out) + rect.x0 * bytes_per_pixel;
  // Rows narrower than the image land at the image's stride.
  glPixelStorei(GL_PACK_ROW_LENGTH, static_cast<GLint>(image_width));
  for (std::size_t y = rect.y0; y < rect.y1; y += rows_per_band) {
    const std::size_t rows = std::min<std::size_t>(rows_per_band, rect.y1 - y);
    const std::size_t span =
        (rows - 1) * row_bytes + rect.x1 * bytes_per_pixel - rect.x0 * bytes_per_pixel;
    glGetTextureSubImage(texture, 0, static_cast<GLint>(rect.x0), static_cast<GLint>(y), 0,
                         rect.width(), static_cast<GLsizei>(rows), 1, format, type,
                         static_cast<GLsizei>(span), bytes + y * row_bytes);
  }
  glPixelStorei(GL_PACK_ROW_LENGTH, 0);
}

// Sets the pixels of rows [first_row, end_row) of a whole image's array that lie outside
// `rect` to `value`: what the GL clear gives the pixels of a band that no ray was cast in.
template <typename T>
void fill_outside(std::vector<T>& image, std::uint32_t width, std::uint32_t first_row,
                  std::uint32_t end_row, const PixelRect& rect, const T& value) {
  for (std::uint32_t y = first_row; y < end_row; ++y) {
    const auto row = image.begin() + static_cast<std::ptrdiff_t>(std::size_t{y} * width);
    if (rect.empty() || y < rect.y0 || y >= rect.y1) {
      std::fill(row, row + width, value);
    } else {
      std::fill(row, row + rect.x0, value);
      std::fill(row + rect.x1, row + width, value);
    }
  }
}

// Whether `v`, from the eye, lies in front of it by more than a rounding error.
bool in_front_of_eye(const scene::CameraBasis& basis, const glm::dvec3& v) {
  return glm::dot(v, basis.f) > 1e-6 * glm::length(v);
}

// The pixels whose rays can meet `box`: the bounding rectangle of its corners' projections,
// widened by two pixels (rounding is ~1e-9 of a pixel even for a telephoto view); every ray
// outside it misses the box, so the scene, and costs llvmpipe a masked run of the whole kernel
// (the 940k bunny's orbit at 1024^2: about half the pixels). The whole frame where a corner is
// not in front of the eye (an eye in or beside the box: the projection is unbounded).
PixelRect box_footprint(const scene::Camera& camera, const scene::Bounds3d& box) {
  const scene::CameraBasis b = scene::basis(camera);
  const PixelRect whole{0, camera.width, 0, camera.height};
  double x_lo = std::numeric_limits<double>::infinity();
  double y_lo = x_lo;
  double x_hi = -x_lo;
  double y_hi = -x_lo;
  for (int corner = 0; corner < 8; ++corner) {
    const glm::dvec3 v = box.corner(corner) - camera.eye;
    if (!in_front_of_eye(b, v)) return whole;
    const double depth = glm::dot(v, b.f);
    // The conventions' pixel of a direction, inverted: px = (2 (x + 0.5) / width - 1) s aspect,
    // py = (1 - 2 (y + 0.5) / height) s, with (px, py) = (v.r, v.u) / v.f.
    const double x = (glm::dot(v, b.r) / depth / (b.s * b.aspect) + 1.0) * 0.5 * camera.width - 0.5;
    const double y = (1.0 - glm::dot(v, b.u) / depth / b.s) * 0.5 * camera.height - 0.5;
    x_lo = std::min(x_lo, x);
    x_hi = std::max(x_hi, x);
    y_lo = std::min(y_lo, y);
    y_hi = std::max(y_hi, y);
  }
  const auto pixel = [](double value, std::uint32_t size) {
    return static_cast<std::uint32_t>(std::clamp(value, 0.0, static_cast<double>(size)));
  };
  return PixelRect{
      pixel(std::floor(x_lo) - 2.0, camera.width), pixel(std::ceil(x_hi) + 3.0, camera.width),
      pixel(std::floor(y_lo) - 2.0, camera.height), pixel(std::ceil(y_hi) + 3.0, camera.height)};
}

// Whether the coverage pass may decide which of `camera`'s rays to cast: every proxy box lies
// in front of the eye (so none is clipped), and the boxes' margin spans at least half a pixel
// at their farthest corner, so the rasterizer's coverage (to 1/256 of a pixel) cannot drop the
// pixel of a ray that reaches a triangle.
bool coverage_applies(const GpuScene& scene, const scene::Camera& camera) {
  const scene::Bounds3d& box = scene.coverage_bounds();
  if (box.empty()) return false;
  const scene::CameraBasis b = scene::basis(camera);
  double farthest = 0.0;
  for (int corner = 0; corner < 8; ++corner) {
    const glm::dvec3 v = box.corner(corner) - camera.eye;
    if (!in_front_of_eye(b, v)) return false;
    farthest = std::max(farthest, glm::length(v));
  }
  // A pixel spans 2 s / height of the image plane at unit depth, in x as in y.
  return scene.coverage_margin() / farthest >= b.s / camera.height;
}

// The rays a cast traces and the bounding rectangle of their pixels, within rows
// [first_row, end_row): the clears, passes, uploads and readback cover only the rectangle, since
// llvmpipe pays for every pixel of each (a later round's few thousand passed rays, or a cell's
// footprint, are a small part of a full-width band). The band's pixels outside it get the
// clear's miss values on the CPU, as if cleared and read back.
struct RaysToCast {
  PixelRect rect;
  // The coverage pass's count replaces this where it runs: the rectangle (whole rays) or the
  // sources that name a ray (ray passing, sort-last).
  std::uint64_t count = 0;
};

// Whole rays: the scene box's footprint. Ray passing and sort-last: the sources, checked, each
// ray's first state set in `first_states` (the rays not cast start out, so early-z culls them
// in every pass).
absl::StatusOr<RaysToCast> rays_to_cast(const GpuScene& scene, const scene::Camera& camera,
                                        const CastRequest& request, std::uint32_t first_row,
                                        std::uint32_t end_row, std::vector<float>& first_states) {
  RaysToCast rays;
  if (request.mode == CastMode::kWholeRay) {
    const PixelRect footprint = box_footprint(camera, scene.scene_box());
    rays.rect = PixelRect{footprint.x0, footprint.x1, std::max(first_row, footprint.y0),
                          std::min(std::max(first_row, end_row), footprint.y1)};
    rays.count = rays.rect.empty() ? 0
                                   : static_cast<std::uint64_t>(rays.rect.width()) *
                                         static_cast<std::uint64_t>(rays.rect.height());
    return rays;
  }
  const std::size_t pixels = std::size_t{camera.width} * camera.height;
  if (request.sources.size() != pixels) {
    return absl::InvalidArgumentError(fmt::format(
        "{} ray sources for a {}x{} frame", request.sources.size(), camera.width, camera.height));
  }
  first_states.resize(pixels);
  rays.rect = PixelRect{camera.width, 0, end_row, first_row};
  for (std::uint32_t y = first_row; y < end_row; ++y) {
    const std::size_t row = std::size_t{y} * camera.width;
    for (std::uint32_t x = 0; x < camera.width; ++x) {
      const std::uint16_t source = request.sources[row + x];
      if (source != kRayNotCast && source != kRayFromEye &&
          (request.mode == CastMode::kSortLast || source > scene.cluster_cell_count())) {
        return absl::InvalidArgumentError(
            fmt::format("ray source {} names no cell of the {} the scene was uploaded with", source,
                        scene.cluster_cell_count()));
      }
      if (source == kRayNotCast) {
        first_states[row + x] = static_cast<float>(SC_DEPTH_OUT);
        continue;
      }
      first_states[row + x] = static_cast<float>(SC_DEPTH_CREATING);
      ++rays.count;
      rays.rect.x0 = std::min(rays.rect.x0, x);
      rays.rect.x1 = std::max(rays.rect.x1, x + 1);
      rays.rect.y0 = std::min(rays.rect.y0, y);
      rays.rect.y1 = std::max(rays.rect.y1, y + 1);
    }
  }
  return rays;
}

// A frame the device's targets hold, and whose targets fit the budget beside the scene.
absl::Status check_frame_fits(const DeviceInfo& device, const GpuScene& scene,
                              const scene::Camera& camera, const FrameSettings& settings) {
  const auto max_side = static_cast<std::uint32_t>(device.max_texture_size);
  if (camera.width > max_side || camera.height > max_side) {
    return absl::ResourceExhaustedError(
        fmt::format("a {}x{} frame exceeds the device's render targets ({} per side)", camera.width,
                    camera.height, max_side));
  }
  const std::uint64_t targets = frame_bytes(camera.width, camera.height, settings.schedule);
  if (scene.memory_budget() != 0 && scene.footprint_bytes() + targets > scene.memory_budget()) {
    return absl::ResourceExhaustedError(fmt::format(
        "a {}x{} frame needs {} of render targets beside the scene's {}, over the budget of {}",
        camera.width, camera.height, format_bytes(targets), format_bytes(scene.footprint_bytes()),
        format_bytes(scene.memory_budget())));
  }
  return absl::OkStatus();
}

// The scissor test on, to `rect`, for one cast: off again however the cast returns, so no
// later GL call of the process (a clear, another renderer's frame) is clipped by it.
class ScissoredTo {
 public:
  explicit ScissoredTo(const PixelRect& rect) {
    glEnable(GL_SCISSOR_TEST);
    glScissor(static_cast<GLint>(rect.x0), static_cast<GLint>(rect.y0), rect.width(),
              rect.height());
  }
  ~ScissoredTo() { glDisable(GL_SCISSOR_TEST); }
  ScissoredTo(const ScissoredTo&) = delete;
  ScissoredTo& operator=(const ScissoredTo&) = delete;
};

// The colour targets (primid, Z, RGB, t) to the values of a miss, within the scissor.
void clear_to_misses(GLuint framebuffer) {
  const float infinity = std::numeric_limits<float>::infinity();
  const GLuint miss_primid[4] = {scene::kNoTriangle, 0, 0, 0};
  const GLfloat miss_z[4] = {infinity, 0.0f, 0.0f, 0.0f};
  const GLfloat miss_color[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  glClearNamedFramebufferuiv(framebuffer, GL_COLOR, 0, miss_primid);
  glClearNamedFramebufferfv(framebuffer, GL_COLOR, 1, miss_z);
  glClearNamedFramebufferfv(framebuffer, GL_COLOR, 2, miss_color);
  glClearNamedFramebufferfv(framebuffer, GL_COLOR, 3, miss_z);
}

// Ray passing and sort-last: the rectangle's first states into the depth target, its ray
// sources into their texture.
void upload_sources(GLuint depth_target, GLuint ray_sources, const scene::Camera& camera,
                    const PixelRect& rect, const std::vector<float>& first_states,
                    std::span<const std::uint16_t> sources) {
  const std::size_t begin = std::size_t{rect.y0} * camera.width + rect.x0;
  glPixelStorei(GL_UNPACK_ALIGNMENT, 2);
  glPixelStorei(GL_UNPACK_ROW_LENGTH, static_cast<GLint>(camera.width));
  glTextureSubImage2D(depth_target, 0, static_cast<GLint>(rect.x0), static_cast<GLint>(rect.y0),
                      rect.width(), rect.height(), GL_DEPTH_COMPONENT, GL_FLOAT,
                      first_states.data() + begin);
  glTextureSubImage2D(ray_sources, 0, static_cast<GLint>(rect.x0), static_cast<GLint>(rect.y0),
                      rect.width(), rect.height(), GL_RED_INTEGER, GL_UNSIGNED_SHORT,
                      sources.data() + begin);
  glPixelStorei(GL_UNPACK_ROW_LENGTH, 0);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 4);
}

// The coverage pass: the proxy boxes into the depth buffer, so that a pixel's ray starts out
// until a box covers it; its count of covered pixels is the frame's rays cast. llvmpipe runs a
// kernel for every 4x2 block of pixels that passes early-z, all of it whatever its rays do: the
// pixels no proxy covers (the scene box's footprint around the mesh) cost nothing from here on.
absl::Status cover(GLuint program, GLuint query, std::uint32_t boxes, FrameStats& stats) {
  const Clock::time_point coverage_start = Clock::now();
  glUseProgram(program);
  // GL_GREATER: a pixel's first box turns it from out to creating, and later boxes fail, so
  // the query counts pixels, not fragments.
  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_GREATER);
  glDepthMask(GL_TRUE);
  glColorMask(GL_FALSE, GL_FALSE, GL_FALSE, GL_FALSE);
  glEnable(GL_CULL_FACE);
  glBeginQuery(GL_SAMPLES_PASSED, query);
  glDrawArrays(GL_TRIANGLES, 0, static_cast<GLsizei>(36 * boxes));
  glEndQuery(GL_SAMPLES_PASSED);
  glDisable(GL_CULL_FACE);
  glColorMask(GL_TRUE, GL_TRUE, GL_TRUE, GL_TRUE);
  glDisable(GL_DEPTH_TEST);
  GLuint64 covered = 0;
  glGetQueryObjectui64v(query, GL_QUERY_RESULT, &covered);
  stats.rays_cast = covered;
  if (absl::Status gl = check_gl("the coverage pass"); !gl.ok()) return gl;
  stats.stages.push_back({"coverage", -1.0, milliseconds_since(coverage_start)});
  return absl::OkStatus();
}

layout::FrameBlock frame_block(const GpuScene& scene, const scene::Camera& camera, CastMode mode,
                               scene::Traversal traversal) {
  const scene::CameraBasis basis = scene::basis(camera);
  const glm::dvec3& origin = scene.origin();
  layout::FrameBlock block{};
  block.eye = point4(camera.eye - origin);
  block.forward = point4(basis.f);
  block.right = point4(basis.r);
  block.up = point4(basis.u);
  block.scene_lo = point4(scene.scene_box().lo - origin);
  block.scene_hi = point4(scene.scene_box().hi - origin);
  block.cell_lo = point4(scene.cell().lo - origin);
  block.cell_hi = point4(scene.cell().hi - origin);
  block.screen = glm::dvec4(basis.s, basis.aspect, camera.width, camera.height);
  block.grid_lo = glm::vec4(scene.grid_lo(), static_cast<float>(hit_tolerance(scene.scene_box())));
  block.grid_hi = glm::vec4(scene.grid_hi(), 0.0f);
  const glm::ivec3 n = scene.grid_resolution();
  for (int k = 0; k < 3; ++k) {
    const float extent = scene.grid_hi()[k] - scene.grid_lo()[k];
    block.cells_per_unit[k] = extent > 0.0f ? static_cast<float>(n[k]) / extent : 0.0f;
  }
  block.grid_resolution = glm::ivec4(n, scene.max_walk_steps(traversal));
  block.plane_offset = glm::ivec4(0, n.x + 1, n.x + n.y + 2, 0);
  const int cast_mode = mode == CastMode::kRayPassing ? SC_CAST_RAY_PASSING
                        : mode == CastMode::kSortLast ? SC_CAST_SORT_LAST
                                                      : SC_CAST_WHOLE_RAY;
  block.cast_window = glm::ivec4(cast_mode, static_cast<int>(scene.cluster_cell()),
                                 static_cast<int>(scene.cluster_cell_count()), 0);
  return block;
}

}  // namespace

Renderer::Renderer(std::unique_ptr<EglContext> context) : context_(std::move(context)) {}

// Members go in reverse order of declaration: every GL object (the schedules' too) before the
// context they belong to.
Renderer::~Renderer() = default;

absl::StatusOr<std::unique_ptr<Renderer>> Renderer::create(const ContextOptions& options) {
  absl::StatusOr<std::unique_ptr<EglContext>> context = EglContext::create(options);
  if (!context.ok()) return context.status();
  std::unique_ptr<Renderer> renderer(new Renderer(*std::move(context)));
  const bool timer_queries = renderer->device().timer_query_bits > 0;
  renderer->schedules_[static_cast<std::size_t>(Schedule::kSinglePass)] =
      std::make_unique<SinglePassSchedule>(timer_queries, KernelEntry::kSinglePass);
  renderer->compute_ = std::make_unique<SinglePassSchedule>(timer_queries, KernelEntry::kCompute);
  renderer->schedules_[static_cast<std::size_t>(Schedule::kMultiPass)] =
      std::make_unique<MultiPassSchedule>(timer_queries);
  renderer->vertex_array_ = make_vertex_array();
  renderer->frame_block_ = make_buffer();
  glNamedBufferStorage(renderer->frame_block_.id(), sizeof(layout::FrameBlock), nullptr,
                       GL_DYNAMIC_STORAGE_BIT);
  renderer->framebuffer_ = make_framebuffer();
  renderer->coverage_query_ = make_query(GL_SAMPLES_PASSED);
  absl::StatusOr<GlProgram> coverage = build_coverage_program();
  if (!coverage.ok()) return coverage.status();
  renderer->coverage_program_ = *std::move(coverage);
  if (absl::Status gl = check_gl("creating the renderer's GL objects"); !gl.ok()) return gl;
  return renderer;
}

absl::StatusOr<std::unique_ptr<GpuScene>> Renderer::upload(const scene::Mesh& mesh,
                                                           const SceneUploadOptions& options) {
  return GpuScene::upload(mesh, options, device());
}

absl::Status Renderer::warm(GpuScene& scene, const FrameSettings& settings) {
  const auto start = Clock::now();
  absl::StatusOr<RenderResult> result =
      render(scene, scene::orbit_camera(scene.scene_box(), 0, 1, 1), settings);
  if (!result.ok()) return result.status();
  logger().debug("warmed {} {} in {:.1f} ms", to_string(settings.schedule),
                 to_string(scene.variant(settings.traversal)), milliseconds_since(start));
  return absl::OkStatus();
}

absl::Status Renderer::resize_targets(std::uint32_t width, std::uint32_t height) {
  if (width == target_width_ && height == target_height_) return absl::OkStatus();
  const auto w = static_cast<GLsizei>(width);
  const auto h = static_cast<GLsizei>(height);
  // Immutable storage: new sizes take new textures (the formats stay, so no kernel re-JITs).
  // frame_bytes (gpu/upload_plan.cpp) counts these formats against the budget.
  const auto target = [&](GLenum format) {
    GlTexture texture = make_texture(GL_TEXTURE_2D);
    glTextureStorage2D(texture.id(), 1, format, w, h);
    // texelFetch only, but an integer texture with a filtering min filter is incomplete.
    glTextureParameteri(texture.id(), GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTextureParameteri(texture.id(), GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    return texture;
  };
  primid_target_ = target(GL_R32UI);
  z_target_ = target(GL_R32F);
  color_target_ = target(GL_RGBA32F);
  t_target_ = target(GL_R32F);
  depth_target_ = target(GL_DEPTH_COMPONENT32F);
  ray_sources_ = target(GL_R16UI);
  glNamedFramebufferTexture(framebuffer_.id(), GL_COLOR_ATTACHMENT0, primid_target_.id(), 0);
  glNamedFramebufferTexture(framebuffer_.id(), GL_COLOR_ATTACHMENT1, z_target_.id(), 0);
  glNamedFramebufferTexture(framebuffer_.id(), GL_COLOR_ATTACHMENT2, color_target_.id(), 0);
  glNamedFramebufferTexture(framebuffer_.id(), GL_COLOR_ATTACHMENT3, t_target_.id(), 0);
  glNamedFramebufferTexture(framebuffer_.id(), GL_DEPTH_ATTACHMENT, depth_target_.id(), 0);
  const GLenum draw_buffers[] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1, GL_COLOR_ATTACHMENT2,
                                 GL_COLOR_ATTACHMENT3};
  glNamedFramebufferDrawBuffers(framebuffer_.id(), 4, draw_buffers);
  const GLenum status = glCheckNamedFramebufferStatus(framebuffer_.id(), GL_DRAW_FRAMEBUFFER);
  if (absl::Status gl = check_gl(fmt::format("allocating {}x{} render targets", width, height));
      !gl.ok()) {
    return gl;
  }
  if (status != GL_FRAMEBUFFER_COMPLETE) {
    return absl::InternalError(fmt::format("the {}x{} framebuffer is incomplete (status 0x{:04X})",
                                           width, height, status));
  }
  target_width_ = width;
  target_height_ = height;
  return absl::OkStatus();
}

absl::StatusOr<RenderResult> Renderer::render(GpuScene& scene, const scene::Camera& camera,
                                              const FrameSettings& settings) {
  RenderResult result;
  absl::StatusOr<FrameStats> stats = render(scene, camera, settings, result.frame);
  if (!stats.ok()) return stats.status();
  result.stats = *std::move(stats);
  return result;
}

absl::StatusOr<FrameStats> Renderer::render(GpuScene& scene, const scene::Camera& camera,
                                            const FrameSettings& settings, scene::Frame& frame) {
  if (absl::Status valid = scene::validate(camera); !valid.ok()) return valid;
  return cast(scene, camera, settings, CastRequest{}, frame);
}

absl::StatusOr<FrameStats> Renderer::cast(GpuScene& scene, const scene::Camera& camera,
                                          const FrameSettings& settings, const CastRequest& request,
                                          scene::Frame& frame, std::vector<float>* hit_t) {
  const Clock::time_point frame_start = Clock::now();
  if (request.count_walks && settings.schedule != Schedule::kSinglePass) {
    return absl::InvalidArgumentError(
        "counting the walks needs the single-pass schedule: the passes' kernels do not count");
  }
  // A band of rows: the clears, the passes and the readback are scissored to it.
  const std::uint32_t first_row = std::min(request.first_row, camera.height);
  const std::uint32_t end_row =
      request.end_row == 0 ? camera.height : std::min(request.end_row, camera.height);
  absl::StatusOr<RaysToCast> rays =
      rays_to_cast(scene, camera, request, first_row, end_row, first_states_);
  if (!rays.ok()) return rays.status();
  const PixelRect rect = rays->rect;
  if (absl::Status fits = check_frame_fits(device(), scene, camera, settings); !fits.ok()) {
    return fits;
  }
  if (absl::Status ready = scene.ready_map(settings.traversal, ++casts_); !ready.ok()) {
    return ready;
  }

  FrameStats stats;
  stats.pixels = std::uint64_t{camera.width} * camera.height;
  stats.rays_cast = rays->count;
  const float infinity = std::numeric_limits<float>::infinity();
  // The band's pixels outside `rect` as the clears leave them: misses.
  const auto fill_misses_outside_rect = [&] {
    fill_outside(frame.primid, camera.width, first_row, end_row, rect, scene::kNoTriangle);
    fill_outside(frame.z, camera.width, first_row, end_row, rect, infinity);
    fill_outside(frame.rgb, camera.width, first_row, end_row, rect, glm::vec3(0.0f));
    if (hit_t != nullptr) fill_outside(*hit_t, camera.width, first_row, end_row, rect, infinity);
  };
  if (rect.empty()) {
    // No ray to cast: the band is all misses, and no GL call is needed to say so.
    frame.resize(camera.width, camera.height);
    if (hit_t != nullptr) hit_t->resize(frame.pixel_count());
    fill_misses_outside_rect();
    stats.frame_ms = milliseconds_since(frame_start);
    return stats;
  }
  if (absl::Status resized = resize_targets(camera.width, camera.height); !resized.ok()) {
    return resized;
  }
  const layout::FrameBlock block = frame_block(scene, camera, request.mode, settings.traversal);
  glNamedBufferSubData(frame_block_.id(), 0, sizeof(block), &block);
  const ScissoredTo scissor(rect);
  const bool coverage = request.mode == CastMode::kWholeRay && coverage_applies(scene, camera);
  const FrameTargets frame_targets{camera.width,      camera.height,      primid_target_.id(),
                                   z_target_.id(),    color_target_.id(), t_target_.id(),
                                   depth_target_.id()};
  // The targets cleared and each ray's first state set, then the cast.
  const auto clear_and_cast = [&](Schedule kind) -> absl::Status {
    clear_to_misses(framebuffer_.id());
    if (request.mode == CastMode::kWholeRay) {
      // With the coverage pass, a ray is out until a proxy box covers its pixel.
      const GLfloat first_state = coverage ? SC_DEPTH_OUT : SC_DEPTH_CREATING;
      glClearNamedFramebufferfv(framebuffer_.id(), GL_DEPTH, 0, &first_state);
    } else {
      upload_sources(depth_target_.id(), ray_sources_.id(), camera, rect, first_states_,
                     request.sources);
    }
    glBindTextureUnit(SC_TEXTURE_RAY_SOURCES, ray_sources_.id());
    glBindFramebuffer(GL_DRAW_FRAMEBUFFER, framebuffer_.id());
    glViewport(0, 0, static_cast<GLsizei>(camera.width), static_cast<GLsizei>(camera.height));
    glDisable(GL_DEPTH_TEST);
    glDisable(GL_BLEND);
    glBindVertexArray(vertex_array_.id());
    glBindBufferBase(GL_UNIFORM_BUFFER, SC_UBO_FRAME, frame_block_.id());
    scene.bind(settings.traversal);
    if (absl::Status gl = check_gl("setting up the frame"); !gl.ok()) return gl;
    if (stats.setup_ms == 0.0) stats.setup_ms = milliseconds_since(frame_start);
    if (coverage) {
      absl::Status covered =
          cover(coverage_program_.id(), coverage_query_.id(), scene.coverage_box_count(), stats);
      if (!covered.ok()) return covered;
    }
    // The counting kernel is the fragment one.
    const bool counting = counting_ || request.count_walks;
    FrameSchedule& schedule =
        kind == Schedule::kSinglePass && entry_ == Entry::kCompute && !counting
            ? *compute_
            : *schedules_[static_cast<std::size_t>(kind)];
    KernelVariant variant = scene.variant(settings.traversal);
    variant.counters = counting;
    return schedule.cast(variant, frame_targets, block.grid_resolution.w, stats);
  };
  if (absl::Status cast = clear_and_cast(settings.schedule); !cast.ok()) return cast;
  if (stats.walks_cut_short != 0) {
    // The passes' walks take at most MultiPassSchedule::kStepsPerPass steps each, far below the
    // driver's loop count, and end with the same hits (kernels/cast.glsl).
    logger().warn(
        "{} {}x{}: the driver's loop limit cut {} single-pass walks short; the frame is cast "
        "again in passes",
        to_string(settings.traversal), camera.width, camera.height, stats.walks_cut_short);
    const std::uint64_t cut_short = stats.walks_cut_short;
    if (absl::Status cast = clear_and_cast(Schedule::kMultiPass); !cast.ok()) return cast;
    stats.walks_cut_short = cut_short;
  }

  // Row 0 of each target is the image's top row (kernels/single_pass.frag), so the targets read
  // back straight into the Frame's arrays.
  const Clock::time_point readback_start = Clock::now();
  frame.resize(camera.width, camera.height);
  glPixelStorei(GL_PACK_ALIGNMENT, 4);
  read_rect(primid_target_.id(), GL_RED_INTEGER, GL_UNSIGNED_INT, camera.width, rect,
            sizeof(std::uint32_t), frame.primid.data());
  read_rect(z_target_.id(), GL_RED, GL_FLOAT, camera.width, rect, sizeof(float), frame.z.data());
  read_rect(color_target_.id(), GL_RGB, GL_FLOAT, camera.width, rect, sizeof(glm::vec3),
            frame.rgb.data());
  if (hit_t != nullptr) {
    hit_t->resize(frame.pixel_count());
    read_rect(t_target_.id(), GL_RED, GL_FLOAT, camera.width, rect, sizeof(float), hit_t->data());
  }
  fill_misses_outside_rect();
  if (absl::Status gl = check_gl("reading the frame back"); !gl.ok()) return gl;
  stats.readback_ms = milliseconds_since(readback_start);
  stats.frame_ms = milliseconds_since(frame_start);
  return stats;
}

std::string_view to_string(Entry entry) {
  return entry == Entry::kCompute ? "compute" : "fragment";
}

absl::StatusOr<Entry> parse_entry(std::string_view name) {
  for (Entry e : {Entry::kFragment, Entry::kCompute}) {
    if (name == to_string(e)) return e;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown entry point \"{}\"; expected fragment or compute", name));
}

absl::StatusOr<WalkCounts> Renderer::count_walks(GpuScene& scene, const scene::Camera& camera,
                                                 scene::Traversal traversal, scene::Frame& frame) {
  counting_ = true;
  absl::StatusOr<FrameStats> stats =
      render(scene, camera, {traversal, Schedule::kSinglePass}, frame);
  counting_ = false;
  if (!stats.ok()) return stats.status();
  // The counts are the frame's RGB (the pixels outside the cast's rectangle filled as misses:
  // 0), so a ray that walked has a count above 0.
  const auto walked = [](const glm::vec3& c) { return c.x + c.y + c.z > 0.0f; };
  const auto steps = [](const glm::vec3& c) { return static_cast<double>(c.x); };
  const auto tests = [](const glm::vec3& c) { return static_cast<double>(c.z); };
  WalkCounts out;
  glm::dvec3 sums(0.0);
  double steps_ratios = 0.0, tests_ratios = 0.0;
  std::uint64_t blocks = 0;
  for (std::uint32_t by = 0; by < camera.height; by += 2) {
    for (std::uint32_t bx = 0; bx < camera.width; bx += 4) {
      std::uint32_t lanes = 0;
      double steps_max = 0.0, steps_sum = 0.0, tests_max = 0.0, tests_sum = 0.0;
      for (std::uint32_t y = by; y < std::min(by + 2, camera.height); ++y) {
        for (std::uint32_t x = bx; x < std::min(bx + 4, camera.width); ++x) {
          const glm::vec3& c = frame.rgb[frame.index(x, y)];
          if (!walked(c)) continue;
          ++lanes;
          sums += glm::dvec3(c);
          steps_max = std::max(steps_max, steps(c));
          steps_sum += steps(c);
          tests_max = std::max(tests_max, tests(c));
          tests_sum += tests(c);
        }
      }
      if (lanes == 0) continue;
      ++blocks;
      out.rays += lanes;
      steps_ratios += steps_sum > 0.0 ? steps_max * lanes / steps_sum : 1.0;
      tests_ratios += tests_sum > 0.0 ? tests_max * lanes / tests_sum : 1.0;
    }
  }
  if (out.rays == 0) return out;
  const double rays = static_cast<double>(out.rays);
  out.steps = sums.x / rays;
  out.visits = sums.y / rays;
  out.tests = sums.z / rays;
  out.steps_block_max_over_mean = steps_ratios / static_cast<double>(blocks);
  out.tests_block_max_over_mean = tests_ratios / static_cast<double>(blocks);
  return out;
}

}  // namespace shardcast::gpu
