#pragma once
// The results report (docs/results/): the thesis's chapter 4 experiments, measured through the
// client on localhost clusters, written as CSV tables, a markdown report and matplotlib plots.
//
// What runs (see report.cpp's plan):
//  - per worker count: each scene that fits its workers under the budget, the base settings
//    (eacd, single pass, ray passing, overlap: the thesis's experiments are of its grid
//    traversals) over the orbit at the sweep size; at the largest
//    worker count also at every size (frame time against angle);
//  - on the primary scene, per worker count: sort-last and overlap off; at the largest count:
//    every traversal and the multi-pass schedule;
//  - speed against error on the primary scene: traversal, grid density (clusters of their
//    own), resolution and JPEG quality; re-basing on and off on the far bunny.
// A view's time is the best of `repeats` frames; errors are against the float64 reference.

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace shardcast::bench {

struct ReportOptions {
  bool quick = false;  // small scenes and sizes, few views: checks the pipeline, not speed
  std::filesystem::path out = "docs/results";     // report.md, *.csv, *.png
  std::filesystem::path work = "out/bench";       // generated scenes and cluster logs
  std::filesystem::path shared_scenes;            // ../shared/scenes (the far bunny)
  int repeats = 10;
  std::vector<std::uint32_t> workers;             // default: 1..4 (quick: 1, 2)
  std::string command;                            // the command line, for the report
  bool plots = true;                              // run plot_report.py
};

absl::Status write_report(const ReportOptions& options);

}  // namespace shardcast::bench
