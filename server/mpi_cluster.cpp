#include "server/mpi_cluster.h"

#include <mpi.h>

#include <fmt/format.h>

namespace shardcast::server {

MpiCluster::MpiCluster(ClusterOptions options) : options_(std::move(options)) {}

MpiCluster::~MpiCluster() { shutdown(); }

void MpiCluster::shutdown() {
  if (master_) {
    master_->shutdown();
    master_.reset();
  } else if (!started_) {
    Master::dismiss_workers();
  }
  started_ = true;
}

std::uint32_t MpiCluster::world_size() const {
  int size = 0;
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  return static_cast<std::uint32_t>(size);
}

SceneSummary MpiCluster::summary() const {
  SceneSummary out;
  out.path = master_->scene_path();
  out.triangles = master_->triangle_count();
  out.bounds = master_->tree().root_box;
  for (std::size_t cell = 0; cell < master_->worker_reports().size(); ++cell) {
    const worker::WorkerReport& r = master_->worker_reports()[cell];
    CellSummary summary;
    // Its own leaves tile its cell of the BSP.
    for (const worker::CellUpload& own : r.own) summary.box.extend(master_->tree().cells[own.cell]);
    summary.rank = static_cast<std::uint32_t>(master_->rank_of(static_cast<std::uint32_t>(cell)));
    summary.triangles = r.triangles;
    summary.gpu_bytes = r.gpu_bytes;
    summary.bvh_bytes = r.bvh_bytes;
    summary.bvh_build_ms = r.bvh_build_ms;
    summary.device = r.device;
    summary.load_ms = r.load_ms;
    for (const worker::CellUpload& replica : r.replicas) {
      summary.replicas.push_back(replica.cell);
      summary.replica_bytes += replica.gpu_bytes;
    }
    out.cells.push_back(std::move(summary));
  }
  return out;
}

absl::StatusOr<SceneSummary> MpiCluster::scene() const {
  if (!master_ || !master_->scene_open()) return absl::FailedPreconditionError("no scene is open");
  return summary();
}

absl::StatusOr<SceneSummary> MpiCluster::open(const std::filesystem::path& scene) {
  ClusterOptions options = options_;
  options.scene = scene;
  if (!master_) {
    if (started_) return absl::UnavailableError("the cluster did not start, or has shut down");
    started_ = true;
    absl::StatusOr<std::unique_ptr<Master>> master = Master::start(options);
    if (!master.ok()) return master.status();
    master_ = *std::move(master);
    master_->on_health_change([this](const ClusterHealth& h) { keep_health(h); });
    return summary();
  }
  if (master_->scene_open() &&
      std::filesystem::path(master_->scene_path()) == std::filesystem::absolute(scene)) {
    return summary();
  }
  if (absl::Status opened = master_->open(options); !opened.ok()) return opened;
  return summary();
}

absl::StatusOr<ClusterFrameStats> MpiCluster::render(const worker::FrameRequest& request,
                                                     scene::Frame& frame) {
  if (!master_) return absl::FailedPreconditionError("no scene is open");
  return master_->render(request, frame);
}

void MpiCluster::idle() {
  if (master_) master_->heartbeat();
}

ClusterHealth MpiCluster::health() const {
  std::lock_guard lock(health_mutex_);
  return health_;
}

void MpiCluster::on_health_change(std::function<void(const ClusterHealth&)> listener) {
  std::lock_guard lock(health_mutex_);
  listener_ = std::move(listener);
}

void MpiCluster::keep_health(const ClusterHealth& health) {
  std::function<void(const ClusterHealth&)> listener;
  {
    std::lock_guard lock(health_mutex_);
    health_ = health;
    listener = listener_;
  }
  if (listener) listener(health);
}

}  // namespace shardcast::server
