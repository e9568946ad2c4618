#pragma once
// Private to shardcast-bench's report (client/bench/report.cpp measures, report_tables.cpp
// writes): what the report plans to run and what it measured.

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "scene/mesh.h"
#include "shardcast/v1/shardcast.pb.h"

namespace shardcast::bench {

namespace v1 = shardcast::v1;

struct SceneSpec {
  std::string name;        // the file is NAME.ply under the scene root
  std::string stands_for;  // what of the thesis it stands in for
  int thesis_workers = 0;  // the fewest GPUs the thesis needed (0: not in the thesis)
  std::function<absl::StatusOr<scene::Mesh>()> make;
};

// A settings combination; `label` names it in tables ("eacd single passing overlap").
struct Variant {
  std::string label;
  v1::RenderSettings settings;
};

struct Plan {
  std::vector<SceneSpec> scenes;
  std::string primary;                 // variants and speed against error
  std::vector<std::uint32_t> sizes;    // frame time against angle, at the most workers
  std::uint32_t sweep_size = 512;      // speedup, variants, knobs
  std::vector<std::uint32_t> workers;
  std::vector<std::uint32_t> views;        // timed
  std::vector<std::uint32_t> error_views;  // compared with the reference
  std::vector<double> densities;           // besides the default 2
  std::vector<int> jpeg_qualities;
  std::vector<double> reductions;          // an interactive stream's, while the camera moves
  int repeats = 10;
  // A cluster that has not loaded its scene by then is an error carrying the server's log. The
  // quick run's scenes load in seconds even under the sanitizers, so it gives up well before a
  // test's own timeout would kill it with no log.
  std::chrono::seconds load_timeout{600};
};

// One view's best frame of the repeats.
struct ViewTiming {
  std::string scene;
  std::uint32_t workers = 0;
  std::uint32_t size = 0;
  std::string variant;
  std::string cluster = "default";  // the cluster's flags (the orbits run on default ones)
  std::uint32_t view = 0;
  double roundtrip_ms = 0.0;  // the client's: request sent to frame received
  v1::FrameStats stats;       // of the frame with the least cluster time
};

struct SceneFit {
  std::string scene;
  std::uint64_t triangles = 0;
  std::uint64_t vertices = 0;
  std::uint32_t fewest_workers = 0;                 // under kWorkerBudget (the planner's)
  std::map<std::uint32_t, std::uint64_t> max_gpu_bytes;  // by worker count; absent: did not fit
  std::map<std::uint32_t, double> load_ms;               // slowest worker's load
  // At the most workers: the replicas the budget left room for, and their bytes.
  std::uint32_t replicas = 0;
  std::uint64_t replica_bytes = 0;
};

struct ErrorRow {
  std::string knob;
  std::string value;
  double frame_ms = 0.0;     // median over the views of the best cluster (or client) time
  double primid_mismatch = -1.0;  // fraction of pixels; < 0: not applicable
  double holes = -1.0;            // pixels where the reference hits and this misses, per frame
  double z_p99 = -1.0;            // relative
  double psnr_db = 0.0;           // sRGB8 against the reference's
  std::string note;
};

// Everything a run measured, and what the tables need to present it.
struct Results {
  Plan plan;
  Variant base;        // the settings every table is measured with (report.cpp)
  bool quick = false;
  std::string command;  // the command line that made the report
  std::string device;   // the workers' GL renderer
  std::vector<SceneFit> fits;
  std::vector<ViewTiming> timings;
  std::vector<ErrorRow> errors;

  const SceneSpec& spec_of(const std::string& name) const;
  // The timed views of one scene, worker count, size and settings, and their median.
  std::vector<const ViewTiming*> timings_of(const std::string& scene, std::uint32_t workers,
                                            std::uint32_t size, const std::string& variant) const;
  double median_cluster_ms(const std::string& scene, std::uint32_t workers, std::uint32_t size,
                           const std::string& variant) const;
};

}  // namespace shardcast::bench
