#pragma once
// The GLSL kernels, embedded in the binary at build time (cmake shardcast_embed_file), and the
// assembly of a program from them.
//
// A program is assembled from parts: a preamble (#version and the variant's #defines), the
// shared layout header (kernels/layout.h), the functions both schedules share (scene data
// access, ray generation, the triangle test, shading, the walk: the grid's or the hierarchy's),
// and the schedule's own entry point. A variant is compiled per traversal and per set of scene
// attributes, so a kernel never tests at run time for what the scene does not have.

#include <compare>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "gpu/gl_objects.h"
#include "scene/empty_space.h"

namespace shardcast::gpu {

struct KernelVariant {
  scene::Traversal traversal = scene::Traversal::kDda;
  bool normals = false;
  bool colors = false;
  bool counters = false;  // the single-pass kernel writes its walk's counts (Renderer::count_walks)

  friend auto operator<=>(const KernelVariant&, const KernelVariant&) = default;
};
std::string to_string(const KernelVariant& variant);  // "eacd+normals"

// The entry points: the single-pass kernel and the multi-pass schedule's stage kernels (the
// thesis's ray generator, traverser with intersector, the state advance, shader), all built
// from the same shared parts.
// The compute entry point is the single-pass kernel's steps from a compute shader
// (kernels/compute.comp), a program of that one stage.
enum class KernelEntry { kSinglePass, kCompute, kGenerate, kTraverse, kAdvance, kShade };

// Compiles and links the full-screen vertex shader with `entry`'s fragment shader for
// `variant`. A compile or link failure is INTERNAL with the info log and the source, every
// line numbered by part and line as the log names them ("2:14" is line 14 of part 2).
absl::StatusOr<GlProgram> build_kernel(KernelEntry entry, const KernelVariant& variant);

// The coverage pass's program (kernels/coverage.vert): the scene's proxy boxes, drawn into the
// depth buffer only. Errors as build_kernel.
absl::StatusOr<GlProgram> build_coverage_program();

}  // namespace shardcast::gpu
