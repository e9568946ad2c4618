#include "gpu/egl_context.h"

#include <EGL/egl.h>
#include <EGL/eglext.h>
#include <fmt/format.h>

#include <charconv>
#include <cstdlib>
#include <string_view>
#include <vector>

#include "gpu/gl.h"
#include "gpu/log.h"

namespace shardcast::gpu {
namespace {

// What the kernels need of the GL implementation.
constexpr int kRequiredMajor = 4;
constexpr int kRequiredMinor = 5;
constexpr int kRequiredFragmentStorageBlocks = 10;  // SC_SSBO_COUNT in kernels/layout.h
constexpr int kRequiredDrawBuffers = 3;            // primid, Z, RGB

std::string egl_error_name(EGLint error) {
  switch (error) {
    case EGL_SUCCESS:
      return "EGL_SUCCESS";
    case EGL_NOT_INITIALIZED:
      return "EGL_NOT_INITIALIZED";
    case EGL_BAD_ACCESS:
      return "EGL_BAD_ACCESS";
    case EGL_BAD_ALLOC:
      return "EGL_BAD_ALLOC";
    case EGL_BAD_ATTRIBUTE:
      return "EGL_BAD_ATTRIBUTE";
    case EGL_BAD_CONFIG:
      return "EGL_BAD_CONFIG";
    case EGL_BAD_CONTEXT:
      return "EGL_BAD_CONTEXT";
    case EGL_BAD_CURRENT_SURFACE:
      return "EGL_BAD_CURRENT_SURFACE";
    case EGL_BAD_DISPLAY:
      return "EGL_BAD_DISPLAY";
    case EGL_BAD_MATCH:
      return "EGL_BAD_MATCH";
    case EGL_BAD_NATIVE_PIXMAP:
      return "EGL_BAD_NATIVE_PIXMAP";
    case EGL_BAD_NATIVE_WINDOW:
      return "EGL_BAD_NATIVE_WINDOW";
    case EGL_BAD_PARAMETER:
      return "EGL_BAD_PARAMETER";
    case EGL_BAD_SURFACE:
      return "EGL_BAD_SURFACE";
    case EGL_CONTEXT_LOST:
      return "EGL_CONTEXT_LOST";
    case EGL_BAD_DEVICE_EXT:
      return "EGL_BAD_DEVICE_EXT";
    default:
      return fmt::format("EGL error 0x{:04X}", error);
  }
}

// The failure of EGL call `what`, named with eglGetError.
absl::Status egl_failure(std::string_view what) {
  return absl::FailedPreconditionError(fmt::format("{} failed: {}", what, egl_error_name(eglGetError())));
}

bool has_extension(const char* list, std::string_view name) {
  if (list == nullptr) return false;
  std::string_view rest(list);
  while (!rest.empty()) {
    const std::size_t space = rest.find(' ');
    if (rest.substr(0, space) == name) return true;
    if (space == std::string_view::npos) break;
    rest.remove_prefix(space + 1);
  }
  return false;
}

template <typename Function>
Function egl_function(const char* name) {
  // eglGetProcAddress returns a generic function pointer; the cast to the real type is the
  // documented way to use it.
  return reinterpret_cast<Function>(eglGetProcAddress(name));
}

#ifndef NDEBUG
void GLAPIENTRY forward_debug_message(GLenum /*source*/, GLenum type, GLuint id, GLenum severity,
                                      GLsizei length, const GLchar* message,
                                      const void* /*user*/) {
  const std::string_view text(message, length > 0 ? static_cast<std::size_t>(length) : 0);
  if (severity == GL_DEBUG_SEVERITY_NOTIFICATION) {
    logger().debug("GL debug {:#x} (type {:#x}): {}", id, type, text);
  } else {
    logger().warn("GL debug {:#x} (type {:#x}): {}", id, type, text);
  }
}
#endif

}  // namespace

struct EglContext::Handles {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;

