#include "tests/bench/embree_caster.h"

#include <embree3/rtcore.h>
#include <fmt/format.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <glm/geometric.hpp>
#include <limits>
#include <thread>
#include <vector>

namespace shardcast::bench {
namespace {

constexpr std::uint32_t kTile = 16;  // a multiple of every packet block's side

// A packet's pixels: a block `width` x `height` (4x4 for 16 rays, 4x2 for 8, 2x2 for 4), the
// shape Embree's own tutorials use, so that a packet's rays stay close together.
struct PacketShape {
  std::uint32_t width, height;
};
constexpr PacketShape shape_of(int rays) {
  return rays == 16 ? PacketShape{4, 4} : (rays == 8 ? PacketShape{4, 2} : PacketShape{2, 2});
}

}  // namespace

struct EmbreeCaster::State {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
  glm::dvec3 origin{0.0};
  int packet_width = 1;
  std::vector<scene::TriangleId> ids;  // Embree's primID -> global id
  std::vector<glm::uvec3> triangles;   // for shading
  std::vector<glm::vec3> normals;      // per vertex, empty without
  std::vector<glm::u8vec3> colors;     // per vertex, empty without

  ~State() {
    if (scene != nullptr) rtcReleaseScene(scene);
    if (device != nullptr) rtcReleaseDevice(device);
  }

  // The conventions' Phong (scene/reference_caster.h) in float, as the GPU kernel shades:
  // Embree's u, v weigh corners 1 and 2; Ng is its unnormalized face normal.
  glm::vec3 shade(unsigned prim, float u, float v, const glm::vec3& ng,
                  const glm::vec3& direction) const {
    const glm::uvec3 c = triangles[prim];
    const glm::vec3 w{1.0f - u - v, u, v};
    glm::vec3 normal{0.0f};
    if (!normals.empty()) normal = w.x * normals[c.x] + w.y * normals[c.y] + w.z * normals[c.z];
    float length = glm::length(normal);
    if (!(length > 0.0f)) {
      normal = ng;
      length = glm::length(normal);
    }
    normal = length > 0.0f ? normal / length : glm::vec3(0.0f);
    glm::vec3 albedo{0.8f};
    if (!colors.empty()) {
      albedo = (w.x * glm::vec3(colors[c.x]) + w.y * glm::vec3(colors[c.y]) +
                w.z * glm::vec3(colors[c.z])) /
               255.0f;
    }
    const float n_dot_v = std::abs(glm::dot(normal, -direction));
    return glm::clamp(albedo * (0.1f + 0.7f * n_dot_v) + 0.2f * std::pow(n_dot_v, 32.0f),
                      glm::vec3(0.0f), glm::vec3(1.0f));
  }

  void write_hit(scene::Frame& frame, std::uint32_t x, std::uint32_t y, unsigned prim, float t,
                 float u, float v, const glm::vec3& ng, const glm::vec3& direction) const {
    const std::size_t i = frame.index(x, y);
    frame.primid[i] = ids[prim];
    frame.z[i] = t;
    frame.rgb[i] = shade(prim, u, v, ng, direction);
  }

  // One packet type of Embree's (RTCRayHit16, 8 or 4) cast over one tile.
  template <int N, typename RayHitN,
            void (*intersect)(const int*, RTCScene, RTCIntersectContext*, RayHitN*)>
  void cast_tile_packets(const scene::CameraBasis& basis, const scene::Camera& camera,
                         const glm::vec3& eye, std::uint32_t x0, std::uint32_t y0,
                         RTCIntersectContext& context, scene::Frame& frame) const {
    constexpr PacketShape shape = shape_of(N);
    for (std::uint32_t by = y0; by < std::min(y0 + kTile, camera.height); by += shape.height) {
      for (std::uint32_t bx = x0; bx < std::min(x0 + kTile, camera.width); bx += shape.width) {
        alignas(64) RayHitN packet;
        alignas(64) int valid[N];
        glm::vec3 directions[N];
        for (int lane = 0; lane < N; ++lane) {
          const std::uint32_t x = bx + lane % shape.width, y = by + lane / shape.width;
          valid[lane] = x < camera.width && y < camera.height ? -1 : 0;
          const glm::vec3 d = valid[lane] != 0
                                  ? glm::vec3(scene::ray_direction(basis, camera, x, y))
                                  : glm::vec3(0, 0, 1);
          directions[lane] = d;
          packet.ray.org_x[lane] = eye.x;
          packet.ray.org_y[lane] = eye.y;
          packet.ray.org_z[lane] = eye.z;
          packet.ray.dir_x[lane] = d.x;
          packet.ray.dir_y[lane] = d.y;
          packet.ray.dir_z[lane] = d.z;
          packet.ray.tnear[lane] = 0.0f;
          packet.ray.tfar[lane] = std::numeric_limits<float>::infinity();
          packet.ray.time[lane] = 0.0f;
          packet.ray.mask[lane] = 0xFFFFFFFFu;
          packet.ray.id[lane] = 0;
          packet.ray.flags[lane] = 0;
          packet.hit.geomID[lane] = RTC_INVALID_GEOMETRY_ID;
          packet.hit.instID[0][lane] = RTC_INVALID_GEOMETRY_ID;
        }
        intersect(valid, scene, &context, &packet);
        for (int lane = 0; lane < N; ++lane) {
          if (valid[lane] == 0 || packet.hit.geomID[lane] == RTC_INVALID_GEOMETRY_ID) continue;
          write_hit(frame, bx + lane % shape.width, by + lane / shape.width,
                    packet.hit.primID[lane], packet.ray.tfar[lane], packet.hit.u[lane],
                    packet.hit.v[lane],
                    {packet.hit.Ng_x[lane], packet.hit.Ng_y[lane], packet.hit.Ng_z[lane]},
                    directions[lane]);
        }
      }
    }
  }

