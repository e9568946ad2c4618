#pragma once
// The shared scenes (../shared/scenes, SHARDCAST_SCENES_DIR) as the tests read them.

#include <gtest/gtest.h>

#include <filesystem>
#include <utility>

#include "scene/mesh.h"
#include "scene/ply.h"

namespace shardcast::testing {

inline const std::filesystem::path kScenesDir = SHARDCAST_SCENES_DIR;

// The PLY at `path` (relative to kScenesDir, or absolute). A file that does not read fails the
// test that asked for it, which goes on with an empty mesh.
inline scene::Mesh load_scene(const std::filesystem::path& path) {
  absl::StatusOr<scene::Mesh> mesh = scene::read_ply(kScenesDir / path);
  EXPECT_TRUE(mesh.ok()) << mesh.status();
  return mesh.ok() ? *std::move(mesh) : scene::Mesh();
}

}  // namespace shardcast::testing