  // The display is not terminated. eglGetPlatformDisplayEXT returns one display per device
  // and process, so terminating it would pull the context from under any other Renderer of
  // the process; and Mesa 22's eglTerminate unloads its driver with two of the driver's
  // allocations still live, which LeakSanitizer reports from an unloaded, unnamed module that
  // no suppression can match. The context and the thread's EGL state are released.
  ~Handles() {
    if (display == EGL_NO_DISPLAY) return;
    eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    if (context != EGL_NO_CONTEXT) eglDestroyContext(display, context);
    eglReleaseThread();
  }
};

namespace {

// A display to try, with how to describe it.
struct Candidate {
  EGLenum platform;
  void* native;
  std::string description;
  bool software;
};

// Initializes `display` and makes a current 4.5 core context on it, with no surface and no
// config (EGL_KHR_no_config_context, EGL_KHR_surfaceless_context).
absl::Status make_context(EGLDisplay display, EGLContext& context) {
  EGLint major = 0, minor = 0;
  if (eglInitialize(display, &major, &minor) != EGL_TRUE) return egl_failure("eglInitialize");
  const char* extensions = eglQueryString(display, EGL_EXTENSIONS);
  for (const char* needed :
       {"EGL_KHR_create_context", "EGL_KHR_no_config_context", "EGL_KHR_surfaceless_context"}) {
    if (!has_extension(extensions, needed)) {
      return absl::FailedPreconditionError(
          fmt::format("EGL {}.{} display lacks {}", major, minor, needed));
    }
  }
  if (eglBindAPI(EGL_OPENGL_API) != EGL_TRUE) return egl_failure("eglBindAPI(EGL_OPENGL_API)");
  const EGLint attributes[] = {
    EGL_CONTEXT_MAJOR_VERSION, kRequiredMajor,
    EGL_CONTEXT_MINOR_VERSION, kRequiredMinor,
    EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
#ifndef NDEBUG
    EGL_CONTEXT_OPENGL_DEBUG, EGL_TRUE,
#endif
    EGL_NONE,
  };
  context = eglCreateContext(display, EGL_NO_CONFIG_KHR, EGL_NO_CONTEXT, attributes);
  if (context == EGL_NO_CONTEXT) return egl_failure("eglCreateContext(OpenGL 4.5 core)");
  if (eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, context) != EGL_TRUE) {
    return egl_failure("eglMakeCurrent(surfaceless)");
  }
  return absl::OkStatus();
}

std::string gl_string(GLenum name) {
  const GLubyte* value = glGetString(name);
  return value == nullptr ? std::string("?") : std::string(reinterpret_cast<const char*>(value));
}

// Fills the GL part of `info` and checks what the kernels need.
absl::Status query_limits(DeviceInfo& info) {
  info.vendor = gl_string(GL_VENDOR);
  info.renderer = gl_string(GL_RENDERER);
  info.version = gl_string(GL_VERSION);
  info.glsl_version = gl_string(GL_SHADING_LANGUAGE_VERSION);
  GLint major = 0, minor = 0;
  glGetIntegerv(GL_MAJOR_VERSION, &major);
  glGetIntegerv(GL_MINOR_VERSION, &minor);
  if (major * 10 + minor < kRequiredMajor * 10 + kRequiredMinor) {
    return absl::FailedPreconditionError(fmt::format(
        "OpenGL {}.{} core needed, {} gives {}.{} ({})", kRequiredMajor, kRequiredMinor,
        info.renderer, major, minor, info.version));
  }
  GLint64 ssbo_size = 0;
  glGetInteger64v(GL_MAX_SHADER_STORAGE_BLOCK_SIZE, &ssbo_size);
  info.max_shader_storage_block_size = ssbo_size;
  glGetIntegerv(GL_MAX_FRAGMENT_SHADER_STORAGE_BLOCKS, &info.max_fragment_shader_storage_blocks);
  glGetIntegerv(GL_MAX_SHADER_STORAGE_BUFFER_BINDINGS, &info.max_shader_storage_buffer_bindings);
  glGetIntegerv(GL_MAX_TEXTURE_SIZE, &info.max_texture_size);
  glGetInteger64v(GL_MAX_TEXTURE_BUFFER_SIZE, &info.max_texture_buffer_size);
  glGetIntegerv(GL_MAX_COLOR_ATTACHMENTS, &info.max_color_attachments);
  glGetIntegerv(GL_MAX_DRAW_BUFFERS, &info.max_draw_buffers);
  glGetQueryiv(GL_TIME_ELAPSED, GL_QUERY_COUNTER_BITS, &info.timer_query_bits);
  if (absl::Status gl = check_gl("querying GL limits"); !gl.ok()) return gl;
  if (info.max_fragment_shader_storage_blocks < kRequiredFragmentStorageBlocks ||
      info.max_shader_storage_buffer_bindings < kRequiredFragmentStorageBlocks) {
    return absl::FailedPreconditionError(fmt::format(
        "{} allows {} shader storage blocks per fragment shader ({} bindings), the caster needs "
        "{}",
        info.renderer, info.max_fragment_shader_storage_blocks,
        info.max_shader_storage_buffer_bindings, kRequiredFragmentStorageBlocks));
  }
  if (info.max_draw_buffers < kRequiredDrawBuffers ||
      info.max_color_attachments < kRequiredDrawBuffers) {
    return absl::FailedPreconditionError(
        fmt::format("{} allows {} draw buffers, the caster needs {}", info.renderer,
                    info.max_draw_buffers, kRequiredDrawBuffers));
  }
  return absl::OkStatus();
}

// The device index asked for, if any: the option, else SHARDCAST_EGL_DEVICE.
absl::StatusOr<std::optional<int>> requested_device(const ContextOptions& options) {
  if (options.device_index) return options.device_index;
  const char* variable = std::getenv("SHARDCAST_EGL_DEVICE");
  if (variable == nullptr || *variable == '\0') return std::optional<int>();
  const std::string_view text(variable);
  int index = -1;
  const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), index);
  if (error != std::errc() || end != text.data() + text.size() || index < 0) {
    return absl::InvalidArgumentError(
        fmt::format("SHARDCAST_EGL_DEVICE=\"{}\" is not a device index", text));
  }
  return std::optional<int>(index);
}

}  // namespace

