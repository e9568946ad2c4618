#pragma once
// The GPU ray caster of one worker: a headless GL context, its kernels, and frames rendered
// from scenes uploaded to it. Standalone (no MPI, no gRPC): shardcast-render uses it as is, and
// a cluster worker wraps it, changing only the cell and the re-basing origin it uploads with.
//
//   auto renderer = Renderer::create();
//   auto scene = (*renderer)->upload(mesh);                       // hierarchy, budget check
//   (*renderer)->warm(**scene, {Traversal::kBvh, Schedule::kSinglePass});  // JIT now, not later
//   auto result = (*renderer)->render(**scene, camera, {traversal, schedule});
//
// A frame is exactly a scene::Frame of shared/conventions.md (primid, Z, linear RGB, row 0 at
// the top), comparable with scene::compare() against the float64 reference. All calls come
// from the thread that created the renderer; a GpuScene must be destroyed before its Renderer.

#include <array>
#include <memory>
#include <span>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/egl_context.h"
#include "gpu/frame_settings.h"
#include "gpu/gl_objects.h"
#include "gpu/gpu_scene.h"
#include "gpu/kernels/layout.h"
#include "gpu/schedule.h"
#include "scene/camera.h"
#include "scene/empty_space.h"
#include "scene/frame.h"
#include "scene/mesh.h"

namespace shardcast::gpu {

// What part of which rays a cast traces (SC_CAST_* in gpu/kernels/layout.h, where the windows
// are explained). A cluster worker casts with ray passing or sort-last; a lone renderer casts
// whole rays.
enum class CastMode : std::uint8_t { kWholeRay, kRayPassing, kSortLast };

// Values of CastRequest::sources.
// The kernels' SC_RAY_* codes (gpu/kernels/layout.h), one definition for both sides.
inline constexpr std::uint16_t kRayNotCast = SC_RAY_NOT_CAST;
inline constexpr std::uint16_t kRayFromEye = SC_RAY_FROM_EYE;  // ray passing: enters the scene here
// Ray passing: the ray left cell `cell` (of SceneUploadOptions::cluster_cells) into this one.
constexpr std::uint16_t ray_from_cell(std::uint32_t cell) {
  return static_cast<std::uint16_t>(cell + 1);
}

struct CastRequest {
  CastMode mode = CastMode::kWholeRay;
  // Ray passing and sort-last: one value per pixel, in image order (y * width + x):
  // kRayNotCast, kRayFromEye, or (ray passing) ray_from_cell(c). Sort-last casts every pixel
  // that is not kRayNotCast over its segment in the cell.
  std::span<const std::uint16_t> sources;
  // Ray passing and sort-last: only image rows [first_row, end_row) (end_row 0: to the last)
  // are cast, cleared and read back; the frame's other rows keep what they had. A worker casts
  // a round in bands so that its CPU routes one band while the GPU casts the next.
  std::uint32_t first_row = 0;
  std::uint32_t end_row = 0;
  // The kernel counts each ray's walk into its colour instead of shading it (count_walks'
  // variant: x the steps, y the leaves or listed cells visited, z the triangle tests; 0 for a
  // pixel not cast), primid, Z and t unchanged. The single-pass schedule only.
  bool count_walks = false;
};

struct RenderResult {
  scene::Frame frame;
  FrameStats stats;
};

// What the walks of one single-pass frame did, per ray cast (Renderer::count_walks).
struct WalkCounts {
  std::uint64_t rays = 0;  // rays that walked (a ray the coverage pass leaves out does not)
  // Means per ray: the walk's steps (boxes tested by bvh, cells stepped through by the grid
  // walks), leaves or listed cells visited, triangle tests.
  double steps = 0.0;
  double visits = 0.0;
  double tests = 0.0;
  // Over llvmpipe's 8-lane blocks (4x2 pixels) with a ray, the mean of the block's largest
  // count over its mean: what a lane waits for its slowest neighbour.
  double steps_block_max_over_mean = 0.0;
  double tests_block_max_over_mean = 0.0;
};

// Where the single-pass schedule's kernel runs from: the design card's fragment shader (the
// default), or a compute shader with the same cast code (GPUs with little raster hardware).
// Multi-pass frames always draw fragment passes.
enum class Entry { kFragment, kCompute };
std::string_view to_string(Entry entry);                   // "fragment", "compute"
absl::StatusOr<Entry> parse_entry(std::string_view name);  // INVALID_ARGUMENT names the choices

class Renderer {
 public:
  static absl::StatusOr<std::unique_ptr<Renderer>> create(const ContextOptions& options = {});
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  const DeviceInfo& device() const { return context_->info(); }

