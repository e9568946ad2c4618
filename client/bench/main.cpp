// shardcast-bench: the project's benchmarks through the client.
//   shardcast-bench report [--quick] [--out docs/results] [--repeats N] [--workers 1,2,3,4]
// writes the results report (client/bench/report.h): report.md, its CSV tables and PNG plots.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <string>

#include "client/bench/report.h"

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
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }
  std::string command = "shardcast-bench";
  for (int i = 1; i < argc; ++i) command += fmt::format(" {}", argv[i]);
  report.command = command;
  if (absl::Status s = shardcast::bench::write_report(report); !s.ok()) {
    fmt::print(stderr, "shardcast-bench: {}\n", s.ToString());
    return 1;
  }
  fmt::print("report written to {}\n", (report.out / "report.md").string());
  return 0;
}
