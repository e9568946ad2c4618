#include "tests/bench/embree_caster.h"

#include <embree3/rtcore.h>

#include <atomic>
#include <limits>
#include <thread>
#include <vector>

#include <fmt/format.h>

namespace shardcast::bench {

struct EmbreeCaster::State {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  glm::dvec3 origin{0.0};
  std::vector<scene::TriangleId> ids;  // Embree's primID -> global id

  ~State() {
    if (scene != nullptr) rtcReleaseScene(scene);
    if (device != nullptr) rtcReleaseDevice(device);
  }
};

EmbreeCaster::EmbreeCaster(std::unique_ptr<State> state) : state_(std::move(state)) {}
EmbreeCaster::~EmbreeCaster() = default;

absl::StatusOr<std::unique_ptr<EmbreeCaster>> EmbreeCaster::create(const scene::Mesh& mesh,
                                                                   const glm::dvec3& origin) {
  auto state = std::make_unique<State>();
  state->origin = origin;
  state->device = rtcNewDevice(nullptr);
  if (state->device == nullptr) return absl::InternalError("rtcNewDevice failed");
  state->scene = rtcNewScene(state->device);
  RTCGeometry geometry = rtcNewGeometry(state->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vertices = static_cast<float*>(rtcSetNewGeometryBuffer(
      geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float),
      mesh.vertex_count()));
  auto* indices = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned),
      mesh.triangle_count()));
  if (vertices == nullptr || indices == nullptr) {
    rtcReleaseGeometry(geometry);
    return absl::ResourceExhaustedError(
        fmt::format("Embree could not allocate buffers for {} triangles", mesh.triangle_count()));
  }
  for (std::size_t v = 0; v < mesh.vertex_count(); ++v) {
    const glm::dvec3 p = mesh.positions[v] - origin;
    for (int k = 0; k < 3; ++k) vertices[3 * v + k] = static_cast<float>(p[k]);
  }
  state->ids.resize(mesh.triangle_count());
  for (std::size_t t = 0; t < mesh.triangle_count(); ++t) {
    for (int k = 0; k < 3; ++k) indices[3 * t + k] = mesh.triangles[t][k];
    state->ids[t] = mesh.id_of(t);
  }
  rtcCommitGeometry(geometry);
  rtcAttachGeometry(state->scene, geometry);
  rtcReleaseGeometry(geometry);
  rtcSetSceneBuildQuality(state->scene, RTC_BUILD_QUALITY_HIGH);
  rtcCommitScene(state->scene);
  if (rtcGetDeviceError(state->device) != RTC_ERROR_NONE)
    return absl::InternalError("Embree failed to build the scene");
  return std::unique_ptr<EmbreeCaster>(new EmbreeCaster(std::move(state)));
}

void EmbreeCaster::render(const scene::Camera& camera, unsigned threads,
                          scene::Frame& frame) const {
  frame.resize(camera.width, camera.height);
  frame.clear();
  const scene::CameraBasis basis = scene::basis(camera);
  const glm::dvec3 eye = camera.eye - state_->origin;
  constexpr std::uint32_t kTile = 16;
  const std::uint32_t tiles_x = (camera.width + kTile - 1) / kTile;
  const std::uint32_t tiles = tiles_x * ((camera.height + kTile - 1) / kTile);
  std::atomic<std::uint32_t> next{0};
  auto work = [&] {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    for (std::uint32_t tile; (tile = next.fetch_add(1)) < tiles;) {
      const std::uint32_t x0 = (tile % tiles_x) * kTile, y0 = (tile / tiles_x) * kTile;
      for (std::uint32_t y = y0; y < std::min(y0 + kTile, camera.height); ++y) {
        for (std::uint32_t x = x0; x < std::min(x0 + kTile, camera.width); ++x) {
          const glm::dvec3 d = scene::ray_direction(basis, camera, x, y);
          RTCRayHit rh{};
          rh.ray.org_x = static_cast<float>(eye.x);
          rh.ray.org_y = static_cast<float>(eye.y);
          rh.ray.org_z = static_cast<float>(eye.z);
          rh.ray.dir_x = static_cast<float>(d.x);
          rh.ray.dir_y = static_cast<float>(d.y);
          rh.ray.dir_z = static_cast<float>(d.z);
          rh.ray.tnear = 0.0f;
          rh.ray.tfar = std::numeric_limits<float>::infinity();
          rh.ray.mask = 0xFFFFFFFFu;
          rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
          rtcIntersect1(state_->scene, &context, &rh);
          if (rh.hit.geomID != RTC_INVALID_GEOMETRY_ID) {
            const std::size_t i = frame.index(x, y);
            frame.primid[i] = state_->ids[rh.hit.primID];
            frame.z[i] = rh.ray.tfar;
          }
        }
      }
    }
  };
  std::vector<std::thread> pool;
  for (unsigned t = 1; t < std::max(1u, threads); ++t) pool.emplace_back(work);
  work();
  for (std::thread& thread : pool) thread.join();
}

}  // namespace shardcast::bench
