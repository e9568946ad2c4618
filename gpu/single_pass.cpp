#include "gpu/single_pass.h"

#include <fmt/format.h>

#include <chrono>

#include "gpu/kernels/layout.h"
#include "gpu/log.h"

namespace shardcast::gpu {

SinglePassSchedule::SinglePassSchedule(bool timer_queries)
    : timer_queries_(timer_queries),
      time_query_(timer_queries ? make_query(GL_TIME_ELAPSED) : GlQuery()),
      hits_query_(make_query(GL_SAMPLES_PASSED)),
      walks_cut_short_(make_buffer()) {
  const GLuint zero = 0;
  glNamedBufferStorage(walks_cut_short_.id(), sizeof(zero), &zero, GL_DYNAMIC_STORAGE_BIT);
}

absl::Status SinglePassSchedule::prepare(const KernelVariant& variant) {
  if (programs_.contains(variant)) return absl::OkStatus();
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<GlProgram> program = build_kernel(KernelEntry::kSinglePass, variant);
  if (!program.ok()) return program.status();
  programs_.emplace(variant, *std::move(program));
  logger().debug(
      "single-pass kernel {} built in {:.1f} ms", to_string(variant),
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  return absl::OkStatus();
}

absl::Status SinglePassSchedule::cast(const KernelVariant& variant, const FrameTargets&, int,
                                      FrameStats& stats) {
  if (absl::Status prepared = prepare(variant); !prepared.ok()) return prepared;
  const auto start = std::chrono::steady_clock::now();
  // Early-z passes only the rays to cast (SC_DEPTH_CREATING > the quad's depth).
  const GLuint program = programs_.at(variant).id();
  glUseProgram(program);
  const GLuint zero = 0;
  glNamedBufferSubData(walks_cut_short_.id(), 0, sizeof(zero), &zero);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, SC_SSBO_WALKS_CUT_SHORT, walks_cut_short_.id());
  glProgramUniform1f(program, SC_UNIFORM_QUAD_DEPTH, static_cast<float>(SC_DEPTH_INTERSECTED));
  glEnable(GL_DEPTH_TEST);
  glDepthMask(GL_FALSE);
  glDepthFunc(GL_LESS);
  if (timer_queries_) glBeginQuery(GL_TIME_ELAPSED, time_query_.id());
  glBeginQuery(GL_SAMPLES_PASSED, hits_query_.id());
  glDrawArrays(GL_TRIANGLES, 0, 3);
  glEndQuery(GL_SAMPLES_PASSED);
  if (timer_queries_) glEndQuery(GL_TIME_ELAPSED);
  glDisable(GL_DEPTH_TEST);
  glDepthMask(GL_TRUE);

  // Waiting for the results waits for the pass: the frame is read back next anyway.
  GLuint64 hits = 0;
  glGetQueryObjectui64v(hits_query_.id(), GL_QUERY_RESULT, &hits);
  GLuint64 elapsed_ns = 0;
  if (timer_queries_) glGetQueryObjectui64v(time_query_.id(), GL_QUERY_RESULT, &elapsed_ns);
  GLuint cut_short = 0;
  glGetNamedBufferSubData(walks_cut_short_.id(), 0, sizeof(cut_short), &cut_short);
  if (absl::Status gl = check_gl(fmt::format("the single-pass kernel {}", to_string(variant)));
      !gl.ok()) {
    return gl;
  }
  StageTiming stage;
  stage.name = "single_pass";
  stage.gpu_ms = timer_queries_ ? static_cast<double>(elapsed_ns) * 1e-6 : -1.0;
  stage.cpu_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  stats.stages.push_back(stage);
  stats.passes = 1;
  stats.hits = hits;
  stats.walks_cut_short = cut_short;
  return absl::OkStatus();
}

}  // namespace shardcast::gpu
