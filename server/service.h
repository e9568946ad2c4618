#pragma once
// The gRPC service shardcast.v1.Render (proto/shardcast/v1/shardcast.proto) over a cluster: it
// checks requests, resolves their defaults, queues their frames on the cluster thread
// (RenderQueue) and encodes the frames on its own threads. It never touches MPI.

#include <atomic>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/cluster.h"
#include "server/render_queue.h"
#include "shardcast/v1/shardcast.grpc.pb.h"
#include "worker/frame_request.h"

namespace shardcast::server {

struct ServiceOptions {
  std::filesystem::path scene_root;  // OpenScene names resolve here; nothing outside is read
  std::uint32_t max_side = 2048;     // the resolution cap, pixels per side
  std::string token;                 // non-empty: every call must carry "Bearer <token>"
  std::size_t max_path_cameras = 4096;
  // The traversals served: those whose empty-space maps the workers' budget holds room for
  // (a request for another is INVALID_ARGUMENT).
  std::vector<scene::Traversal> traversals = scene::kGridTraversals;
  // The settings requests leave unspecified, until an OpenScene sets others.
  shardcast::v1::RenderSettings defaults;
};

// The resolved settings of a request, every field specified: as the cluster takes them and as
// the reply echoes them.
struct ResolvedSettings {
  worker::FrameRequest request;  // all but the camera, which is each frame's
  shardcast::v1::RenderSettings wire;
};

// A frame as it was asked for, checked and resolved: what the cluster casts (the camera within
// the service's cap and valid by the conventions), and the settings and format the reply
// echoes.
struct CheckedRequest {
  worker::FrameRequest request;
  shardcast::v1::RenderSettings wire;
  shardcast::v1::FrameFormat format;
};

class RenderService final : public shardcast::v1::Render::Service {
 public:
  RenderService(RenderQueue& queue, ServiceOptions options);

  // The scene the server opened at start (so the first calls need no OpenScene).
  void set_scene(const SceneSummary& scene);
  void set_world_size(std::uint32_t ranks) { world_size_ = ranks; }
  // Where GetStatus reads the cluster's health (thread-safe, as Cluster::health is).
  void set_health_source(std::function<ClusterHealth()> source) { health_ = std::move(source); }
  // The scene root's path for `name`: NOT_FOUND for a name that is empty, leaves the root or is
  // not a regular file.
  absl::StatusOr<std::filesystem::path> resolve_scene(const std::string& name) const;

  grpc::Status OpenScene(grpc::ServerContext* context,
                         const shardcast::v1::OpenSceneRequest* request,
                         shardcast::v1::SceneInfo* reply) override;
  grpc::Status RenderFrame(grpc::ServerContext* context,
                           const shardcast::v1::RenderFrameRequest* request,
                           shardcast::v1::Frame* reply) override;
  grpc::Status Interact(
      grpc::ServerContext* context,
      grpc::ServerReaderWriter<shardcast::v1::Frame, shardcast::v1::InteractRequest>* stream)
      override;
  grpc::Status RenderPath(grpc::ServerContext* context,
                          const shardcast::v1::RenderPathRequest* request,
                          grpc::ServerWriter<shardcast::v1::PathFrame>* writer) override;
  grpc::Status GetStatus(grpc::ServerContext* context,
                         const shardcast::v1::GetStatusRequest* request,
                         shardcast::v1::ServerStatus* reply) override;

 private:
  grpc::Status check_token(const grpc::ServerContext& context) const;
  absl::StatusOr<ResolvedSettings> resolve(const shardcast::v1::RenderSettings& settings) const;
  // The resolution cap and the conventions' validity.
  absl::Status check_camera(const scene::Camera& camera) const;
  // The format with its unspecified fields filled in (PNG, colour, JPEG quality 90), or
  // INVALID_ARGUMENT naming what is not a format.
  absl::StatusOr<shardcast::v1::FrameFormat> resolve(
      const shardcast::v1::FrameFormat& format) const;
  // All three checks of a frame request; INVALID_ARGUMENT names the first problem.
  absl::StatusOr<CheckedRequest> check_request(const shardcast::v1::Camera& camera,
                                               const shardcast::v1::RenderSettings& settings,
                                               const shardcast::v1::FrameFormat& format) const;
  absl::StatusOr<scene::Bounds3d> scene_bounds() const;
  // Queues the frame (at its request's reduction), waits for it while the client stays,
  // encodes it. The reply carries the camera asked for, and the size cast.
  absl::StatusOr<shardcast::v1::Frame> make_frame(grpc::ServerContext& context,
                                                  const CheckedRequest& asked,
                                                  std::chrono::steady_clock::time_point received);

  // Waits for a queued job; CANCELLED when the client leaves first (the job is then skipped if
  // it has not started), UNAVAILABLE when the server stops first.
  absl::Status wait(grpc::ServerContext& context, std::future<bool>& done,
                    const std::shared_ptr<std::atomic<bool>>& cancelled) const;
  void record(const shardcast::v1::FrameStats& stats);
  shardcast::v1::SceneInfo scene_info() const;

  RenderQueue& queue_;
  const ServiceOptions options_;

  mutable std::mutex mutex_;  // guards the scene, the defaults and the recent frames
  std::optional<SceneSummary> scene_;
  std::string scene_name_;  // relative to the root
  shardcast::v1::RenderSettings defaults_;
  std::deque<shardcast::v1::FrameStats> recent_;
  std::atomic<std::uint64_t> frames_served_{0};
  std::atomic<std::uint64_t> frame_sequence_{0};
  std::atomic<std::uint32_t> active_streams_{0};
  std::atomic<std::uint32_t> world_size_{0};
  std::function<ClusterHealth()> health_;
};

// An absl::Status as a gRPC status: the same code and message.
grpc::Status to_grpc(const absl::Status& status);

}  // namespace shardcast::server
