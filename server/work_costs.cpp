#include "server/work_costs.h"

#include <fmt/format.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

namespace shardcast::server {

absl::Status write_work_costs(const std::filesystem::path& path, const worker::WorkCosts& costs) {
  nlohmann::json per = nlohmann::json::object();
  for (std::size_t k = 0; k < worker::kWorkTerms; ++k) {
    per[worker::kWorkTermNames[k]] = costs.ms_per[k];
  }
  const nlohmann::json json = {{"ms_per_frame", costs.ms_per_frame}, {"ms_per", per}};
  std::ofstream out(path);
  out << json.dump(2) << "\n";
  if (!out) {
    return absl::UnavailableError(fmt::format("cannot write the work costs to {}", path.string()));
  }
  return absl::OkStatus();
}

absl::StatusOr<worker::WorkCosts> read_work_costs(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(fmt::format("cannot read the work costs {}", path.string()));
  const nlohmann::json json = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  const auto bad = [&](const std::string& what) {
    return absl::InvalidArgumentError(fmt::format("work costs {}: {}", path.string(), what));
  };
  if (!json.is_object()) return bad("not a JSON object");
  const auto figure = [&](const nlohmann::json& j, const std::string& name,
                          double& out) -> absl::Status {
    if (!j.contains(name) || !j[name].is_number())
      return bad(fmt::format("no figure \"{}\"", name));
    out = j[name].get<double>();
    if (!std::isfinite(out) || out < 0.0) {
      return bad(fmt::format("\"{}\" is {}, not a finite cost of at least 0", name, out));
    }
    return absl::OkStatus();
  };
  worker::WorkCosts costs;
  if (absl::Status s = figure(json, "ms_per_frame", costs.ms_per_frame); !s.ok()) return s;
  if (!json.contains("ms_per") || !json["ms_per"].is_object()) return bad("no object \"ms_per\"");
  for (std::size_t k = 0; k < worker::kWorkTerms; ++k) {
    if (absl::Status s = figure(json["ms_per"], worker::kWorkTermNames[k], costs.ms_per[k]);
        !s.ok()) {
      return s;
    }
  }
  return costs;
}

}  // namespace shardcast::server