  void cast_tile_single(const scene::CameraBasis& basis, const scene::Camera& camera,
                        const glm::vec3& eye, std::uint32_t x0, std::uint32_t y0,
                        RTCIntersectContext& context, scene::Frame& frame) const {
    for (std::uint32_t y = y0; y < std::min(y0 + kTile, camera.height); ++y) {
      for (std::uint32_t x = x0; x < std::min(x0 + kTile, camera.width); ++x) {
        const glm::vec3 d(scene::ray_direction(basis, camera, x, y));
        RTCRayHit rh{};
        rh.ray.org_x = eye.x;
        rh.ray.org_y = eye.y;
        rh.ray.org_z = eye.z;
        rh.ray.dir_x = d.x;
        rh.ray.dir_y = d.y;
        rh.ray.dir_z = d.z;
        rh.ray.tnear = 0.0f;
        rh.ray.tfar = std::numeric_limits<float>::infinity();
        rh.ray.mask = 0xFFFFFFFFu;
        rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
        rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
        rtcIntersect1(scene, &context, &rh);
        if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) continue;
        write_hit(frame, x, y, rh.hit.primID, rh.ray.tfar, rh.hit.u, rh.hit.v,
                  {rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z}, d);
      }
    }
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
  for (int width : {16, 8, 4}) {
    const RTCDeviceProperty property =
        width == 16 ? RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED
                    : (width == 8 ? RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED
                                  : RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED);
    if (rtcGetDeviceProperty(state->device, property) != 0) {
      state->packet_width = width;
      break;
    }
  }
  state->scene = rtcNewScene(state->device);
  RTCGeometry geometry = rtcNewGeometry(state->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vertices = static_cast<float*>(rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0,
                                                               RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                                               mesh.vertex_count()));
  auto* indices = static_cast<unsigned*>(
      rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                              3 * sizeof(unsigned), mesh.triangle_count()));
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
  state->triangles = mesh.triangles;
  state->normals = mesh.normals;
  state->colors = mesh.colors;
  rtcCommitGeometry(geometry);
  rtcAttachGeometry(state->scene, geometry);
  rtcReleaseGeometry(geometry);
  rtcSetSceneBuildQuality(state->scene, RTC_BUILD_QUALITY_HIGH);
  rtcCommitScene(state->scene);
  if (rtcGetDeviceError(state->device) != RTC_ERROR_NONE)
    return absl::InternalError("Embree failed to build the scene");
  return std::unique_ptr<EmbreeCaster>(new EmbreeCaster(std::move(state)));
}

int EmbreeCaster::packet_width() const { return state_->packet_width; }

std::string_view EmbreeCaster::method(EmbreeRays rays) const {
  if (rays == EmbreeRays::kSingle) return "rtcIntersect1";
  switch (state_->packet_width) {
    case 16:
      return "rtcIntersect16";
    case 8:
      return "rtcIntersect8";
    case 4:
      return "rtcIntersect4";
    default:
      return "rtcIntersect1";
  }
}

void EmbreeCaster::render(const scene::Camera& camera, unsigned threads, EmbreeRays rays,
                          scene::Frame& frame) const {
  frame.resize(camera.width, camera.height);
  frame.clear();
  const scene::CameraBasis basis = scene::basis(camera);
  const glm::vec3 eye(camera.eye - state_->origin);
  const std::uint32_t tiles_x = (camera.width + kTile - 1) / kTile;
  const std::uint32_t tiles = tiles_x * ((camera.height + kTile - 1) / kTile);
  const int width = rays == EmbreeRays::kPacket ? state_->packet_width : 1;
  std::atomic<std::uint32_t> next{0};
  auto work = [&] {
    RTCIntersectContext context;
    rtcInitIntersectContext(&context);
    if (width > 1) context.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    for (std::uint32_t tile; (tile = next.fetch_add(1)) < tiles;) {
      const std::uint32_t x0 = (tile % tiles_x) * kTile, y0 = (tile / tiles_x) * kTile;
      switch (width) {
        case 16:
          state_->cast_tile_packets<16, RTCRayHit16, rtcIntersect16>(basis, camera, eye, x0, y0,
                                                                     context, frame);
          break;
        case 8:
          state_->cast_tile_packets<8, RTCRayHit8, rtcIntersect8>(basis, camera, eye, x0, y0,
                                                                  context, frame);
          break;
        case 4:
          state_->cast_tile_packets<4, RTCRayHit4, rtcIntersect4>(basis, camera, eye, x0, y0,
                                                                  context, frame);
          break;
        default:
          state_->cast_tile_single(basis, camera, eye, x0, y0, context, frame);
      }
    }
  };
  std::vector<std::thread> pool;
  for (unsigned t = 1; t < std::max(1u, threads); ++t) pool.emplace_back(work);
  work();
  for (std::thread& thread : pool) thread.join();
}

}  // namespace shardcast::bench
