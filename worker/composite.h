#pragma once
// The master's side of a cluster frame: the frame assembled from every worker's finished pixels
// (a part per worker, over all the cells it cast). Ray passing: each pixel comes from at most
// one part (a second one is an error, naming both); sort-last: each pixel keeps its nearest
// (t, primid) over the parts, the order one worker's cast uses, so the frame is the same as one
// worker's.

#include <span>

#include "absl/status/status.h"
#include "scene/frame.h"
#include "worker/messages.h"

namespace shardcast::worker {

// `parts[k]` is worker k's FinishedPixels; `frame` gets the camera's size and every pixel.
absl::Status composite(Strategy strategy, std::span<const FinishedPixels> parts,
                       std::uint32_t width, std::uint32_t height, scene::Frame& frame);

}  // namespace shardcast::worker
