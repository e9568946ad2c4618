#include "gpu/kernels.h"

#include <fmt/format.h>

#include <algorithm>
#include <cstddef>
#include <span>
#include <string_view>

namespace shardcast::gpu {
namespace embedded {
// Defined by the files cmake/EmbedFile.cmake generates from gpu/kernels/.
std::span<const std::byte> layout_h();
std::span<const std::byte> scene_data_glsl();
std::span<const std::byte> ray_glsl();
std::span<const std::byte> walk_glsl();
std::span<const std::byte> bvh_glsl();
std::span<const std::byte> intersect_glsl();
std::span<const std::byte> shade_glsl();
std::span<const std::byte> cast_glsl();
std::span<const std::byte> single_pass_frag();
std::span<const std::byte> compute_comp();
std::span<const std::byte> multi_pass_frag();
std::span<const std::byte> fullscreen_vert();
std::span<const std::byte> coverage_vert();
std::span<const std::byte> coverage_frag();
}  // namespace embedded

namespace {

std::string_view text_of(std::span<const std::byte> bytes) {
  return {reinterpret_cast<const char*>(bytes.data()), bytes.size()};
}

struct SourcePart {
  std::string_view name;
  std::string text;
};

// The SC_STAGE of multi_pass.frag's stage kernels.
int stage_of(KernelEntry entry) {
  switch (entry) {
    case KernelEntry::kGenerate:
      return 0;
    case KernelEntry::kTraverse:
      return 1;
    case KernelEntry::kAdvance:
      return 2;
    case KernelEntry::kShade:
      return 3;
    case KernelEntry::kSinglePass:
    case KernelEntry::kCompute:
      break;
  }
  return -1;
}

std::string preamble(KernelEntry entry, const KernelVariant& variant) {
  std::string text = "#version 450 core\n";
  if (entry != KernelEntry::kSinglePass && entry != KernelEntry::kCompute) {
    text += fmt::format("#define SC_STAGE {}\n", stage_of(entry));
  }
  text += fmt::format("#define SC_TRAVERSAL {}\n", static_cast<int>(variant.traversal));
  if (variant.normals) text += "#define SC_HAS_NORMALS 1\n";
  if (variant.colors) text += "#define SC_HAS_COLORS 1\n";
  if (variant.counters) text += "#define SC_COUNTERS 1\n";
  return text;
}

// One source string; part i starts with "#line 1 i" so the compiler's log names part and line.
std::string join(const std::vector<SourcePart>& parts) {
  std::string source;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    if (i > 0) source += fmt::format("#line 1 {}\n", i);
    source += parts[i].text;
    if (!source.empty() && source.back() != '\n') source += '\n';
  }
  return source;
}

std::string numbered_listing(const std::vector<SourcePart>& parts) {
  std::string listing;
  for (std::size_t i = 0; i < parts.size(); ++i) {
    listing += fmt::format("--- part {}: {} ---\n", i, parts[i].name);
    std::string_view rest = parts[i].text;
    for (int line = 1; !rest.empty(); ++line) {
      const std::size_t end = rest.find('\n');
      listing += fmt::format("{:>3}:{:<4} {}\n", i, line, rest.substr(0, end));
      if (end == std::string_view::npos) break;
      rest.remove_prefix(end + 1);
    }
  }
  return listing;
}

std::string info_log(GLuint object, bool is_program) {
  GLint length = 0;
  if (is_program) {
    glGetProgramiv(object, GL_INFO_LOG_LENGTH, &length);
  } else {
    glGetShaderiv(object, GL_INFO_LOG_LENGTH, &length);
  }
  std::string log(static_cast<std::size_t>(std::max(length, 1)), '\0');
  GLsizei written = 0;
  if (is_program) {
    glGetProgramInfoLog(object, length, &written, log.data());
  } else {
    glGetShaderInfoLog(object, length, &written, log.data());
  }
  log.resize(static_cast<std::size_t>(written));
  return log;
}

absl::StatusOr<GlShader> compile(GLenum stage, std::string_view stage_name,
                                 const std::vector<SourcePart>& parts,
                                 std::string_view program_name) {
  GlShader shader(glCreateShader(stage));
  const std::string source = join(parts);
  const GLchar* text = source.c_str();
  const auto length = static_cast<GLint>(source.size());
  glShaderSource(shader.id(), 1, &text, &length);
  glCompileShader(shader.id());
  GLint compiled = GL_FALSE;
  glGetShaderiv(shader.id(), GL_COMPILE_STATUS, &compiled);
  if (compiled != GL_TRUE) {
    return absl::InternalError(fmt::format("compiling the {} shader of {} failed:\n{}\n{}",
                                           stage_name, program_name, info_log(shader.id(), false),
                                           numbered_listing(parts)));
  }
  return shader;
}

// One stage of a program: its type, its name in errors, and its source parts.
struct Stage {
  GLenum type;
  std::string_view name;
  const std::vector<SourcePart>& parts;
};

// Compiles the stages and links them; errors name `name` and list the failing stage's parts (a
// link failure lists the last stage's, the kernel's own).
absl::StatusOr<GlProgram> link_program(const std::string& name, const std::vector<Stage>& stages) {
  std::vector<GlShader> shaders;
  for (const Stage& stage : stages) {
    absl::StatusOr<GlShader> shader = compile(stage.type, stage.name, stage.parts, name);
    if (!shader.ok()) return shader.status();
    shaders.push_back(*std::move(shader));
  }
  GlProgram program(glCreateProgram());
  for (const GlShader& shader : shaders) glAttachShader(program.id(), shader.id());
  glLinkProgram(program.id());
  GLint linked = GL_FALSE;
  glGetProgramiv(program.id(), GL_LINK_STATUS, &linked);
  if (linked != GL_TRUE) {
    return absl::InternalError(fmt::format("linking {} failed:\n{}\n{}", name,
                                           info_log(program.id(), true),
                                           numbered_listing(stages.back().parts)));
  }
  for (const GlShader& shader : shaders) glDetachShader(program.id(), shader.id());
  if (absl::Status gl = check_gl(fmt::format("building {}", name)); !gl.ok()) {
    return gl;
  }
  return program;
}

}  // namespace

