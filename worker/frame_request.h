#pragma once
// What a frame is asked to be, as one value from where it enters (a service request, the
// batch's flags) through the cluster, the master and the workers' frame command to each cell's
// casts. It is checked once, where it enters: the camera by the conventions (scene::validate),
// its size by the service's limits or the batch's flags. Inside, it is taken as valid.

#include "gpu/frame_settings.h"
#include "scene/camera.h"
#include "worker/strategy.h"

namespace shardcast::worker {

struct FrameRequest {
  scene::Camera camera;         // its width and height are the frame's
  gpu::FrameSettings settings;  // the kernels' traversal and schedule
  Strategy strategy = Strategy::kRayPassing;
  bool overlap = true;  // a round cast in bands of rows, each routed while the next casts
  bool balance = true;  // each cell's rays split among the workers that hold it
  // A ray passed between two cells that one worker casts it in goes on in the same round,
  // without the exchange (worker/worker_rank.cpp); off, it waits for the round's end as a ray
  // passed to another worker does. The frame is the same either way.
  bool continue_locally = true;
  // The frame cast at the camera's sides divided by this (scene::reduced_camera), while a
  // camera moves; 1: the full frame. A cluster casts only requests at 1 (cast()).
  double reduction = 1.0;
  // The kernels count each ray's walk (steps, leaves or listed cells, triangle tests) into its
  // colour, for the frame's counted work (RoundWork): the digests are unchanged, the colours
  // are counts. Single-pass only.
  bool count_work = false;

  // The request as the cluster casts it: the camera reduced, at a reduction of 1.
  FrameRequest cast() const {
    FrameRequest out = *this;
    if (reduction > 1.0) out.camera = scene::reduced_camera(camera, reduction);
    out.reduction = 1.0;
    return out;
  }
};

}  // namespace shardcast::worker
