#include "server/service.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <fstream>

#include "proto/convert.h"
#include "scene/image/image_io.h"
#include "scene/timing.h"
#include "server/camera_updates.h"
#include "server/interaction.h"

namespace shardcast::server {
namespace {

namespace v1 = shardcast::v1;

constexpr std::size_t kRecentFrames = 32;
constexpr auto kPollInterval = std::chrono::milliseconds(20);
constexpr std::uint32_t kDefaultJpegQuality = 90;

// An Interact stream's camera update, checked.
struct InteractUpdate {
  std::uint64_t camera_id = 0;
  CheckedRequest checked;
  InteractionOptions interaction;
  std::chrono::steady_clock::time_point received;
};

// Keeps the count of streams in progress for GetStatus.
class StreamCount {
 public:
  explicit StreamCount(std::atomic<std::uint32_t>& count) : count_(count) { ++count_; }
  ~StreamCount() { --count_; }
  StreamCount(const StreamCount&) = delete;
  StreamCount& operator=(const StreamCount&) = delete;

 private:
  std::atomic<std::uint32_t>& count_;
};

std::uint64_t resident_bytes() {
  std::ifstream statm("/proc/self/statm");
  std::uint64_t size = 0, resident = 0;
  statm >> size >> resident;
  return resident * static_cast<std::uint64_t>(sysconf(_SC_PAGESIZE));
}

v1::FrameStats frame_stats(const ClusterFrameStats& cluster, std::uint64_t digest) {
  v1::FrameStats out;
  out.set_cluster_ms(cluster.frame_ms);
  out.set_recovered(cluster.recovered);
  out.set_recovery_ms(cluster.recovery_ms);
  double cast = 0.0;
  for (std::size_t cell = 0; cell < cluster.cells.size(); ++cell) {
    const worker::CellReport& r = cluster.cells[cell];
    v1::RankStats* rank = out.add_ranks();
    rank->set_rank(static_cast<std::uint32_t>(cell + 1));
    rank->set_busy_ms(r.busy_ms);
    rank->set_cast_ms(r.frame.cast_ms);
    rank->set_idle_ms(r.idle_ms);
    rank->set_routing_ms(r.frame.routing_ms);
    rank->set_upload_ms(r.frame.upload_ms);
    rank->set_rays_in(r.frame.rays_in);
    rank->set_rays_hit(r.frame.rays_hit);
    rank->set_rays_left(r.frame.rays_left);
    rank->set_rays_passed(r.frame.rays_passed);
    rank->set_bytes_sent(r.bytes_sent);
    rank->set_rounds(static_cast<std::uint32_t>(r.frame.rounds));
    rank->set_cpu_ms(r.cpu_ms);
    rank->set_wait_cpu_ms(r.wait_cpu_ms);
    rank->set_work_cpu_ms(r.work_cpu_ms());
    cast = std::max(cast, r.frame.cast_ms);
  }
  out.set_cast_ms(cast);
  out.set_composite_ms(cluster.composite_ms);
  out.set_passing_ms(std::max(0.0, cluster.frame_ms - cast - cluster.composite_ms));
  out.set_rounds(static_cast<std::uint32_t>(cluster.rounds));
  out.set_rays_started(cluster.rays_started);
  out.set_max_busy_ms(cluster.max_busy_ms);
  out.set_mean_busy_ms(cluster.mean_busy_ms);
  out.set_imbalance(cluster.imbalance());
  out.set_max_cpu_ms(cluster.max_cpu_ms);
  out.set_mean_cpu_ms(cluster.mean_cpu_ms);
  out.set_imbalance_cpu(cluster.imbalance_cpu());
  out.set_balanced(cluster.balanced);
  out.set_plan_ms(cluster.plan_ms);
  out.set_planes_moved(cluster.planes_moved);
  out.set_plane_move_ms(cluster.plane_move_ms);
  out.set_primid_digest(digest);
  return out;
}

absl::StatusOr<std::vector<std::uint8_t>> encode(const scene::Frame& frame,
                                                 const v1::FrameFormat& format) {
  if (format.encoding() == v1::ENCODING_EXR) return scene::encode_exr(frame);
  const scene::Rgb8Image image = format.channel() == v1::CHANNEL_DEPTH    ? scene::depth_image(frame)
                                 : format.channel() == v1::CHANNEL_PRIMID ? scene::primid_image(frame)
                                                                          : scene::to_srgb8(frame);
  switch (format.encoding()) {
    case v1::ENCODING_JPEG:
      return scene::encode_jpeg(image, static_cast<int>(format.jpeg_quality()));
    case v1::ENCODING_RAW_RGBA8:
      return scene::to_rgba8(image);
    default:  // ENCODING_PNG (RenderService::resolve filled in and refused the rest)
      return scene::encode_png(image);
  }
}

}  // namespace

grpc::Status to_grpc(const absl::Status& status) {
  return {static_cast<grpc::StatusCode>(status.code()), std::string(status.message())};
}

RenderService::RenderService(RenderQueue& queue, ServiceOptions options)
    : queue_(queue), options_(std::move(options)), defaults_(options_.defaults) {}

void RenderService::set_scene(const SceneSummary& scene) {
  std::lock_guard lock(mutex_);
  scene_ = scene;
  std::error_code error;
  const std::filesystem::path root = std::filesystem::weakly_canonical(options_.scene_root, error);
  scene_name_ = std::filesystem::weakly_canonical(scene.path, error).lexically_relative(root).string();
}

absl::StatusOr<std::filesystem::path> RenderService::resolve_scene(const std::string& name) const {
  const auto not_found = [&](std::string_view why) {
    return absl::NotFoundError(fmt::format("no scene \"{}\" under the scene root: {}", name, why));
  };
  if (name.empty()) return not_found("no name given");
  const std::filesystem::path relative(name);
  if (relative.is_absolute()) return not_found("the name is an absolute path");
  std::error_code error;
  const std::filesystem::path root = std::filesystem::canonical(options_.scene_root, error);
  if (error) return not_found(fmt::format("the root cannot be read ({})", error.message()));
  // Symbolic links are resolved before the check, so none leads outside the root either.
  const std::filesystem::path path = std::filesystem::canonical(root / relative, error);
  if (error) return not_found("no such file");
  const std::filesystem::path inside = path.lexically_relative(root);
  if (inside.empty() || *inside.begin() == "..") return not_found("it is outside the root");
  if (!std::filesystem::is_regular_file(path, error)) return not_found("not a regular file");
  return path;
}

grpc::Status RenderService::check_token(const grpc::ServerContext& context) const {
  if (options_.token.empty()) return grpc::Status::OK;
  const auto& metadata = context.client_metadata();
  const auto it = metadata.find("authorization");
  if (it == metadata.end()) {
    return {grpc::StatusCode::UNAUTHENTICATED, "this server needs a bearer token (--token-file)"};
  }
  if (std::string_view(it->second.data(), it->second.size()) != "Bearer " + options_.token) {
    return {grpc::StatusCode::UNAUTHENTICATED, "the bearer token is not this server's"};
  }
  return grpc::Status::OK;
}

absl::StatusOr<ResolvedSettings> RenderService::resolve(const v1::RenderSettings& settings) const {
  v1::RenderSettings wire;
  {
    std::lock_guard lock(mutex_);
    wire = defaults_;
  }
  if (settings.traversal() != v1::TRAVERSAL_UNSPECIFIED) wire.set_traversal(settings.traversal());
  if (settings.schedule() != v1::SCHEDULE_UNSPECIFIED) wire.set_schedule(settings.schedule());
  if (settings.strategy() != v1::STRATEGY_UNSPECIFIED) wire.set_strategy(settings.strategy());
  if (settings.has_no_overlap()) wire.set_no_overlap(settings.no_overlap());
  if (settings.has_balance()) wire.set_balance(settings.balance());
  absl::StatusOr<scene::Traversal> traversal = wire::from_proto(wire.traversal());
  if (!traversal.ok()) return traversal.status();
  const std::vector<scene::Traversal>& served = options_.traversals;
  if (std::find(served.begin(), served.end(), *traversal) == served.end()) {
    std::vector<std::string_view> names;
    for (scene::Traversal t : served) names.push_back(scene::to_string(t));
    return absl::InvalidArgumentError(fmt::format(
        "traversal {} is not served here: this server serves {} (its --traversal), and its "
        "workers' memory holds only their maps",
        scene::to_string(*traversal), fmt::join(names, ", ")));
  }
  absl::StatusOr<gpu::Schedule> schedule = wire::from_proto(wire.schedule());
  if (!schedule.ok()) return schedule.status();
  absl::StatusOr<worker::Strategy> strategy = wire::from_proto(wire.strategy());
  if (!strategy.ok()) return strategy.status();
  ResolvedSettings out;
  out.request.settings = {*traversal, *schedule};
  out.request.strategy = *strategy;
  out.request.overlap = !wire.no_overlap();
  out.request.balance = !wire.has_balance() || wire.balance();
  out.wire = wire;
  return out;
}

absl::Status RenderService::check_camera(const scene::Camera& camera) const {
  if (camera.width > options_.max_side || camera.height > options_.max_side) {
    return absl::InvalidArgumentError(
        fmt::format("a {}x{} frame is over this server's cap of {} pixels a side", camera.width,
                    camera.height, options_.max_side));
  }
  return scene::validate(camera);
}

absl::StatusOr<CheckedRequest> RenderService::check_request(const v1::Camera& camera,
                                                            const v1::RenderSettings& settings,
                                                            const v1::FrameFormat& format) const {
  const scene::Camera asked = wire::from_proto(camera);
  if (absl::Status valid = check_camera(asked); !valid.ok()) return valid;
  absl::StatusOr<ResolvedSettings> resolved = resolve(settings);
  if (!resolved.ok()) return resolved.status();
  absl::StatusOr<v1::FrameFormat> resolved_format = resolve(format);
  if (!resolved_format.ok()) return resolved_format.status();
  CheckedRequest out{resolved->request, resolved->wire, *std::move(resolved_format)};
  out.request.camera = asked;
  return out;
}

absl::StatusOr<v1::FrameFormat> RenderService::resolve(const v1::FrameFormat& format) const {
  if (!v1::Encoding_IsValid(format.encoding())) {
    return absl::InvalidArgumentError(fmt::format("encoding {} is not PNG, JPEG, RAW_RGBA8 or EXR",
                                                  static_cast<int>(format.encoding())));
  }
  if (!v1::Channel_IsValid(format.channel())) {
    return absl::InvalidArgumentError(fmt::format("channel {} is not COLOR, DEPTH or PRIMID",
                                                  static_cast<int>(format.channel())));
  }
  if (format.jpeg_quality() > 100) {
    return absl::InvalidArgumentError(
        fmt::format("JPEG quality {} is not in 1..100", format.jpeg_quality()));
  }
  v1::FrameFormat out = format;
  if (out.encoding() == v1::ENCODING_UNSPECIFIED) out.set_encoding(v1::ENCODING_PNG);
  if (out.channel() == v1::CHANNEL_UNSPECIFIED) out.set_channel(v1::CHANNEL_COLOR);
  if (out.encoding() == v1::ENCODING_JPEG && out.jpeg_quality() == 0) {
    out.set_jpeg_quality(kDefaultJpegQuality);
  }
  return out;
}

absl::StatusOr<scene::Bounds3d> RenderService::scene_bounds() const {
  std::lock_guard lock(mutex_);
  if (!scene_) return absl::FailedPreconditionError("no scene is open (OpenScene)");
  return scene_->bounds;
}

absl::Status RenderService::wait(grpc::ServerContext& context, std::future<bool>& done,
                                 const std::shared_ptr<std::atomic<bool>>& cancelled) const {
  while (done.wait_for(kPollInterval) != std::future_status::ready) {
    if (context.IsCancelled()) {
      cancelled->store(true);
      return absl::CancelledError("the client left or its deadline passed");
    }
  }
  if (!done.get()) {
    return context.IsCancelled() ? absl::CancelledError("the client left or its deadline passed")
                                 : absl::UnavailableError("the server is shutting down");
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::Frame> RenderService::make_frame(grpc::ServerContext& context,
                                                    const CheckedRequest& asked,
                                                    Clock::time_point received) {
  struct Result {
    absl::StatusOr<ClusterFrameStats> stats = absl::UnknownError("not rendered");
    scene::Frame frame;
    double queue_ms = 0.0;
  };
  auto result = std::make_shared<Result>();
  auto cancelled = std::make_shared<std::atomic<bool>>(false);
  const Clock::time_point submitted = Clock::now();
  std::future<bool> done = queue_.submit(
      // Jobs run inside RenderQueue::run, which returns before the service is destroyed
      // (server/serve.cpp), so the job may update the scene itself: also when its client
      // has gone by the time a plane move ends.
      [this, result, request = asked.request.cast(), submitted](Cluster& cluster) {
        result->queue_ms = milliseconds_since(submitted);
        result->stats = cluster.render(request, result->frame);
        if (result->stats.ok() && (result->stats->planes_moved || result->stats->recovered)) {
          if (absl::StatusOr<SceneSummary> scene = cluster.scene(); scene.ok()) set_scene(*scene);
        }
      },
      cancelled);
  if (absl::Status waited = wait(context, done, cancelled); !waited.ok()) return waited;
  if (!result->stats.ok()) return result->stats.status();

  const Clock::time_point encode_start = Clock::now();
  absl::StatusOr<std::vector<std::uint8_t>> bytes = encode(result->frame, asked.format);
  if (!bytes.ok()) return bytes.status();
  v1::Frame frame;
  *frame.mutable_stats() = frame_stats(*result->stats, scene::primid_digest(result->frame));
  frame.mutable_stats()->set_encode_ms(milliseconds_since(encode_start));
  frame.mutable_stats()->set_queue_ms(result->queue_ms);
  *frame.mutable_camera() = wire::to_proto(asked.request.camera);
  frame.set_width(result->frame.width);
  frame.set_height(result->frame.height);
  frame.set_reduction(asked.request.reduction);
  *frame.mutable_format() = asked.format;
  *frame.mutable_settings() = asked.wire;
  frame.set_data(bytes->data(), bytes->size());
  frame.mutable_stats()->set_server_ms(milliseconds_since(received));
  record(frame.stats());
  return frame;
}

void RenderService::record(const v1::FrameStats& stats) {
  ++frames_served_;
  std::lock_guard lock(mutex_);
  recent_.push_back(stats);
  recent_.back().clear_ranks();  // GetStatus carries the recent frames' totals, not every rank
  while (recent_.size() > kRecentFrames) recent_.pop_front();
}

v1::SceneInfo RenderService::scene_info() const {
  std::lock_guard lock(mutex_);
  v1::SceneInfo info;
  info.set_max_side(options_.max_side);
  for (scene::Traversal t : options_.traversals) info.add_traversals(wire::to_proto(t));
  *info.mutable_defaults() = defaults_;
  if (!scene_) return info;
  info.set_scene(scene_name_);
  info.set_triangles(scene_->triangles);
  *info.mutable_bounds() = wire::to_proto(scene_->bounds);
  for (std::size_t cell = 0; cell < scene_->cells.size(); ++cell) {
    const CellSummary& c = scene_->cells[cell];
    v1::CellInfo* out = info.add_cells();
    out->set_cell(static_cast<std::uint32_t>(cell));
    out->set_rank(static_cast<std::uint32_t>(cell + 1));
    *out->mutable_box() = wire::to_proto(c.box);
    out->set_triangles(c.triangles);
    out->set_gpu_bytes(c.gpu_bytes);
    out->set_bvh_bytes(c.bvh_bytes);
    out->set_bvh_build_ms(c.bvh_build_ms);
    out->set_device(c.device);
    out->set_load_ms(c.load_ms);
    out->add_holders(static_cast<std::uint32_t>(cell + 1));
    for (std::size_t other = 0; other < scene_->cells.size(); ++other) {
      const std::vector<std::uint32_t>& replicas = scene_->cells[other].replicas;
      if (std::find(replicas.begin(), replicas.end(), cell) != replicas.end()) {
        out->add_holders(static_cast<std::uint32_t>(other + 1));
      }
    }
  }
  return info;
}

grpc::Status RenderService::OpenScene(grpc::ServerContext* context,
                                      const v1::OpenSceneRequest* request,
                                      v1::SceneInfo* reply) {
  if (grpc::Status token = check_token(*context); !token.ok()) return token;
  absl::StatusOr<std::filesystem::path> path = resolve_scene(request->scene());
  if (!path.ok()) return to_grpc(path.status());
  // The new defaults are checked before the cluster is asked to load anything.
  absl::StatusOr<ResolvedSettings> defaults = resolve(request->defaults());
  if (!defaults.ok()) return to_grpc(defaults.status());

  auto result = std::make_shared<absl::StatusOr<SceneSummary>>(absl::UnknownError("not opened"));
  auto cancelled = std::make_shared<std::atomic<bool>>(false);
  std::future<bool> done = queue_.submit(
      [result, scene = *path](Cluster& cluster) { *result = cluster.open(scene); }, cancelled);
  if (absl::Status waited = wait(*context, done, cancelled); !waited.ok()) return to_grpc(waited);
  if (!result->ok()) {
    std::lock_guard lock(mutex_);
    // A failed load on the workers leaves no scene open (server/master.h).
    if (result->status().code() == absl::StatusCode::kFailedPrecondition) scene_.reset();
    return to_grpc(result->status());
  }
  set_scene(**result);
  if (request->has_defaults()) {  // a client that only asks for the info changes nothing
    std::lock_guard lock(mutex_);
    defaults_ = defaults->wire;
  }
  spdlog::info("opened {} ({} triangles)", request->scene(), (*result)->triangles);
  *reply = scene_info();
  return grpc::Status::OK;
}

grpc::Status RenderService::RenderFrame(grpc::ServerContext* context,
                                        const v1::RenderFrameRequest* request, v1::Frame* reply) {
  const Clock::time_point received = Clock::now();
  if (grpc::Status token = check_token(*context); !token.ok()) return token;
  absl::StatusOr<CheckedRequest> checked =
      check_request(request->camera(), request->settings(), request->format());
  if (!checked.ok()) return to_grpc(checked.status());
  absl::StatusOr<v1::Frame> frame = make_frame(*context, *checked, received);
  if (!frame.ok()) return to_grpc(frame.status());
  *reply = *std::move(frame);
  reply->set_sequence(++frame_sequence_);
  return grpc::Status::OK;
}

grpc::Status RenderService::Interact(
    grpc::ServerContext* context,
    grpc::ServerReaderWriter<v1::Frame, v1::InteractRequest>* stream) {
  if (grpc::Status token = check_token(*context); !token.ok()) return token;
  const StreamCount count(active_streams_);
  CameraUpdates<InteractUpdate> updates(
      *context, *stream,
      [this](const v1::InteractRequest& request,
             Clock::time_point received) -> absl::StatusOr<InteractUpdate> {
        absl::StatusOr<CheckedRequest> checked =
            check_request(request.camera(), request.settings(), request.format());
        if (!checked.ok()) return checked.status();
        absl::StatusOr<InteractionOptions> interaction = interaction_options(request);
        if (!interaction.ok()) return interaction.status();
        return InteractUpdate{request.camera_id(), *std::move(checked), *interaction, received};
      });
  ReductionGovernor governor{InteractionOptions{}};
  std::uint64_t sequence = 0;
  // An update rendered reduced: its full frame is owed once the camera has rested (or the
  // client has sent its last update).
  std::optional<InteractUpdate> owed;
  for (;;) {
    const Clock::time_point until =
        owed ? owed->received + owed->interaction.rest : Clock::now() + kPollInterval;
    CameraUpdates<InteractUpdate>::Event event = updates.wait_until(until);
    if (!event.refused.ok()) return to_grpc(event.refused);
    InteractUpdate next;
    if (event.update) {
      next = *std::move(event.update);
      owed.reset();
      governor.set_options(next.interaction);
      const scene::Camera& camera = next.checked.request.camera;
      next.checked.request.reduction = governor.next(std::uint64_t{camera.width} * camera.height);
    } else if (owed && (event.reads_done || Clock::now() >= until)) {
      next = *std::exchange(owed, std::nullopt);
      next.checked.request.reduction = 1.0;
    } else if (event.reads_done || context->IsCancelled()) {
      return grpc::Status::OK;
    } else {
      continue;
    }
    const Clock::time_point started = Clock::now();
    absl::StatusOr<v1::Frame> frame = make_frame(*context, next.checked, next.received);
    if (!frame.ok()) {
      return frame.status().code() == absl::StatusCode::kCancelled ? grpc::Status::OK
                                                                   : to_grpc(frame.status());
    }
    if (next.checked.request.reduction > 1.0) owed = next;
    frame->set_sequence(++sequence);
    frame->set_camera_id(next.camera_id);
    if (!stream->Write(*frame)) return grpc::Status::OK;  // the client left
    // The frame's whole cost to this stream (waiting behind other clients' frames, the
    // cluster, encoding, the write): what the client's frame rate is made of.
    governor.observe(std::uint64_t{frame->width()} * frame->height(), milliseconds_since(started));
  }
}

grpc::Status RenderService::RenderPath(grpc::ServerContext* context,
                                       const v1::RenderPathRequest* request,
                                       grpc::ServerWriter<v1::PathFrame>* writer) {
  const Clock::time_point received = Clock::now();
  if (grpc::Status token = check_token(*context); !token.ok()) return token;
  const StreamCount count(active_streams_);
  absl::StatusOr<ResolvedSettings> settings = resolve(request->settings());
  if (!settings.ok()) return to_grpc(settings.status());
  absl::StatusOr<v1::FrameFormat> format = resolve(request->format());
  if (!format.ok()) return to_grpc(format.status());

  std::vector<scene::Camera> cameras;
  if (request->has_orbit()) {
    absl::StatusOr<scene::Bounds3d> bounds = scene_bounds();
    if (!bounds.ok()) return to_grpc(bounds.status());
    const v1::Orbit& orbit = request->orbit();
    std::vector<std::uint32_t> views(orbit.views().begin(), orbit.views().end());
    if (views.empty()) {
      for (int k = 0; k < scene::kOrbitViews; ++k) views.push_back(static_cast<std::uint32_t>(k));
    }
    for (std::uint32_t k : views) {
      if (k >= scene::kOrbitViews) {
        return {grpc::StatusCode::INVALID_ARGUMENT,
                fmt::format("orbit view {} is not in 0..{}", k, scene::kOrbitViews - 1)};
      }
      cameras.push_back(
          scene::orbit_camera(*bounds, static_cast<int>(k), orbit.width(), orbit.height()));
    }
  } else if (request->has_cameras()) {
    for (const v1::Camera& camera : request->cameras().cameras()) {
      cameras.push_back(wire::from_proto(camera));
    }
  } else {
    return {grpc::StatusCode::INVALID_ARGUMENT, "the path has neither cameras nor an orbit"};
  }
  if (cameras.empty()) return {grpc::StatusCode::INVALID_ARGUMENT, "the path has no cameras"};
  if (cameras.size() > options_.max_path_cameras) {
    return {grpc::StatusCode::INVALID_ARGUMENT,
            fmt::format("a path of {} cameras is over the cap of {}", cameras.size(),
                        options_.max_path_cameras)};
  }
  // Every camera is checked before the first frame, so a bad path renders nothing.
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    if (absl::Status valid = check_camera(cameras[i]); !valid.ok()) {
      return {grpc::StatusCode::INVALID_ARGUMENT,
              fmt::format("camera {}: {}", i, std::string(valid.message()))};
    }
  }
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    CheckedRequest asked{settings->request, settings->wire, *format};
    asked.request.camera = cameras[i];
    absl::StatusOr<v1::Frame> frame = make_frame(*context, asked, i == 0 ? received : Clock::now());
    if (!frame.ok()) return to_grpc(frame.status());
    v1::PathFrame out;
    out.set_index(static_cast<std::uint32_t>(i));
    out.set_count(static_cast<std::uint32_t>(cameras.size()));
    frame->set_sequence(i + 1);
    *out.mutable_frame() = *std::move(frame);
    if (!writer->Write(out)) return {grpc::StatusCode::CANCELLED, "the client left"};
  }
  return grpc::Status::OK;
}

grpc::Status RenderService::GetStatus(grpc::ServerContext* context,
                                      const v1::GetStatusRequest* /*request*/,
                                      v1::ServerStatus* reply) {
  if (grpc::Status token = check_token(*context); !token.ok()) return token;
  reply->set_ranks(world_size_);
  reply->set_frames_served(frames_served_);
  reply->set_active_streams(active_streams_);
  reply->set_resident_bytes(resident_bytes());
  reply->set_max_side(options_.max_side);
  std::lock_guard lock(mutex_);
  if (scene_) {
    reply->set_scene(scene_name_);
    for (std::size_t cell = 0; cell < scene_->cells.size(); ++cell) {
      v1::WorkerStatus* w = reply->add_workers();
      w->set_rank(scene_->cells[cell].rank);
      w->set_device(scene_->cells[cell].device);
      w->set_gpu_bytes(scene_->cells[cell].gpu_bytes);
      w->set_bvh_bytes(scene_->cells[cell].bvh_bytes);
      w->set_triangles(scene_->cells[cell].triangles);
      for (std::uint32_t replica : scene_->cells[cell].replicas) w->add_replicas(replica);
      w->set_replica_bytes(scene_->cells[cell].replica_bytes);
    }
  }
  if (health_) {
    const ClusterHealth health = health_();
    for (const RankHealth& h : health.ranks) {
      v1::RankHealth* r = reply->add_rank_health();
      r->set_rank(h.rank);
      r->set_state(h.state == RankState::kOk     ? v1::RankHealth::OK
                   : h.state == RankState::kLate ? v1::RankHealth::LATE
                                                 : v1::RankHealth::LOST);
      r->set_cell(h.cell);
      r->set_detail(h.detail);
    }
    reply->set_serving(health.serving);
    reply->set_problem(health.problem);
  }
  std::vector<double> cluster_ms;
  for (const v1::FrameStats& stats : recent_) {
    *reply->add_recent() = stats;
    cluster_ms.push_back(stats.cluster_ms());
  }
  reply->set_recent_cluster_ms_p50(percentile(cluster_ms, 0.50));
  reply->set_recent_cluster_ms_p95(percentile(cluster_ms, 0.95));
  return grpc::Status::OK;
}

}  // namespace shardcast::server
