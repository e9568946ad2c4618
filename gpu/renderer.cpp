#include "gpu/renderer.h"

#include <fmt/format.h>

#include <glm/geometric.hpp>

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <cmath>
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

namespace {

// primid R32UI, Z R32F, RGBA32F, t R32F, depth D32F, ray sources R16UI.
constexpr std::uint32_t kBytesPerPixel = 4 + 4 + 16 + 4 + 4 + 2;

glm::dvec4 point4(const glm::dvec3& v) { return glm::dvec4(v, 0.0); }

// Reads a target into `out` in bands of rows, each under GLsizei's 2 GiB (a 16384^2 RGB float
// frame is 3 GiB).
// Rows [first_row, end_row) of a target into the same rows of `out`, a whole image's array.
void read_rows(GLuint texture, GLenum format, GLenum type, std::uint32_t width,
               std::uint32_t first_row, std::uint32_t end_row, std::size_t bytes_per_pixel,
               void* out) {
  const std::size_t row_bytes = std::size_t{width} * bytes_per_pixel;
  const std::size_t rows_per_band = std::max<std::size_t>(1, (std::size_t{1} << 30) / row_bytes);
  auto* bytes = static_cast<std::byte*>(out);
  for (std::size_t y = first_row; y < end_row; y += rows_per_band) {
    const std::size_t rows = std::min<std::size_t>(rows_per_band, end_row - y);
    glGetTextureSubImage(texture, 0, 0, static_cast<GLint>(y), 0, static_cast<GLsizei>(width),
                         static_cast<GLsizei>(rows), 1, format, type,
                         static_cast<GLsizei>(rows * row_bytes), bytes + y * row_bytes);
  }
}

layout::FrameBlock frame_block(const GpuScene& scene, const scene::Camera& camera,
                               CastMode mode) {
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
  block.grid_lo =
      glm::vec4(scene.grid_lo(), static_cast<float>(hit_tolerance(scene.scene_box())));
  block.grid_hi = glm::vec4(scene.grid_hi(), 0.0f);
  const glm::ivec3 n = scene.grid_resolution();
  for (int k = 0; k < 3; ++k) {
    const float extent = scene.grid_hi()[k] - scene.grid_lo()[k];
    block.cells_per_unit[k] = extent > 0.0f ? static_cast<float>(n[k]) / extent : 0.0f;
  }
  // A walk visits at most n_x + n_y + n_z - 2 cells.
  block.grid_resolution = glm::ivec4(n, n.x + n.y + n.z);
  block.plane_offset = glm::ivec4(0, n.x + 1, n.x + n.y + 2, 0);
  const int cast_mode = mode == CastMode::kRayPassing ? SC_CAST_RAY_PASSING
                        : mode == CastMode::kSortLast ? SC_CAST_SORT_LAST
                                                      : SC_CAST_WHOLE_RAY;
  block.cast_window = glm::ivec4(cast_mode, static_cast<int>(scene.cluster_cell()),
                          static_cast<int>(scene.cluster_cell_count()), 0);
  return block;
}

}  // namespace

std::string_view to_string(Schedule schedule) {
  switch (schedule) {
    case Schedule::kMultiPass:
      return "multipass";
    case Schedule::kSinglePass:
      return "single";
  }
  return "unknown";
}

absl::StatusOr<Schedule> parse_schedule(std::string_view name) {
  for (Schedule s : {Schedule::kMultiPass, Schedule::kSinglePass}) {
    if (name == to_string(s)) return s;
  }
  return absl::InvalidArgumentError(
      fmt::format("unknown schedule \"{}\"; expected multipass or single", name));
}

std::uint64_t target_bytes(std::uint32_t width, std::uint32_t height) {
  return std::uint64_t{width} * height * kBytesPerPixel;
}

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
      std::make_unique<SinglePassSchedule>(timer_queries);
  renderer->schedules_[static_cast<std::size_t>(Schedule::kMultiPass)] =
      std::make_unique<MultiPassSchedule>(timer_queries);
  renderer->vertex_array_ = make_vertex_array();
  renderer->frame_block_ = make_buffer();
  glNamedBufferStorage(renderer->frame_block_.id(), sizeof(layout::FrameBlock), nullptr,
                       GL_DYNAMIC_STORAGE_BIT);
  renderer->framebuffer_ = make_framebuffer();
  if (absl::Status gl = check_gl("creating the renderer's GL objects"); !gl.ok()) return gl;
  return renderer;
}