std::string to_string(const KernelVariant& variant) {
  std::string name(scene::to_string(variant.traversal));
  if (variant.normals) name += "+normals";
  if (variant.colors) name += "+colors";
  if (variant.counters) name += "+counters";
  return name;
}

absl::StatusOr<GlProgram> build_kernel(KernelEntry entry, const KernelVariant& variant) {
  const std::vector<SourcePart> vertex_parts = {
      {"preamble", preamble(entry, variant)},
      {"layout.h", std::string(text_of(embedded::layout_h()))},
      {"fullscreen.vert", std::string(text_of(embedded::fullscreen_vert()))}};
  std::vector<SourcePart> cast_parts = {
      {"preamble", preamble(entry, variant)},
      {"layout.h", std::string(text_of(embedded::layout_h()))},
      {"scene_data.glsl", std::string(text_of(embedded::scene_data_glsl()))},
      {"ray.glsl", std::string(text_of(embedded::ray_glsl()))},
      {"intersect.glsl", std::string(text_of(embedded::intersect_glsl()))},
      {"shade.glsl", std::string(text_of(embedded::shade_glsl()))},
  };
  // The walk: the hierarchy's, or the grid's that the thesis's four traversals share.
  if (variant.traversal == scene::Traversal::kBvh) {
    cast_parts.push_back({"bvh.glsl", std::string(text_of(embedded::bvh_glsl()))});
  } else {
    cast_parts.push_back({"walk.glsl", std::string(text_of(embedded::walk_glsl()))});
  }
  cast_parts.push_back({"cast.glsl", std::string(text_of(embedded::cast_glsl()))});
  if (entry == KernelEntry::kCompute) {
    cast_parts.push_back({"compute.comp", std::string(text_of(embedded::compute_comp()))});
    return link_program(fmt::format("compute kernel {}", to_string(variant)),
                        {{GL_COMPUTE_SHADER, "compute", cast_parts}});
  }
  if (entry == KernelEntry::kSinglePass) {
    cast_parts.push_back({"single_pass.frag", std::string(text_of(embedded::single_pass_frag()))});
  } else {
    cast_parts.push_back({"multi_pass.frag", std::string(text_of(embedded::multi_pass_frag()))});
  }

  return link_program(
      fmt::format("kernel {}", to_string(variant)),
      {{GL_VERTEX_SHADER, "vertex", vertex_parts}, {GL_FRAGMENT_SHADER, "fragment", cast_parts}});
}

absl::StatusOr<GlProgram> build_coverage_program() {
  const std::string preamble = "#version 450 core\n";
  const std::string layout(text_of(embedded::layout_h()));
  const std::vector<SourcePart> vertex_parts = {
      {"preamble", preamble},
      {"layout.h", layout},
      {"coverage.vert", std::string(text_of(embedded::coverage_vert()))}};
  const std::vector<SourcePart> fragment_parts = {
      {"preamble", preamble},
      {"layout.h", layout},
      {"coverage.frag", std::string(text_of(embedded::coverage_frag()))}};
  return link_program("the coverage pass", {{GL_VERTEX_SHADER, "vertex", vertex_parts},
                                            {GL_FRAGMENT_SHADER, "fragment", fragment_parts}});
}

}  // namespace shardcast::gpu
