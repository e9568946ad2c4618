#pragma once
// `shardcast-bench scale`: the cost model of client/bench/scale_model.h, calibrated on measured
// runs of this machine's cluster, checked against others, and run for 1 to 256 workers.
//
//   1. calibration: batch runs (`shardcast-server --batch --orbit --json --balance off`) of the
//      calibration scene at `calibrate_workers`; the even orbit views fit the per-piece costs;
//   2. --validate: runs at `validate_workers`; the odd views (never fitted), or the views of a
//      cameras file (--validate-cameras), are predicted and compared: the hottest rank's CPU
//      ms, rounds and ray-id bytes (validation.csv / .md);
//   3. the prediction for every scene at `workers` (docs/scale: predictions.csv, scale.md's
//      tables, the plots of scale_plot.py).
// Measured runs are kept under `work`/measured as the server's JSON lines and reused unless
// --remeasure.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace shardcast::bench {

struct ScaleOptions {
  // Scenes to predict; "BIG.ply=COARSE.ply" takes the BSP and triangle counts from BIG and the
  // hits from COARSE, the same surface tessellated coarser (a mesh whose BVH fits here).
  std::vector<std::string> scenes;
  std::vector<std::uint32_t> workers = {1, 2, 4, 8, 16, 32, 64, 128, 256};
  std::vector<std::uint32_t> sizes = {256};
  std::uint32_t view_step = 4;  // predict every view_step-th orbit view
  std::vector<std::string> networks = {"25gbe", "ib100"};
  double latency_us = -1.0;      // with bandwidth_gbps: a network of one's own ("custom")
  double bandwidth_gbps = -1.0;
  double message_us = 1.0;
  std::uint32_t replicas = 0;    // per worker, chained (worker::plan_replicas)
  std::uint64_t worker_memory = 0;  // or replicas within this budget per worker (bytes)

  bool validate = false;
  // Scenes the per-ray costs are fitted on (their even orbit views); the first is validated on.
  std::vector<std::filesystem::path> calibration_scenes = {"out/scenes/bunny_sub4.ply"};
  std::vector<std::uint32_t> calibration_sizes = {128, 256};  // two: fixed costs from per-ray ones
  std::uint32_t validation_size = 256;
  std::vector<std::uint32_t> calibrate_workers = {1, 2};
  std::vector<std::uint32_t> validate_workers = {1, 2, 3, 4, 6, 8};
  // The scene validated on (a spec as in `scenes`); empty: the calibration scene.
  std::string validate_scene;
  // Validate on the views of this cameras file (shared/conventions.md; each at its own size) in
  // place of the orbit's odd views; empty: the orbit's.
  std::filesystem::path validate_cameras;
  bool remeasure = false;
  // The measured runs' programs; empty: those built beside shardcast-bench.
  std::filesystem::path server;
  std::filesystem::path worker;

  std::filesystem::path out = "docs/scale";
  std::filesystem::path work = "out/scale";
  bool plots = true;
  std::string command;  // for the tables' notes
};

absl::Status run_scale(const ScaleOptions& options);

}  // namespace shardcast::bench