absl::StatusOr<std::unique_ptr<GpuScene>> Renderer::upload(const scene::Mesh& mesh,
                                                           const SceneUploadOptions& options) {
  return GpuScene::upload(mesh, options, device());
}

absl::Status Renderer::warm(const GpuScene& scene, const FrameSettings& settings) {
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
  const GLenum draw_buffers[] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1,
                                 GL_COLOR_ATTACHMENT2, GL_COLOR_ATTACHMENT3};
  glNamedFramebufferDrawBuffers(framebuffer_.id(), 4, draw_buffers);
  const GLenum status = glCheckNamedFramebufferStatus(framebuffer_.id(), GL_DRAW_FRAMEBUFFER);
  if (absl::Status gl = check_gl(fmt::format("allocating {}x{} render targets", width, height));
      !gl.ok()) {
    return gl;
  }
  if (status != GL_FRAMEBUFFER_COMPLETE) {
    return absl::InternalError(
        fmt::format("the {}x{} framebuffer is incomplete (status 0x{:04X})", width, height,
                    status));
  }
  target_width_ = width;
  target_height_ = height;
  return absl::OkStatus();
}

absl::StatusOr<RenderResult> Renderer::render(const GpuScene& scene, const scene::Camera& camera,
                                              const FrameSettings& settings) {
  RenderResult result;
  absl::StatusOr<FrameStats> stats = render(scene, camera, settings, result.frame);
  if (!stats.ok()) return stats.status();
  result.stats = *std::move(stats);
  return result;
}

absl::StatusOr<FrameStats> Renderer::render(const GpuScene& scene, const scene::Camera& camera,
                                            const FrameSettings& settings, scene::Frame& frame) {
  return cast(scene, camera, settings, CastRequest{}, frame);
}