EglContext::EglContext(std::unique_ptr<Handles> handles) : handles_(std::move(handles)) {}
EglContext::~EglContext() = default;

absl::StatusOr<std::unique_ptr<EglContext>> EglContext::create(const ContextOptions& options) {
  absl::StatusOr<std::optional<int>> requested = requested_device(options);
  if (!requested.ok()) return requested.status();

  const char* client_extensions = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (client_extensions == nullptr) return egl_failure("eglQueryString(EGL_NO_DISPLAY)");
  const auto get_platform_display =
      egl_function<PFNEGLGETPLATFORMDISPLAYEXTPROC>("eglGetPlatformDisplayEXT");
  if (!has_extension(client_extensions, "EGL_EXT_platform_base") ||
      get_platform_display == nullptr) {
    return absl::FailedPreconditionError("EGL lacks EGL_EXT_platform_base");
  }

  std::vector<Candidate> candidates;
  if (has_extension(client_extensions, "EGL_EXT_platform_device")) {
    const auto query_devices = egl_function<PFNEGLQUERYDEVICESEXTPROC>("eglQueryDevicesEXT");
    const auto query_device_string =
        egl_function<PFNEGLQUERYDEVICESTRINGEXTPROC>("eglQueryDeviceStringEXT");
    EGLint count = 0;
    if (query_devices != nullptr && query_device_string != nullptr &&
        query_devices(0, nullptr, &count) == EGL_TRUE && count > 0) {
      std::vector<EGLDeviceEXT> devices(static_cast<std::size_t>(count));
      query_devices(count, devices.data(), &count);
      std::vector<Candidate> software;
      for (EGLint i = 0; i < count; ++i) {
        const char* device_extensions = query_device_string(devices[i], EGL_EXTENSIONS);
        const bool is_software = has_extension(device_extensions, "EGL_MESA_device_software");
        Candidate candidate{EGL_PLATFORM_DEVICE_EXT, devices[i],
                            fmt::format("device {} of {} ({})", i, count,
                                        is_software ? "software" : "hardware"),
                            is_software};
        if (*requested && **requested != i) continue;
        (is_software ? software : candidates).push_back(std::move(candidate));
      }
      candidates.insert(candidates.end(), software.begin(), software.end());
    }
    if (*requested && candidates.empty()) {
      return absl::NotFoundError(
          fmt::format("EGL device {} requested, {} device(s) present", **requested, count));
    }
  } else if (*requested) {
    return absl::FailedPreconditionError(fmt::format(
        "EGL device {} requested, but EGL lacks EGL_EXT_platform_device", **requested));
  }
  if (!*requested && has_extension(client_extensions, "EGL_MESA_platform_surfaceless")) {
    candidates.push_back(
        Candidate{EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, "surfaceless", true});
  }
  if (candidates.empty()) {
    return absl::FailedPreconditionError(
        "EGL offers neither EGL_EXT_platform_device devices nor EGL_MESA_platform_surfaceless");
  }

  std::string failures;
  for (const Candidate& candidate : candidates) {
    auto handles = std::make_unique<Handles>();
    handles->display = get_platform_display(candidate.platform, candidate.native, nullptr);
    absl::Status made = handles->display == EGL_NO_DISPLAY
                            ? egl_failure("eglGetPlatformDisplayEXT")
                            : make_context(handles->display, handles->context);
    if (made.ok()) {
      std::unique_ptr<EglContext> context(new EglContext(std::move(handles)));
      DeviceInfo& info = context->info_;
      info.egl_platform = candidate.description;
      info.software = candidate.software;
      const char* egl_vendor = eglQueryString(context->handles_->display, EGL_VENDOR);
      info.egl_vendor = egl_vendor != nullptr ? egl_vendor : "?";
      made = query_limits(info);
      if (made.ok()) {
#ifndef NDEBUG
        glEnable(GL_DEBUG_OUTPUT);
        glEnable(GL_DEBUG_OUTPUT_SYNCHRONOUS);
        glDebugMessageCallback(forward_debug_message, nullptr);
#endif
        logger().info(
            "EGL {} ({}): {} / {} / OpenGL {} / GLSL {}; SSBO max {} MiB, {} per fragment "
            "shader, render targets up to {}, timer queries {} bits",
            info.egl_platform, info.egl_vendor, info.vendor, info.renderer, info.version,
            info.glsl_version, info.max_shader_storage_block_size >> 20,
            info.max_fragment_shader_storage_blocks, info.max_texture_size,
            info.timer_query_bits);
        return context;
      }
    }
    logger().debug("EGL {}: {}", candidate.description, std::string(made.message()));
    if (!failures.empty()) failures += "; ";
    failures += fmt::format("{}: {}", candidate.description, std::string(made.message()));
  }
  return absl::FailedPreconditionError(
      fmt::format("no EGL display gives an OpenGL 4.5 core context ({})", failures));
}

}  // namespace shardcast::gpu
