#pragma once
// Camera paths for `shardcast path`: a JSON file
//   {"cameras": [{"eye": [x, y, z], "target": [x, y, z], "up": [x, y, z], "fov_y_deg": 45,
//                 "width": 256, "height": 256}, ...]}        (or the bare array; up and fov
//                                                             optional, as in the conventions)
// or a CSV file with the header
//   eye_x,eye_y,eye_z,target_x,target_y,target_z,up_x,up_y,up_z,fov_y_deg,width,height
// Each camera is validated per the conventions; INVALID_ARGUMENT names the file, the camera and
// the problem, NOT_FOUND a file that cannot be opened.

#include <filesystem>
#include <vector>

#include "absl/status/statusor.h"
#include "scene/camera.h"

namespace shardcast::client {

absl::StatusOr<std::vector<scene::Camera>> read_camera_path(const std::filesystem::path& path);

// The standard orbit's view 0 turned `degrees` about the vertical axis through the box's
// centre: the benchmarks' moving camera, a new view for every fraction of a degree.
scene::Camera turned_camera(const scene::Bounds3d& box, double degrees, std::uint32_t width,
                            std::uint32_t height);

}  // namespace shardcast::client
