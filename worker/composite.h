#pragma once
// The master's side of a cluster frame: the frame assembled from every cell's finished pixels.
// Ray passing: each pixel comes from at most one cell (a second one is an error, naming both);
// sort-last: each pixel keeps its nearest (t, primid) over the cells, the order one worker's
// cast uses, so the frame is the same as one worker's.

#include <span>

#include "absl/status/status.h"
#include "scene/frame.h"
#include "worker/messages.h"

namespace shardcast::worker {

// `cells[c]` is cell c's FinishedPixels; `frame` gets the camera's size and every pixel.
absl::Status composite(Strategy strategy, std::span<const FinishedPixels> cells,
                       std::uint32_t width, std::uint32_t height, scene::Frame& frame);

}  // namespace shardcast::worker
