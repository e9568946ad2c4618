#pragma once
// One GPU renderer for a whole test binary: a context costs ~75 ms and each kernel's JIT
// ~120 ms on llvmpipe, so every test of the binary shares them.

#include <gtest/gtest.h>

#include <cstdlib>
#include <memory>

#include "gpu/renderer.h"

namespace shardcast::testing {

inline gpu::Renderer& shared_renderer() {
  static const std::unique_ptr<gpu::Renderer> instance = [] {
    absl::StatusOr<std::unique_ptr<gpu::Renderer>> created = gpu::Renderer::create();
    if (!created.ok()) {
      ADD_FAILURE() << created.status();
      std::abort();
    }
    return *std::move(created);
  }();
  return *instance;
}

}  // namespace shardcast::testing
