#include "client/cli/motion_bench.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <thread>
#include <vector>

#include "client/cli/camera_path.h"
#include "proto/convert.h"
#include "scene/camera.h"
#include "scene/image/image_ops.h"
#include "scene/timing.h"

namespace shardcast::client {
namespace {

namespace v1 = shardcast::v1;
using Clock = std::chrono::steady_clock;

constexpr auto kFullFrameWait = std::chrono::seconds(30);

double ms_between(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

scene::Rgb8Image rgb_of(const std::vector<std::uint8_t>& rgba, std::uint32_t w, std::uint32_t h) {
  scene::Rgb8Image image{w, h, {}};
  image.rgb.resize(std::size_t{w} * h * 3);
  for (std::size_t i = 0; i < std::size_t{w} * h; ++i) {
    for (int c = 0; c < 3; ++c) image.rgb[3 * i + c] = rgba[4 * i + c];
  }
  return image;
}

struct Received {
  std::uint64_t camera_id = 0;
  double reduction = 1.0;
  Clock::time_point at;
  double server_ms = 0.0, encode_ms = 0.0;
};

struct Sample {
  scene::Camera camera;
  double reduction = 1.0;
  scene::Rgb8Image image;
};

// A move: updates at a steady rate, then a rest until the last update's full frame.
struct Move {
  Clock::time_point start, last_sent;
  std::uint64_t first_id = 0, last_id = 0;
  double full_after_ms = -1.0;
};

// What the moves measured, from the frames that arrived.
struct MotionFigures {
  std::vector<double> latency, reductions, full_after, full_costs;
  double moving_frames = 0.0, moving_s = 0.0;
};

// Moving: the frames that arrived between a move's first update and its last; at rest: the
// last update's full frame.
MotionFigures motion_figures(const std::vector<Move>& moves, const std::vector<Received>& frames,
                             const std::map<std::uint64_t, Clock::time_point>& sent) {
  MotionFigures out;
  const auto sent_at = [&](std::uint64_t id) {
    const auto found = sent.find(id);
    return found != sent.end() ? found->second : Clock::time_point{};
  };
  for (const Move& move : moves) {
    out.moving_s += ms_between(move.start, move.last_sent) / 1000.0;
    if (move.full_after_ms >= 0.0) out.full_after.push_back(move.full_after_ms);
    for (const Received& f : frames) {
      if (f.camera_id < move.first_id || f.camera_id > move.last_id) continue;
      if (f.reduction == 1.0 && f.camera_id == move.last_id && f.at > move.last_sent) {
        // The full frame at rest: its encode, and its transport (the round trip less the
        // server's own time, which counts from the update's arrival).
        out.full_costs.push_back(
            f.encode_ms + std::max(0.0, ms_between(sent_at(f.camera_id), f.at) - f.server_ms));
        continue;
      }
      if (f.at > move.last_sent) continue;
      out.moving_frames += 1.0;
      out.latency.push_back(ms_between(sent_at(f.camera_id), f.at));
      out.reductions.push_back(f.reduction);
    }
  }
  return out;
}

// The PSNR of each sampled reduced frame, stretched to the full size bilinearly, against the
// full frame of the same camera.
absl::StatusOr<std::vector<double>> reduced_frames_psnr(const Connection& connection,
                                                        const v1::RenderSettings& settings,
                                                        const std::vector<Sample>& samples) {
  std::vector<double> psnrs;
  for (const Sample& s : samples) {
    v1::RenderFrameRequest request;
    *request.mutable_camera() = wire::to_proto(s.camera);
    *request.mutable_settings() = settings;
    request.mutable_format()->set_encoding(v1::ENCODING_RAW_RGBA8);
    v1::Frame full;
    auto c = connection.context(std::chrono::seconds(60));
    if (absl::Status st = to_status(connection.stub().RenderFrame(c.get(), request, &full));
        !st.ok()) {
      return st;
    }
    absl::StatusOr<std::vector<std::uint8_t>> rgba = decode_rgba8(full);
    if (!rgba.ok()) return rgba.status();
    absl::StatusOr<double> db =
        scene::psnr(scene::resize_bilinear(s.image, full.width(), full.height()),
                    rgb_of(*rgba, full.width(), full.height()));
    if (!db.ok()) return db.status();
    psnrs.push_back(*db);
  }
  return psnrs;
}

void print_motion(const MotionOptions& m, const v1::SceneInfo& info, std::size_t moves,
                  const MotionFigures& f, const std::vector<double>& psnrs) {
  const double fps = f.moving_frames / std::max(f.moving_s, 1e-9);
  const auto p = [](const std::vector<double>& v, double q) {
    return v.empty() ? -1.0 : percentile(v, q);
  };
  if (m.json) {
    fmt::print("{}\n", nlohmann::json{{"width", m.width},
                                      {"height", m.height},
                                      {"workers", info.cells_size()},
                                      {"encoding", m.encoding},
                                      {"updates_per_s", m.updates_per_s},
                                      {"moves", moves},
                                      {"moving_fps", fps},
                                      {"moving_frames", f.moving_frames},
                                      {"latency_p50_ms", p(f.latency, 0.5)},
                                      {"latency_p95_ms", p(f.latency, 0.95)},
                                      {"reduction_p50", p(f.reductions, 0.5)},
                                      {"reduction_min", p(f.reductions, 0.0)},
                                      {"reduction_max", p(f.reductions, 1.0)},
                                      {"full_after_last_p50_ms", p(f.full_after, 0.5)},
                                      {"full_after_last_max_ms", p(f.full_after, 1.0)},
                                      {"full_frames", f.full_after.size()},
                                      {"full_encode_transport_p50_ms", p(f.full_costs, 0.5)},
                                      {"psnr_p50_db", p(psnrs, 0.5)},
                                      {"psnr_min_db", p(psnrs, 0.0)},
                                      {"psnr_samples", psnrs.size()}}
                           .dump());
    return;
  }
  fmt::print(
      "| size | workers | encoding | moving frames/s | latency p50 ms | p95 ms | "
      "reduction p50 (min-max) | full frame after the last update p50 / max ms | "
      "full frame encode + transport ms | reduced frames' PSNR p50 (min) dB |\n"
      "|---|---|---|---|---|---|---|---|---|---|\n");
  fmt::print(
      "| {}x{} | {} | {} | {:.1f} | {:.1f} | {:.1f} | {:.2f} ({:.2f}-{:.2f}) | {:.0f} / "
      "{:.0f} | {:.1f} | {:.1f} ({:.1f}) |\n",
      m.width, m.height, info.cells_size(), m.encoding, fps, p(f.latency, 0.5), p(f.latency, 0.95),
      p(f.reductions, 0.5), p(f.reductions, 0.0), p(f.reductions, 1.0), p(f.full_after, 0.5),
      p(f.full_after, 1.0), p(f.full_costs, 0.5), p(psnrs, 0.5), p(psnrs, 0.0));
}

}  // namespace

int motion_bench(const Connection& connection, const v1::SceneInfo& info, const MotionOptions& m,
                 const v1::RenderSettings& settings) {
  const auto fail = [](const absl::Status& status) {
    fmt::print(stderr, "shardcast bench --motion: {}\n", describe(status));
    return 1;
  };
  absl::StatusOr<v1::Encoding> encoding = wire::parse_encoding(m.encoding);
  if (!encoding.ok() || *encoding == v1::ENCODING_EXR) {
    return fail(
        absl::InvalidArgumentError(fmt::format("--encoding {}: not png, jpeg or raw", m.encoding)));
  }
  const scene::Bounds3d box = wire::from_proto(info.bounds());

  auto context = connection.context();
  auto stream = connection.stub().Interact(context.get());
  std::mutex mutex;
  std::condition_variable arrived;
  std::vector<Received> frames;
  std::map<std::uint64_t, Clock::time_point> sent;
  std::map<std::uint64_t, scene::Camera> cameras;
  std::vector<Sample> samples;
  absl::Status read_error;
  std::thread reader([&] {
    v1::Frame frame;
    // The PSNR samples: a uniform choice among the reduced frames, however many arrive
    // (reservoir sampling; a fixed seed, so that a run's choice can be repeated).
    std::mt19937 pick(1);
    int reduced_seen = 0;
    while (stream->Read(&frame)) {
      const Clock::time_point at = Clock::now();
      absl::StatusOr<std::vector<std::uint8_t>> rgba = decode_rgba8(frame);
      std::lock_guard lock(mutex);
      if (!rgba.ok()) {
        read_error = rgba.status();
        break;
      }
      frames.push_back({frame.camera_id(), frame.reduction(), at, frame.stats().server_ms(),
                        frame.stats().encode_ms()});
      if (frame.reduction() > 1.0 && m.psnr_samples > 0) {
        const bool filling = static_cast<int>(samples.size()) < m.psnr_samples;
        const int slot = filling ? 0 : std::uniform_int_distribution<int>(0, reduced_seen)(pick);
        ++reduced_seen;
        if (filling || slot < m.psnr_samples) {
          Sample sample{cameras[frame.camera_id()], frame.reduction(),
                        rgb_of(*rgba, frame.width(), frame.height())};
          if (filling) {
            samples.push_back(std::move(sample));
          } else {
            samples[static_cast<std::size_t>(slot)] = std::move(sample);
          }
        }
      }
      arrived.notify_all();
    }
    std::lock_guard lock(mutex);
    arrived.notify_all();
  });

  std::vector<Move> moves;
  std::uint64_t id = 0;
  double degrees = 0.0;
  const auto period = std::chrono::duration<double>(1.0 / m.updates_per_s);
  bool writing = true;
  for (int k = 0; k < m.moves && writing; ++k) {
    Move move;
    move.start = Clock::now();
    move.first_id = id + 1;
    const int updates = std::max(1, static_cast<int>(std::lround(m.move_s * m.updates_per_s)));
    for (int i = 0; i < updates; ++i) {
      std::this_thread::sleep_until(move.start +
                                    std::chrono::duration_cast<Clock::duration>(period * i));
      degrees += m.degrees_per_s / m.updates_per_s;
      v1::InteractRequest update;
      update.set_camera_id(++id);
      const scene::Camera camera = turned_camera(box, degrees, m.width, m.height);
      *update.mutable_camera() = wire::to_proto(camera);
      *update.mutable_settings() = settings;
      update.mutable_format()->set_encoding(*encoding);
      update.set_target_frame_ms(m.target_frame_ms);
      update.set_max_reduction(m.max_reduction);
      update.set_rest_ms(m.rest_ms);
      {
        std::lock_guard lock(mutex);
        sent[id] = Clock::now();
        cameras[id] = camera;
      }
      if (!stream->Write(update)) {
        writing = false;
        break;
      }
    }
    move.last_id = id;
    {
      std::unique_lock lock(mutex);
      move.last_sent = sent[id];
      const bool full = arrived.wait_for(lock, kFullFrameWait, [&] {
        return !frames.empty() && frames.back().camera_id == move.last_id &&
               frames.back().reduction == 1.0;
      });
      if (full) move.full_after_ms = ms_between(move.last_sent, frames.back().at);
    }
    moves.push_back(move);
    std::this_thread::sleep_for(std::chrono::milliseconds(500));  // resting
  }
  stream->WritesDone();
  reader.join();
  if (absl::Status s = to_status(stream->Finish()); !s.ok()) return fail(s);
  if (!read_error.ok()) return fail(read_error);

  const MotionFigures figures = motion_figures(moves, frames, sent);
  absl::StatusOr<std::vector<double>> psnrs = reduced_frames_psnr(connection, settings, samples);
  if (!psnrs.ok()) return fail(psnrs.status());
  if (figures.latency.empty()) return fail(absl::InternalError("no frame arrived while moving"));
  print_motion(m, info, moves.size(), figures, *psnrs);
  if (figures.full_after.size() != moves.size()) {
    fmt::print(stderr, "{} of {} rests brought no full frame within {} s\n",
               moves.size() - figures.full_after.size(), moves.size(), kFullFrameWait.count());
    return 1;
  }
  return 0;
}

}  // namespace shardcast::client
