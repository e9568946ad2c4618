#pragma once
// A headless OpenGL 4.5 core context through EGL, without any window system.
//
// Device choice (Filament's PlatformEGLHeadless, VTK's vtkEGLRenderWindow): the EGL devices of
// EGL_EXT_device_enumeration are tried on EGL_EXT_platform_device, hardware ones first (a device
// whose extensions include EGL_MESA_device_software is software: llvmpipe); if none gives a
// context, Mesa's EGL_MESA_platform_surfaceless. An index, from ContextOptions or the
// environment variable SHARDCAST_EGL_DEVICE, picks one device of that list and nothing else.
//
// This file's .cpp is the only one that includes <EGL/egl.h>. The context is current on the
// thread that created it, and every GL call of gpu/ is made from that thread.

#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "absl/status/statusor.h"

namespace shardcast::gpu {

struct ContextOptions {
  // An index into the EGL device list; unset: SHARDCAST_EGL_DEVICE if set, else automatic.
  std::optional<int> device_index;
};

// What the context runs on, and the limits the caster depends on; logged at start.
struct DeviceInfo {
  std::string egl_platform;  // "device 0 of 1 (software)", "surfaceless"
  std::string egl_vendor;
  std::string vendor;
  std::string renderer;
  std::string version;
  std::string glsl_version;
  bool software = false;
  std::int64_t max_shader_storage_block_size = 0;  // bytes per SSBO binding
  int max_fragment_shader_storage_blocks = 0;
  int max_shader_storage_buffer_bindings = 0;
  int max_texture_size = 0;  // the largest render target side
  std::int64_t max_texture_buffer_size = 0;  // texels per buffer texture
  int max_color_attachments = 0;
  int max_draw_buffers = 0;
  int timer_query_bits = 0;  // 0: GL_TIME_ELAPSED unsupported
};

class EglContext {
 public:
  // FAILED_PRECONDITION naming the missing extension, API version or limit; NOT_FOUND for a
  // device index outside the list.
  static absl::StatusOr<std::unique_ptr<EglContext>> create(const ContextOptions& options = {});
  ~EglContext();
  EglContext(const EglContext&) = delete;
  EglContext& operator=(const EglContext&) = delete;

  const DeviceInfo& info() const { return info_; }

 private:
  struct Handles;
  explicit EglContext(std::unique_ptr<Handles> handles);
  std::unique_ptr<Handles> handles_;
  DeviceInfo info_;
};

}  // namespace shardcast::gpu
