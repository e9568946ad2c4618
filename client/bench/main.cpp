// shardcast-bench: the project's benchmarks through the client.
//   shardcast-bench report [--quick] [--out docs/results] [--repeats N] [--workers 1,2,3,4]
// writes the results report (client/bench/report.h): report.md, its CSV tables and PNG plots.
//   shardcast-bench scale [--validate] [--scene FILE[=COARSE]]... [--workers 1,2,...,256]
// the cost model past one machine (client/bench/scale_command.h): calibrated on measured runs,
// validated against others, predicted to 256 workers (docs/scale).
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <string>

#include "client/bench/report.h"
#include "client/bench/scale_command.h"
#include "scene/cli/camera_flags.h"

int main(int argc, char** argv) {
  CLI::App app{"shardcast-bench: benchmarks of a localhost cluster, through the client"};
  app.require_subcommand(1);
  shardcast::bench::ReportOptions report;
  report.shared_scenes = SHARDCAST_SHARED_SCENES_DIR;
  auto* report_cmd = app.add_subcommand(
      "report", "the results report: markdown, CSV tables and plots (docs/results)");
  report_cmd->add_flag("--quick", report.quick,
                       "small scenes and sizes, 4 views: checks the pipeline in minutes");
  report_cmd->add_option("--out", report.out, "where report.md, the tables and plots go")
      ->capture_default_str();
  report_cmd->add_option("--work", report.work, "generated scenes and cluster logs")
      ->capture_default_str();
  report_cmd->add_option("--shared-scenes", report.shared_scenes,
                         "shared/scenes (its hard/bunny_far_double.ply)")
      ->capture_default_str();
  report_cmd->add_option("--repeats", report.repeats, "frames per view; the best is kept")
      ->capture_default_str()
      ->check(CLI::Range(1, 100));
  report_cmd->add_option("--workers", report.workers, "worker counts (default 1,2,3,4; quick 1,2)")
      ->delimiter(',')
      ->check(CLI::Range(1u, 64u));
  report_cmd->add_flag("!--no-plots", report.plots, "skip the matplotlib plots");

  shardcast::bench::ScaleOptions scale;
  auto* scale_cmd = app.add_subcommand(
      "scale", "the cost model to 256 workers: calibrate, validate, predict (docs/scale)");
  scale_cmd->add_option("--scene", scale.scenes,
                        "a scene to predict; BIG.ply=COARSE.ply takes the hits from COARSE, the "
                        "same surface tessellated coarser (repeatable)");
  scale_cmd->add_option("--workers", scale.workers, "worker counts to predict")
      ->delimiter(',')
      ->check(CLI::Range(1u, 4096u))
      ->capture_default_str();
  scale_cmd->add_option("--sizes", scale.sizes, "frame sides to predict (square frames)")
      ->delimiter(',')
      ->check(CLI::Range(8u, 4096u))
      ->capture_default_str();
  scale_cmd->add_option("--view-step", scale.view_step, "predict every K-th orbit view")
      ->check(CLI::Range(1u, 36u))
      ->capture_default_str();
  scale_cmd->add_option("--network", scale.networks, "network presets: 25gbe, ib100")
      ->delimiter(',')
      ->check(CLI::IsMember({"25gbe", "ib100"}))
      ->capture_default_str();
  scale_cmd->add_option("--latency-us", scale.latency_us, "a custom network's latency")
      ->check(CLI::Range(0.0, 1e6));
  auto* bandwidth = scale_cmd
      ->add_option("--bandwidth-gbps", scale.bandwidth_gbps, "a custom network's bandwidth")
      ->check(CLI::Range(1e-3, 1e4));
  scale_cmd->get_option("--latency-us")->needs(bandwidth);
  bandwidth->needs(scale_cmd->get_option("--latency-us"));
  scale_cmd->add_option("--message-us", scale.message_us,
                        "a custom network's cost of each further message of an exchange")
      ->check(CLI::Range(0.0, 1e6))
      ->capture_default_str();
  scale_cmd->add_option("--replicas", scale.replicas,
                        "replicas per worker (chained, worker::plan_replicas), the rays split "
                        "by the master's balance planner")
      ->check(CLI::Range(0u, 255u));
  std::string scale_memory;
  scale_cmd->add_option("--worker-memory", scale_memory,
                        "replicas within this GPU budget per worker (B, KiB, MiB, GiB)")
      ->excludes("--replicas");
  scale_cmd->add_flag("--validate", scale.validate,
                      "compare with measured runs at --validate-workers (the odd orbit views)");
  scale_cmd->add_option("--calibration-scene", scale.calibration_scenes,
                        "scenes the per-ray costs are measured on (repeatable; the first is "
                        "validated on)")
      ->capture_default_str();
  scale_cmd->add_option("--server", scale.server,
                        "the measured runs' shardcast-server (default: the one built beside)");
  scale_cmd->add_option("--worker", scale.worker,
                        "the measured runs' shardcast-worker (default: the one built beside)");
  scale_cmd->add_option("--calibration-sizes", scale.calibration_sizes,
                        "the calibration runs' frame sides")
      ->delimiter(',')
      ->check(CLI::Range(16u, 2048u))
      ->capture_default_str();
  scale_cmd->add_option("--validation-size", scale.validation_size,
                        "the validation runs' frame side")
      ->check(CLI::Range(16u, 2048u))
      ->capture_default_str();
  scale_cmd->add_option("--calibrate-workers", scale.calibrate_workers,
                        "worker counts fitted on (their even orbit views)")
      ->delimiter(',')
      ->check(CLI::Range(1u, 16u))
      ->capture_default_str();
  scale_cmd->add_option("--validate-workers", scale.validate_workers,
                        "worker counts validated on (their odd orbit views)")
      ->delimiter(',')
      ->check(CLI::Range(1u, 16u))
      ->capture_default_str();
  scale_cmd->add_option("--validate-cameras", scale.validate_cameras,
                        "validate on the views of this cameras file (each at its own size) in "
                        "place of the orbit's odd views")
      ->check(CLI::ExistingFile);
  scale_cmd->add_option("--validate-scene", scale.validate_scene,
                        "the scene validated on (FILE or BIG=COARSE; default: the calibration "
                        "scene); its runs are kept as WORK/measured/STEM_SIZE_wN.jsonl");
  scale_cmd->add_flag("--remeasure", scale.remeasure, "run the clusters again, not the kept runs");
  scale_cmd->add_option("--out", scale.out, "tables and plots")->capture_default_str();
  scale_cmd->add_option("--work", scale.work, "measured runs and their logs")->capture_default_str();
  scale_cmd->add_flag("!--no-plots", scale.plots, "skip the matplotlib plots");
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  std::string command = "shardcast-bench";
  for (int i = 1; i < argc; ++i) command += fmt::format(" {}", argv[i]);
  if (scale_cmd->parsed()) {
    scale.command = command;
    if (!scale_memory.empty()) {
      const std::optional<std::uint64_t> bytes = shardcast::cli::parse_bytes(scale_memory);
      if (!bytes) {
        fmt::print(stderr, "shardcast-bench: --worker-memory \"{}\" is not a size (e.g. 256MiB)\n",
                   scale_memory);
        return 2;
      }
      scale.worker_memory = *bytes;
    }
    if (absl::Status s = shardcast::bench::run_scale(scale); !s.ok()) {
      fmt::print(stderr, "shardcast-bench: {}\n", s.ToString());
      return 1;
    }
    return 0;
  }
  report.command = command;
  if (absl::Status s = shardcast::bench::write_report(report); !s.ok()) {
    fmt::print(stderr, "shardcast-bench: {}\n", s.ToString());
    return 1;
  }
  fmt::print("report written to {}\n", (report.out / "report.md").string());
  return 0;
}