absl::StatusOr<FrameStats> Renderer::cast(const GpuScene& scene, const scene::Camera& camera,
                                          const FrameSettings& settings,
                                          const CastRequest& request, scene::Frame& frame,
                                          std::vector<float>* hit_t) {
  const Clock::time_point frame_start = Clock::now();
  if (absl::Status valid = scene::validate(camera); !valid.ok()) return valid;
  if (!scene.supports(settings.traversal)) {
    return absl::FailedPreconditionError(
        fmt::format("the scene was uploaded without the {} traversal's map",
                    scene::to_string(settings.traversal)));
  }
  // A band of rows: the clears, the passes and the readback are scissored to it.
  const std::uint32_t first_row = std::min(request.first_row, camera.height);
  const std::uint32_t end_row =
      request.end_row == 0 ? camera.height : std::min(request.end_row, camera.height);
  if (request.mode != CastMode::kWholeRay) {
    const std::size_t pixels = std::size_t{camera.width} * camera.height;
    if (request.sources.size() != pixels) {
      return absl::InvalidArgumentError(fmt::format(
          "{} ray sources for a {}x{} frame", request.sources.size(), camera.width,
          camera.height));
    }
    // Checks the band's sources and gives each ray its first state: the rays not cast start
    // out, so early-z culls them in every pass.
    first_states_.resize(pixels);
    for (std::size_t i = std::size_t{first_row} * camera.width;
         i < std::size_t{end_row} * camera.width; ++i) {
      const std::uint16_t source = request.sources[i];
      if (source != kRayNotCast && source != kRayFromEye &&
          (request.mode == CastMode::kSortLast || source > scene.cluster_cell_count())) {
        return absl::InvalidArgumentError(fmt::format(
            "ray source {} names no cell of the {} the scene was uploaded with", source,
            scene.cluster_cell_count()));
      }
      first_states_[i] = source == kRayNotCast ? static_cast<float>(SC_DEPTH_OUT)
                                               : static_cast<float>(SC_DEPTH_CREATING);
    }
  }
  FrameSchedule& schedule = *schedules_[static_cast<std::size_t>(settings.schedule)];
  const auto max_side = static_cast<std::uint32_t>(device().max_texture_size);
  if (camera.width > max_side || camera.height > max_side) {
    return absl::ResourceExhaustedError(
        fmt::format("a {}x{} frame exceeds the device's render targets ({} per side)",
                    camera.width, camera.height, max_side));
  }
  std::uint64_t targets = target_bytes(camera.width, camera.height);
  if (settings.schedule == Schedule::kMultiPass) {
    targets += MultiPassSchedule::state_bytes(camera.width, camera.height);
  }
  if (scene.memory_budget() != 0 && scene.uploaded_bytes() + targets > scene.memory_budget()) {
    return absl::ResourceExhaustedError(fmt::format(
        "a {}x{} frame needs {} of render targets beside the scene's {}, over the budget of {}",
        camera.width, camera.height, format_bytes(targets), format_bytes(scene.uploaded_bytes()),
        format_bytes(scene.memory_budget())));
  }

  FrameStats stats;
  stats.pixels = std::uint64_t{camera.width} * camera.height;
  if (absl::Status resized = resize_targets(camera.width, camera.height); !resized.ok()) {
    return resized;
  }
  const layout::FrameBlock block = frame_block(scene, camera, request.mode);
  glNamedBufferSubData(frame_block_.id(), 0, sizeof(block), &block);
  const auto band_rows = static_cast<GLsizei>(end_row > first_row ? end_row - first_row : 0);
  const auto width = static_cast<GLsizei>(camera.width);
  glEnable(GL_SCISSOR_TEST);
  glScissor(0, static_cast<GLint>(first_row), width, band_rows);
  const GLuint miss_primid[4] = {scene::kNoTriangle, 0, 0, 0};
  const GLfloat miss_z[4] = {std::numeric_limits<float>::infinity(), 0.0f, 0.0f, 0.0f};
  const GLfloat miss_color[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  glClearNamedFramebufferuiv(framebuffer_.id(), GL_COLOR, 0, miss_primid);
  glClearNamedFramebufferfv(framebuffer_.id(), GL_COLOR, 1, miss_z);
  glClearNamedFramebufferfv(framebuffer_.id(), GL_COLOR, 2, miss_color);
  glClearNamedFramebufferfv(framebuffer_.id(), GL_COLOR, 3, miss_z);
  if (request.mode == CastMode::kWholeRay) {
    const GLfloat creating = SC_DEPTH_CREATING;
    glClearNamedFramebufferfv(framebuffer_.id(), GL_DEPTH, 0, &creating);
  } else {
    const std::size_t begin = std::size_t{first_row} * camera.width;
    glPixelStorei(GL_UNPACK_ALIGNMENT, 2);
    glTextureSubImage2D(depth_target_.id(), 0, 0, static_cast<GLint>(first_row), width,
                        band_rows, GL_DEPTH_COMPONENT, GL_FLOAT, first_states_.data() + begin);
    glTextureSubImage2D(ray_sources_.id(), 0, 0, static_cast<GLint>(first_row), width,
                        band_rows, GL_RED_INTEGER, GL_UNSIGNED_SHORT,
                        request.sources.data() + begin);
    glPixelStorei(GL_UNPACK_ALIGNMENT, 4);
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
  stats.setup_ms = milliseconds_since(frame_start);

  const FrameTargets frame_targets{camera.width,       camera.height,      primid_target_.id(),
                                   z_target_.id(),     color_target_.id(), t_target_.id(),
                                   depth_target_.id()};
  absl::Status cast_status = schedule.cast(scene.variant(settings.traversal), frame_targets,
                                           block.grid_resolution.w, stats);
  glDisable(GL_SCISSOR_TEST);
  if (!cast_status.ok()) return cast_status;

  // Row 0 of each target is the image's top row (kernels/single_pass.frag), so the targets read
  // back straight into the Frame's arrays.
  const Clock::time_point readback_start = Clock::now();
  frame.resize(camera.width, camera.height);
  glPixelStorei(GL_PACK_ALIGNMENT, 4);
  read_rows(primid_target_.id(), GL_RED_INTEGER, GL_UNSIGNED_INT, camera.width, first_row,
            end_row, sizeof(std::uint32_t), frame.primid.data());
  read_rows(z_target_.id(), GL_RED, GL_FLOAT, camera.width, first_row, end_row, sizeof(float),
            frame.z.data());
  read_rows(color_target_.id(), GL_RGB, GL_FLOAT, camera.width, first_row, end_row,
            sizeof(glm::vec3), frame.rgb.data());
  if (hit_t != nullptr) {
    hit_t->resize(frame.pixel_count());
    read_rows(t_target_.id(), GL_RED, GL_FLOAT, camera.width, first_row, end_row, sizeof(float),
              hit_t->data());
  }
  if (absl::Status gl = check_gl("reading the frame back"); !gl.ok()) return gl;
  stats.readback_ms = milliseconds_since(readback_start);
  stats.frame_ms = milliseconds_since(frame_start);
  return stats;
}

}  // namespace shardcast::gpu
