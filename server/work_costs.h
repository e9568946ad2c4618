#pragma once
// The batch's counted-work costs as a file (--fit-work-costs writes it, --work-costs reads
// it): one JSON object, {"ms_per_frame": X, "ms_per": {"ray": X, "step": X, ...}}, the terms
// named as worker::kWorkTermNames names them.

#include <filesystem>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "worker/counted_work.h"

namespace shardcast::server {

absl::Status write_work_costs(const std::filesystem::path& path, const worker::WorkCosts& costs);
// INVALID_ARGUMENT naming the file and the figure that is missing, negative or not finite;
// NOT_FOUND for a file that cannot be read.
absl::StatusOr<worker::WorkCosts> read_work_costs(const std::filesystem::path& path);

}  // namespace shardcast::server
