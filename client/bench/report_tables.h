#pragma once
// The report's outputs (shardcast-bench report): the CSV tables behind the plots and the
// markdown report, from what client/bench/report.cpp measured. Errors name the file.

#include <filesystem>

#include "absl/status/status.h"
#include "client/bench/report_results.h"

namespace shardcast::bench {

// plan.csv, scenes.csv, frames.csv, ranks.csv and speed_vs_error.csv in `dir`.
absl::Status write_tables(const std::filesystem::path& dir, const Results& results);
// report.md in `dir`: the machine, then one section per experiment of the thesis's chapter 4.
absl::Status write_markdown(const std::filesystem::path& dir, const Results& results);

}  // namespace shardcast::bench
