#include "gpu/single_pass.h"

#include <fmt/format.h>

#include <array>
#include <chrono>

#include "gpu/kernels/layout.h"
#include "gpu/log.h"

namespace shardcast::gpu {

namespace {
constexpr GLuint kComputeGroupSide = 8;  // kernels/compute.comp's local size
}

SinglePassSchedule::SinglePassSchedule(bool timer_queries, KernelEntry entry)
    : timer_queries_(timer_queries),
      entry_(entry),
      time_query_(timer_queries ? make_query(GL_TIME_ELAPSED) : GlQuery()),
      hits_query_(make_query(GL_SAMPLES_PASSED)),
      counts_(make_buffer()) {
  const std::array<GLuint, 2> zero{};
  glNamedBufferStorage(counts_.id(), sizeof(zero), zero.data(), GL_DYNAMIC_STORAGE_BIT);
}

absl::Status SinglePassSchedule::prepare(const KernelVariant& variant) {
  if (programs_.contains(variant)) return absl::OkStatus();
  const auto start = std::chrono::steady_clock::now();
  absl::StatusOr<GlProgram> program = build_kernel(entry_, variant);
  if (!program.ok()) return program.status();
  programs_.emplace(variant, *std::move(program));
  logger().debug(
      "single-pass kernel {} ({}) built in {:.1f} ms", to_string(variant),
      entry_ == KernelEntry::kCompute ? "compute" : "fragment",
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
  return absl::OkStatus();
}

void SinglePassSchedule::draw(GLuint program, GLuint64& hits) {
  // Early-z passes only the rays to cast (SC_DEPTH_CREATING > the quad's depth).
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
  // Waiting for the result waits for the pass: the frame is read back next anyway.
  glGetQueryObjectui64v(hits_query_.id(), GL_QUERY_RESULT, &hits);
}

void SinglePassSchedule::dispatch(GLuint program, const FrameTargets& targets) {
  // The cast's rectangle is the Renderer's scissor box (its clears and readback keep to it).
  std::array<GLint, 4> box{};
  glGetIntegerv(GL_SCISSOR_BOX, box.data());
  const auto x0 = static_cast<GLuint>(box[0]);
  const auto y0 = static_cast<GLuint>(box[1]);
  const auto width = static_cast<GLuint>(box[2]);
  const auto height = static_cast<GLuint>(box[3]);
  glProgramUniform4ui(program, SC_UNIFORM_CAST_RECT, x0, y0, x0 + width, y0 + height);
  glBindTextureUnit(SC_TEXTURE_FIRST_STATES, targets.depth);
  glBindImageTexture(SC_IMAGE_OUT_PRIMID, targets.primid, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_R32UI);
  glBindImageTexture(SC_IMAGE_OUT_Z, targets.z, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_R32F);
  glBindImageTexture(SC_IMAGE_OUT_COLOR, targets.color, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_RGBA32F);
  glBindImageTexture(SC_IMAGE_OUT_T, targets.t, 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_R32F);
  if (timer_queries_) glBeginQuery(GL_TIME_ELAPSED, time_query_.id());
  glDispatchCompute((width + kComputeGroupSide - 1) / kComputeGroupSide,
                    (height + kComputeGroupSide - 1) / kComputeGroupSide, 1);
  if (timer_queries_) glEndQuery(GL_TIME_ELAPSED);
  // The readback reads the targets as textures; the next frame clears them as attachments and
  // draws into the depth target, unbound here for that.
  glMemoryBarrier(GL_TEXTURE_UPDATE_BARRIER_BIT | GL_FRAMEBUFFER_BARRIER_BIT |
                  GL_BUFFER_UPDATE_BARRIER_BIT);
  glBindTextureUnit(SC_TEXTURE_FIRST_STATES, 0);
}

absl::Status SinglePassSchedule::cast(const KernelVariant& variant, const FrameTargets& targets,
                                      int, FrameStats& stats) {
  if (absl::Status prepared = prepare(variant); !prepared.ok()) return prepared;
  const auto start = std::chrono::steady_clock::now();
  const GLuint program = programs_.at(variant).id();
  glUseProgram(program);
  const std::array<GLuint, 2> zero{};
  glNamedBufferSubData(counts_.id(), 0, sizeof(zero), zero.data());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, SC_SSBO_WALKS_CUT_SHORT, counts_.id());
  GLuint64 hits = 0;
  if (entry_ == KernelEntry::kCompute) {
    dispatch(program, targets);
  } else {
    draw(program, hits);
  }
  std::array<GLuint, 2> counts{};
  glGetNamedBufferSubData(counts_.id(), 0, sizeof(counts), counts.data());
  if (entry_ == KernelEntry::kCompute) hits = counts[1];
  GLuint64 elapsed_ns = 0;
  if (timer_queries_) glGetQueryObjectui64v(time_query_.id(), GL_QUERY_RESULT, &elapsed_ns);
  if (absl::Status gl = check_gl(fmt::format("the single-pass kernel {}", to_string(variant)));
      !gl.ok()) {
    return gl;
  }
  StageTiming stage;
  stage.name = entry_ == KernelEntry::kCompute ? "compute" : "single_pass";
  stage.gpu_ms = timer_queries_ ? static_cast<double>(elapsed_ns) * 1e-6 : -1.0;
  stage.cpu_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  stats.stages.push_back(stage);
  stats.passes = 1;
  stats.hits = hits;
  stats.walks_cut_short = counts[0];
  return absl::OkStatus();
}

}  // namespace shardcast::gpu
