#include "gpu/multi_pass.h"

#include <fmt/format.h>

#include <chrono>
#include <string_view>
#include <utility>

#include "gpu/kernels/layout.h"
#include "gpu/log.h"

namespace shardcast::gpu {
namespace {

using Clock = std::chrono::steady_clock;

constexpr const char* kStageNames[] = {"generate", "traverse", "advance", "shade"};

GlTexture make_state_texture(GLenum format, std::uint32_t width, std::uint32_t height) {
  GlTexture texture = make_texture(GL_TEXTURE_2D);
  glTextureStorage2D(texture.id(), 1, format, static_cast<GLsizei>(width),
                     static_cast<GLsizei>(height));
  // texelFetch only, but an integer texture with a filtering min filter is incomplete.
  glTextureParameteri(texture.id(), GL_TEXTURE_MIN_FILTER, GL_NEAREST);
  glTextureParameteri(texture.id(), GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  return texture;
}

absl::Status check_complete(const GlFramebuffer& framebuffer, std::string_view name) {
  const GLenum status = glCheckNamedFramebufferStatus(framebuffer.id(), GL_DRAW_FRAMEBUFFER);
  if (status == GL_FRAMEBUFFER_COMPLETE) return absl::OkStatus();
  return absl::InternalError(
      fmt::format("the multi-pass {} framebuffer is incomplete (status 0x{:04X})", name, status));
}

}  // namespace

MultiPassSchedule::MultiPassSchedule(bool timer_queries)
    : timer_queries_(timer_queries),
      walk_framebuffer_(make_framebuffer()),
      advance_framebuffer_(make_framebuffer()),
      shade_framebuffer_(make_framebuffer()),
      hits_query_(make_query(GL_SAMPLES_PASSED)) {
  const GLenum walk_buffers[] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1};
  glNamedFramebufferDrawBuffers(walk_framebuffer_.id(), 2, walk_buffers);
  glNamedFramebufferDrawBuffer(advance_framebuffer_.id(), GL_NONE);
  const GLenum shade_buffers[] = {GL_COLOR_ATTACHMENT0, GL_COLOR_ATTACHMENT1,
                                  GL_COLOR_ATTACHMENT2, GL_COLOR_ATTACHMENT3};
  glNamedFramebufferDrawBuffers(shade_framebuffer_.id(), 4, shade_buffers);
}

absl::Status MultiPassSchedule::prepare(const KernelVariant& variant) {
  if (kernels_.contains(variant)) return absl::OkStatus();
  const auto start = Clock::now();
  Kernels kernels;
  for (auto [entry, program] : {std::pair{KernelEntry::kGenerate, &kernels.generate},
                                std::pair{KernelEntry::kTraverse, &kernels.traverse},
                                std::pair{KernelEntry::kAdvance, &kernels.advance},
                                std::pair{KernelEntry::kShade, &kernels.shade}}) {
    absl::StatusOr<GlProgram> built = build_kernel(entry, variant);
    if (!built.ok()) return built.status();
    *program = *std::move(built);
  }
  glProgramUniform1i(kernels.traverse.id(), SC_UNIFORM_STEPS, kStepsPerPass);
  kernels_.emplace(variant, std::move(kernels));
  logger().debug("multi-pass kernels {} built in {:.1f} ms", to_string(variant),
                 std::chrono::duration<double, std::milli>(Clock::now() - start).count());
  return check_gl(fmt::format("building the multi-pass kernels {}", to_string(variant)));
}

absl::Status MultiPassSchedule::resize_state(const FrameTargets& targets) {
  if (targets.width != state_width_ || targets.height != state_height_) {
    // frame_bytes (gpu/upload_plan.cpp) counts these formats against the budget.
    walk_cells_ = make_state_texture(GL_RGBA32UI, targets.width, targets.height);
    walk_hits_ = make_state_texture(GL_R32F, targets.width, targets.height);
    glNamedFramebufferTexture(walk_framebuffer_.id(), GL_COLOR_ATTACHMENT0, walk_cells_.id(), 0);
    glNamedFramebufferTexture(walk_framebuffer_.id(), GL_COLOR_ATTACHMENT1, walk_hits_.id(), 0);
    state_width_ = targets.width;
    state_height_ = targets.height;
  }
  // The Renderer makes new targets when the frame's size changes.
  if (targets.primid != attached_primid_) {
    glNamedFramebufferTexture(shade_framebuffer_.id(), GL_COLOR_ATTACHMENT0, targets.primid, 0);
    glNamedFramebufferTexture(shade_framebuffer_.id(), GL_COLOR_ATTACHMENT1, targets.z, 0);
    glNamedFramebufferTexture(shade_framebuffer_.id(), GL_COLOR_ATTACHMENT2, targets.color, 0);
    glNamedFramebufferTexture(shade_framebuffer_.id(), GL_COLOR_ATTACHMENT3, targets.t, 0);
    for (const GlFramebuffer* framebuffer :
         {&walk_framebuffer_, &advance_framebuffer_, &shade_framebuffer_}) {
      glNamedFramebufferTexture(framebuffer->id(), GL_DEPTH_ATTACHMENT, targets.depth, 0);
    }
    attached_primid_ = targets.primid;
  }
  if (absl::Status gl = check_gl(fmt::format("allocating {}x{} multi-pass state",
                                             targets.width, targets.height));
      !gl.ok()) {
    return gl;
  }
  for (auto [framebuffer, name] : {std::pair{&walk_framebuffer_, "walk"},
                                   std::pair{&advance_framebuffer_, "advance"},
                                   std::pair{&shade_framebuffer_, "shade"}}) {
    if (absl::Status complete = check_complete(*framebuffer, name); !complete.ok()) {
      return complete;
    }
  }
  return absl::OkStatus();
}

void MultiPassSchedule::draw_pass(Stage stage, GLuint program, double depth, GLenum depth_func,
                                  GLuint count_query) {
  const auto start = Clock::now();
  glUseProgram(program);
  glProgramUniform1f(program, SC_UNIFORM_QUAD_DEPTH, static_cast<float>(depth));
  glDepthFunc(depth_func);
  if (timer_queries_) {
    if (time_queries_used_ == time_queries_.size()) {
      time_queries_.push_back(make_query(GL_TIME_ELAPSED));
    }
    time_query_stages_.push_back(stage);
    glBeginQuery(GL_TIME_ELAPSED, time_queries_[time_queries_used_++].id());
  }
  if (count_query != 0) glBeginQuery(GL_SAMPLES_PASSED, count_query);
  glDrawArrays(GL_TRIANGLES, 0, 3);
  if (count_query != 0) glEndQuery(GL_SAMPLES_PASSED);
  if (timer_queries_) glEndQuery(GL_TIME_ELAPSED);
  stage_cpu_ms_[stage] += std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

absl::Status MultiPassSchedule::cast(const KernelVariant& variant, const FrameTargets& targets,
                                     int max_walk_cells, FrameStats& stats) {
  if (absl::Status prepared = prepare(variant); !prepared.ok()) return prepared;
  if (absl::Status resized = resize_state(targets); !resized.ok()) return resized;
  const Kernels& kernels = kernels_.at(variant);
  GLint frame_framebuffer = 0;
  glGetIntegerv(GL_DRAW_FRAMEBUFFER_BINDING, &frame_framebuffer);
  time_queries_used_ = 0;
  time_query_stages_.clear();
  for (double& ms : stage_cpu_ms_) ms = 0.0;

  glBindTextureUnit(SC_TEXTURE_WALK_CELLS, walk_cells_.id());
  glBindTextureUnit(SC_TEXTURE_WALK_HITS, walk_hits_.id());
  glEnable(GL_DEPTH_TEST);
  int passes = 0;

  // Each advance pass reaches the traversing rays (early-z culls the finished ones) and moves
  // those whose walk is over, with a hit or without, discarding the rest.
  const auto advance = [&](bool hits) {
    glBindFramebuffer(GL_DRAW_FRAMEBUFFER, advance_framebuffer_.id());
    glProgramUniform1i(kernels.advance.id(), SC_UNIFORM_ADVANCE_HITS, hits ? 1 : 0);
    draw_pass(kAdvanceStage, kernels.advance.id(), hits ? SC_DEPTH_INTERSECTED : SC_DEPTH_OUT,
              GL_LESS, 0);
    ++passes;
  };

  glBindFramebuffer(GL_DRAW_FRAMEBUFFER, walk_framebuffer_.id());
  glDepthMask(GL_TRUE);
  draw_pass(kGenerateStage, kernels.generate.id(), SC_DEPTH_TRAVERSING, GL_LESS, 0);
  ++passes;
  advance(false);

  // Every walk is over after this many rounds (each takes kStepsPerPass cells of each walk).
  const int max_rounds = (max_walk_cells + kStepsPerPass - 1) / kStepsPerPass;
  const auto read_count = [&](int round) {
    GLuint64 live = 0;
    glGetQueryObjectui64v(count_queries_[static_cast<std::size_t>(round)].id(), GL_QUERY_RESULT,
                          &live);
    stats.live_rays.push_back(live);
    return live;
  };
  int rounds = 0;
  int counted_rounds = 0;
  while (rounds < max_rounds) {
    if (count_queries_.size() <= static_cast<std::size_t>(rounds)) {
      count_queries_.push_back(make_query(GL_SAMPLES_PASSED));
    }
    // The walk state is read and written at each fragment's own pixel; the barrier makes the
    // previous pass's writes visible to this one.
    glTextureBarrier();
    glBindFramebuffer(GL_DRAW_FRAMEBUFFER, walk_framebuffer_.id());
    glDepthMask(GL_FALSE);
    draw_pass(kTraverseStage, kernels.traverse.id(), SC_DEPTH_TRAVERSING, GL_EQUAL,
              count_queries_[static_cast<std::size_t>(rounds)].id());
    glDepthMask(GL_TRUE);
    advance(true);
    advance(false);
    ++passes;
    ++rounds;
    if (rounds - counted_rounds <= kQueryLagRounds) continue;
    const auto start = Clock::now();
    const GLuint64 live = read_count(counted_rounds++);
    stage_cpu_ms_[kTraverseStage] +=
        std::chrono::duration<double, std::milli>(Clock::now() - start).count();
    if (live == 0) break;
  }

  glBindFramebuffer(GL_DRAW_FRAMEBUFFER, shade_framebuffer_.id());
  glBeginQuery(GL_SAMPLES_PASSED, hits_query_.id());
  draw_pass(kShadeStage, kernels.shade.id(), SC_DEPTH_SHADED, GL_LESS, 0);
  glEndQuery(GL_SAMPLES_PASSED);
  ++passes;

  // Waiting for the results waits for the passes: the frame is read back next anyway.
  const auto wait_start = Clock::now();
  GLuint64 hits = 0;
  glGetQueryObjectui64v(hits_query_.id(), GL_QUERY_RESULT, &hits);
  stage_cpu_ms_[kShadeStage] +=
      std::chrono::duration<double, std::milli>(Clock::now() - wait_start).count();
  // The counts not read yet (their passes are long done).
  while (counted_rounds < rounds) read_count(counted_rounds++);
  double stage_gpu_ms[kStageCount] = {};
  for (std::size_t i = 0; i < time_queries_used_; ++i) {
    GLuint64 elapsed_ns = 0;
    glGetQueryObjectui64v(time_queries_[i].id(), GL_QUERY_RESULT, &elapsed_ns);
    stage_gpu_ms[time_query_stages_[i]] += static_cast<double>(elapsed_ns) * 1e-6;
  }

  glDisable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  glBindFramebuffer(GL_DRAW_FRAMEBUFFER, static_cast<GLuint>(frame_framebuffer));
  if (absl::Status gl = check_gl(fmt::format("the multi-pass kernels {}", to_string(variant)));
      !gl.ok()) {
    return gl;
  }
  for (int stage = 0; stage < kStageCount; ++stage) {
    StageTiming timing;
    timing.name = kStageNames[stage];
    timing.gpu_ms = timer_queries_ ? stage_gpu_ms[stage] : -1.0;
    timing.cpu_ms = stage_cpu_ms_[stage];
    stats.stages.push_back(timing);
  }
  stats.passes = passes;
  stats.hits = hits;
  return absl::OkStatus();
}

}  // namespace shardcast::gpu