  absl::StatusOr<std::unique_ptr<GpuScene>> upload(const scene::Mesh& mesh,
                                                   const SceneUploadOptions& options = {});

  // Builds the kernel of `settings` for `scene` and draws a one-pixel frame with it, so that
  // no later frame pays the compile or the driver's JIT.
  absl::Status warm(GpuScene& scene, const FrameSettings& settings);

  // The single-pass schedule's entry point from now on.
  void set_entry(Entry entry) { entry_ = entry; }
  Entry entry() const { return entry_; }

  // Builds the traversal's empty-space map where the scene does not hold it yet
  // (GpuScene::ready_map). Errors: INVALID_ARGUMENT for a camera the conventions reject;
  // FAILED_PRECONDITION for a traversal the scene was uploaded without; RESOURCE_EXHAUSTED for
  // targets beyond the device or the scene's memory budget; INTERNAL for a GL failure (named).
  absl::StatusOr<RenderResult> render(GpuScene& scene, const scene::Camera& camera,
                                      const FrameSettings& settings);
  // The same into `frame`, whose arrays are reused when it already has the camera's size: a
  // loop of frames (a service, a benchmark) then touches no fresh memory, whose first-touch
  // page faults cost a 1024x1024 frame ~40 ms on the 2-core VM, a tenth of its cast.
  absl::StatusOr<FrameStats> render(GpuScene& scene, const scene::Camera& camera,
                                    const FrameSettings& settings, scene::Frame& frame);

  // The cluster's cast: the rays and windows of `request` into `frame` (pixels not cast, and
  // rays without a hit in their window, are misses) and, where `hit_t` is given, each hit's t
  // (the sort-last composite's key: the same float on every worker; +inf for no hit). A pixel
  // a ray-passing cast leaves a miss either was not cast or goes on to the next cell: the
  // caller knows which (scene/ray_routing.h). `camera` is valid by the conventions
  // (scene::validate): the cluster's frame request was checked where it entered, and the
  // bands and rounds of a frame would check it again and again. Errors as render(), but none
  // for the camera, and INVALID_ARGUMENT for sources of the wrong size or naming a cell the
  // scene was uploaded without.
  absl::StatusOr<FrameStats> cast(GpuScene& scene, const scene::Camera& camera,
                                  const FrameSettings& settings, const CastRequest& request,
                                  scene::Frame& frame, std::vector<float>* hit_t = nullptr);

  // Renders the whole frame single-pass with a kernel that counts what each ray's walk does
  // (kernels/intersect.glsl, SC_COUNTERS), the frame's primid and Z unchanged into `frame`
  // (its RGB holds the counts), and sums them. Errors as render().
  absl::StatusOr<WalkCounts> count_walks(GpuScene& scene, const scene::Camera& camera,
                                         scene::Traversal traversal, scene::Frame& frame);

 private:
  explicit Renderer(std::unique_ptr<EglContext> context);
  absl::Status resize_targets(std::uint32_t width, std::uint32_t height);

  // The context is destroyed last: every GL object below is deleted while it is current.
  std::unique_ptr<EglContext> context_;
  bool counting_ = false;  // count_walks' frame: the kernels' counting variant
  Entry entry_ = Entry::kFragment;
  std::unique_ptr<FrameSchedule> compute_;  // the single-pass schedule's compute entry
  std::array<std::unique_ptr<FrameSchedule>, 2> schedules_;  // by Schedule
  GlVertexArray vertex_array_;
  GlProgram coverage_program_;  // kernels/coverage.vert: which pixels' rays a whole-ray cast casts
  GlQuery coverage_query_;      // the pixels it covers
  GlBuffer frame_block_;
  GlFramebuffer framebuffer_;
  GlTexture primid_target_;
  GlTexture z_target_;
  GlTexture color_target_;
  GlTexture t_target_;
  GlTexture depth_target_;           // each ray's first state (FrameTargets::depth)
  GlTexture ray_sources_;            // R16UI, CastRequest::sources
  std::vector<float> first_states_;  // staging for depth_target_
  std::uint32_t target_width_ = 0;
  std::uint32_t target_height_ = 0;
  std::uint64_t casts_ = 0;  // stamps the maps each cast uses (GpuScene::ready_map)
};

}  // namespace shardcast::gpu
