// shardcast: the command-line client of a shardcast server.
//
//   shardcast [--server HOST:PORT] info [--scene NAME]       the scene and how it is split
//   shardcast status [--wait SECONDS]                         ranks, devices, memory, frames
//   shardcast render [camera flags] [--out DIR]               frames as shardcast-render writes
//   shardcast path (--orbit | --file PATH.json|.csv) --out DIR  numbered frames + timings.csv
//   shardcast bench [--width W --height H --frames N]         Interact latency and frames/s
//
// A server's error is printed with its status code; the exit code is 1 for a failure, 2 for a
// request the server (or this program) refused as invalid.

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "client/cli/camera_path.h"
#include "client/cli/motion_bench.h"
#include "client/connection.h"
#include "proto/convert.h"
#include "scene/cli/camera_flags.h"
#include "scene/image/image_io.h"
#include "scene/timing.h"

namespace shardcast {
namespace {

namespace v1 = shardcast::v1;

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;
constexpr auto kCallDeadline = std::chrono::minutes(10);

int fail(const absl::Status& status) {
  fmt::print(stderr, "shardcast: {}\n", client::describe(status));
  return status.code() == absl::StatusCode::kInvalidArgument ||
                 status.code() == absl::StatusCode::kNotFound
             ? kExitUsage
             : kExitFailure;
}

struct Settings {
  std::string traversal, schedule, strategy;
  std::optional<bool> no_overlap;  // unset: the scene's default
  std::string balance;             // on, off; empty: the scene's default
};

void add_settings_flags(CLI::App& app, Settings& s) {
  app.add_option("--traversal", s.traversal, "dda, pc, acd, eacd or bvh (default: the scene's)");
  app.add_option("--schedule", s.schedule, "single or multipass (default: the scene's)");
  app.add_option("--strategy", s.strategy, "passing or sort-last (default: the scene's)");
  app.add_flag("--no-overlap,!--overlap", s.no_overlap,
               "route rays after each round's whole cast, or (--overlap) beside it (default: "
               "the scene's)");
  app.add_option("--balance", s.balance,
                 "on: split each cell's rays among the workers holding it; off: each cell's "
                 "rays on its own worker (default: the scene's)")
      ->check(CLI::IsMember({"on", "off"}));
}

absl::StatusOr<v1::RenderSettings> to_wire(const Settings& s) {
  // "--traversal kdtree: unknown traversal "kdtree"; expected dda, pc, acd, eacd or bvh".
  const auto refuse = [](std::string_view flag, std::string_view value, const absl::Status& why) {
    return absl::InvalidArgumentError(
        fmt::format("--{} {}: {}", flag, value, std::string(why.message())));
  };
  absl::StatusOr<v1::Traversal> traversal = wire::parse_traversal(s.traversal);
  if (!traversal.ok()) return refuse("traversal", s.traversal, traversal.status());
  absl::StatusOr<v1::Schedule> schedule = wire::parse_schedule(s.schedule);
  if (!schedule.ok()) return refuse("schedule", s.schedule, schedule.status());
  absl::StatusOr<v1::Strategy> strategy = wire::parse_strategy(s.strategy);
  if (!strategy.ok()) return refuse("strategy", s.strategy, strategy.status());
  v1::RenderSettings out;
  out.set_traversal(*traversal);
  out.set_schedule(*schedule);
  out.set_strategy(*strategy);
  if (s.no_overlap) out.set_no_overlap(*s.no_overlap);
  if (!s.balance.empty()) out.set_balance(s.balance == "on");
  return out;
}

std::span<const std::uint8_t> bytes_of(const std::string& data) {
  return {reinterpret_cast<const std::uint8_t*>(data.data()), data.size()};
}

// The open scene's info (GetStatus names it; opening the open scene only returns its info).
absl::StatusOr<v1::SceneInfo> scene_info(const client::Connection& connection,
                                         const std::string& scene) {
  v1::OpenSceneRequest request;
  request.set_scene(scene);
  if (scene.empty()) {
    v1::ServerStatus status;
    auto context = connection.context(kCallDeadline);
    if (grpc::Status s = connection.stub().GetStatus(context.get(), {}, &status); !s.ok()) {
      return client::to_status(s);
    }
    if (status.scene().empty()) return absl::FailedPreconditionError("the server has no scene open");
    request.set_scene(status.scene());
  }
  v1::SceneInfo info;
  auto context = connection.context(kCallDeadline);
  if (grpc::Status s = connection.stub().OpenScene(context.get(), request, &info); !s.ok()) {
    return client::to_status(s);
  }
  return info;
}

// A frame's EXR as NAME.exr and its colour as NAME.png, as shardcast-render writes them.
absl::Status write_frame(const std::filesystem::path& dir, const std::string& stem,
                         const v1::Frame& frame) {
  absl::StatusOr<scene::Frame> decoded = scene::decode_exr(bytes_of(frame.data()));
  if (!decoded.ok()) return decoded.status();
  return scene::write_frame_files(dir, stem, *decoded);
}

absl::Status make_dir(const std::filesystem::path& dir) {
  std::error_code error;
  std::filesystem::create_directories(dir, error);
  if (error) {
    return absl::InternalError(fmt::format("cannot create {}: {}", dir.string(), error.message()));
  }
  return absl::OkStatus();
}

// A resolved setting's name ("eacd"), as the flags spell it.
template <typename WireEnum>
std::string settings_name(WireEnum value) {
  const auto ours = wire::from_proto(value);
  return ours.ok() ? std::string(to_string(*ours)) : "unspecified";
}

int info(const client::Connection& connection, const std::string& scene, const Settings& s) {
  absl::StatusOr<v1::RenderSettings> defaults = to_wire(s);
  if (!defaults.ok()) return fail(defaults.status());
  absl::StatusOr<v1::SceneInfo> info = scene_info(connection, scene);
  if (!info.ok()) return fail(info.status());
  const v1::Bounds& b = info->bounds();
  fmt::print("scene      {}\ntriangles  {}\nbounds     ({:.4g}, {:.4g}, {:.4g}) .. ({:.4g}, {:.4g}, "
             "{:.4g})\nmax side   {}\ndefaults   {} / {} / {}\n\n",
             info->scene(), info->triangles(), b.min().x(), b.min().y(), b.min().z(), b.max().x(),
             b.max().y(), b.max().z(), info->max_side(),
             settings_name(info->defaults().traversal()),
             settings_name(info->defaults().schedule()),
             settings_name(info->defaults().strategy()));
  fmt::print(
      "| cell | rank | triangles | GPU MiB | of it the hierarchy's | load ms | of it the "
      "hierarchy's build | held by ranks | device |\n|---|---|---|---|---|---|---|---|---|\n");
  for (const v1::CellInfo& c : info->cells()) {
    fmt::print("| {} | {} | {} | {:.1f} | {:.1f} | {:.0f} | {:.0f} | {} | {} |\n", c.cell(),
               c.rank(), c.triangles(), static_cast<double>(c.gpu_bytes()) / (1 << 20),
               static_cast<double>(c.bvh_bytes()) / (1 << 20), c.load_ms(), c.bvh_build_ms(),
               fmt::join(c.holders(), " "), c.device());
  }
  return 0;
}

int status(const client::Connection& connection, int wait_s) {
  if (wait_s > 0) {
    if (absl::Status ready = connection.wait_until_serving(std::chrono::seconds(wait_s));
        !ready.ok()) {
      return fail(ready);
    }
  }
  v1::ServerStatus st;
  auto context = connection.context(kCallDeadline);
  if (grpc::Status s = connection.stub().GetStatus(context.get(), {}, &st); !s.ok()) {
    return fail(client::to_status(s));
  }
  fmt::print("ranks          {} (a master and {} workers)\nscene          {}\nframes served  "
             "{}\nactive streams {}\nserver memory  {:.1f} MiB resident\nrecent frames  {} "
             "(cluster p50 {:.1f} ms, p95 {:.1f} ms)\n\n",
             st.ranks(), st.workers_size(), st.scene(), st.frames_served(), st.active_streams(),
             static_cast<double>(st.resident_bytes()) / (1 << 20), st.recent_size(),
             st.recent_cluster_ms_p50(), st.recent_cluster_ms_p95());
  fmt::print(
      "| rank | triangles | GPU MiB | of it the hierarchy's | replicas of cells | replicas' MiB | "
      "device |\n|---|---|---|---|---|---|---|\n");
  for (const v1::WorkerStatus& w : st.workers()) {
    fmt::print("| {} | {} | {:.1f} | {:.1f} | {} | {:.1f} | {} |\n", w.rank(), w.triangles(),
               static_cast<double>(w.gpu_bytes()) / (1 << 20),
               static_cast<double>(w.bvh_bytes()) / (1 << 20), fmt::join(w.replicas(), " "),
               static_cast<double>(w.replica_bytes()) / (1 << 20), w.device());
  }
  if (st.rank_health_size() > 0) {
    fmt::print("\ncluster        {}{}\n| rank | state | cell | detail |\n|---|---|---|---|\n",
               st.serving() ? "serving" : "not serving",
               st.problem().empty() ? "" : ": " + st.problem());
    for (const v1::RankHealth& h : st.rank_health()) {
      const std::string state = h.state() == v1::RankHealth::OK     ? "ok"
                                : h.state() == v1::RankHealth::LATE ? "late"
                                : h.state() == v1::RankHealth::LOST ? "lost"
                                                                     : "unknown";
      fmt::print("| {} | {} | {} | {} |\n", h.rank(), state,
                 h.cell() < 0 ? std::string("-") : std::to_string(h.cell()), h.detail());
    }
  }
  return 0;
}

int render(const client::Connection& connection, const cli::CameraFlags& flags,
           const Settings& s, const std::filesystem::path& out, bool json) {
  absl::StatusOr<v1::RenderSettings> settings = to_wire(s);
  if (!settings.ok()) return fail(settings.status());
  absl::StatusOr<v1::SceneInfo> info = scene_info(connection, "");
  if (!info.ok()) return fail(info.status());
  absl::StatusOr<std::vector<cli::NamedView>> views =
      cli::resolve_views(flags, wire::from_proto(info->bounds()));
  if (!views.ok()) return fail(views.status());
  if (!out.empty()) {
    if (absl::Status made = make_dir(out); !made.ok()) return fail(made);
  }
  for (const cli::NamedView& view : *views) {
    v1::RenderFrameRequest request;
    *request.mutable_camera() = wire::to_proto(view.camera);
    *request.mutable_settings() = *settings;
    request.mutable_format()->set_encoding(v1::ENCODING_EXR);
    v1::Frame frame;
    auto context = connection.context(kCallDeadline);
    if (grpc::Status st = connection.stub().RenderFrame(context.get(), request, &frame); !st.ok()) {
      return fail(client::to_status(st));
    }
    if (!out.empty()) {
      if (absl::Status written = write_frame(out, view.stem, frame); !written.ok()) {
        return fail(written);
      }
    }
    if (json) {
      fmt::print("{}\n", nlohmann::json{{"view", view.stem},
                                        {"width", frame.width()},
                                        {"height", frame.height()},
                                        {"cluster_ms", frame.stats().cluster_ms()},
                                        {"server_ms", frame.stats().server_ms()},
                                        {"primid_digest",
                                         scene::digest_hex(frame.stats().primid_digest())}}
                             .dump());
    } else {
      fmt::print(stderr, "{}: {}x{} in {:.1f} ms on the cluster\n", view.stem, frame.width(),
                 frame.height(), frame.stats().cluster_ms());
    }
  }
  return 0;
}

// The server's per-frame figures over a run, a sample per frame.
struct StageSamples {
  std::vector<double> cluster, cast, passing, composite, encode, queue, server, imbalance,
      imbalance_cpu;
  void add(const v1::FrameStats& st) {
    cluster.push_back(st.cluster_ms());
    cast.push_back(st.cast_ms());
    passing.push_back(st.passing_ms());
    composite.push_back(st.composite_ms());
    encode.push_back(st.encode_ms());
    queue.push_back(st.queue_ms());
    server.push_back(st.server_ms());
    imbalance.push_back(st.imbalance());
    imbalance_cpu.push_back(st.imbalance_cpu());
  }
};

void progress(std::uint32_t done, std::uint32_t count) {
  constexpr int kWidth = 30;
  const int filled = count == 0 ? kWidth : static_cast<int>(kWidth * done / count);
  fmt::print(stderr, "\r[{}{}] {}/{}", std::string(static_cast<std::size_t>(filled), '#'),
             std::string(static_cast<std::size_t>(kWidth - filled), ' '), done, count);
  if (done == count) fmt::print(stderr, "\n");
}

// Codes a path is asked again for, from its first frame not written: the server went away or
// was recovering from a lost worker.
bool worth_retrying(absl::StatusCode code) {
  return code == absl::StatusCode::kUnavailable || code == absl::StatusCode::kDeadlineExceeded ||
         code == absl::StatusCode::kAborted;
}

struct PathOptions {
  bool orbit = false;          // the standard 36-view orbit (view_KK files)
  std::filesystem::path file;  // or cameras from a .json or .csv file (frame_NNNN files)
  std::uint32_t width = 512, height = 512;  // the orbit's frames
  std::filesystem::path out;
  bool resume = false;  // keep the frames already in `out` and render only the others
  int retries = 5;      // times a failed call is asked again, from the first frame not written
};

// The frames of a path: its cameras (none for the orbit, whose views the server knows), their
// count and names, and those still to write.
struct PathFrames {
  bool orbit = false;
  std::vector<scene::Camera> cameras;
  std::uint32_t count = 0;
  std::vector<std::uint32_t> todo;

  std::string name(std::uint32_t index) const {
    return orbit ? fmt::format("view_{:02d}", index) : fmt::format("frame_{:04d}", index);
  }
};

// With --resume, the frames whose EXR is not in `out` yet; else every one.
absl::StatusOr<PathFrames> path_frames(const PathOptions& p) {
  if (p.orbit == !p.file.empty()) {
    return absl::InvalidArgumentError("give one of --orbit and --file");
  }
  PathFrames frames;
  frames.orbit = p.orbit;
  if (!p.orbit) {
    absl::StatusOr<std::vector<scene::Camera>> read = client::read_camera_path(p.file);
    if (!read.ok()) return read.status();
    frames.cameras = *std::move(read);
  }
  frames.count = p.orbit ? static_cast<std::uint32_t>(scene::kOrbitViews)
                         : static_cast<std::uint32_t>(frames.cameras.size());
  for (std::uint32_t i = 0; i < frames.count; ++i) {
    if (!p.resume || !std::filesystem::exists(p.out / (frames.name(i) + ".exr"))) {
      frames.todo.push_back(i);
    }
  }
  return frames;
}

// A path's timings.csv: a row a frame, the header where the file starts (a resumed path
// appends to its own).
class PathTimings {
 public:
  PathTimings(const std::filesystem::path& out, bool resume)
      : append_(resume && std::filesystem::exists(out / "timings.csv")),
        file_(out / "timings.csv", append_ ? std::ios::app : std::ios::trunc) {
    if (append_) return;
    file_ << "index,name,width,height,received_ms,cluster_ms,cast_ms,passing_ms,composite_ms,"
             "encode_ms,queue_ms,server_ms,max_busy_ms,mean_busy_ms,imbalance,rounds,bytes,"
             "max_cpu_ms,mean_cpu_ms,imbalance_cpu,balanced\n";
  }

  void write(std::uint32_t index, const std::string& name, const v1::Frame& frame,
             double received_ms) {
    const v1::FrameStats& st = frame.stats();
    file_ << fmt::format(
        "{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},"
        "{:.3f},{:.3f},{:.3f},{},{},{:.3f},{:.3f},{:.3f},{}\n",
        index, name, frame.width(), frame.height(), received_ms, st.cluster_ms(), st.cast_ms(),
        st.passing_ms(), st.composite_ms(), st.encode_ms(), st.queue_ms(), st.server_ms(),
        st.max_busy_ms(), st.mean_busy_ms(), st.imbalance(), st.rounds(), frame.data().size(),
        st.max_cpu_ms(), st.mean_cpu_ms(), st.imbalance_cpu(), st.balanced() ? 1 : 0);
    file_.flush();
  }

 private:
  bool append_;
  std::ofstream file_;
};

// What a path's frames took, as they came: between frames, and the server's figures.
struct PathProgress {
  Clock::time_point start = Clock::now();
  Clock::time_point last = start;
  std::vector<double> interval;
  StageSamples stages;
  std::uint32_t written = 0;  // by this run
};

// One RenderPath call for `frames.todo`: each frame that comes written to `out` and timed. The
// call's end, and the frames it did not bring; an error writing a frame ends the path.
struct PathCallEnd {
  absl::Status status;
  std::vector<std::uint32_t> left;
  bool write_failed = false;
};
PathCallEnd call_render_path(const client::Connection& connection, const PathOptions& p,
                             const v1::RenderSettings& settings, const PathFrames& frames,
                             PathTimings& timings, PathProgress& progress_so_far) {
  const std::vector<std::uint32_t>& todo = frames.todo;
  v1::RenderPathRequest request;
  *request.mutable_settings() = settings;
  request.mutable_format()->set_encoding(v1::ENCODING_EXR);
  if (frames.orbit) {
    request.mutable_orbit()->set_width(p.width);
    request.mutable_orbit()->set_height(p.height);
    for (std::uint32_t i : todo) request.mutable_orbit()->add_views(i);
  } else {
    for (std::uint32_t i : todo) {
      *request.mutable_cameras()->add_cameras() = wire::to_proto(frames.cameras[i]);
    }
  }
  auto context = connection.context(kCallDeadline);
  std::unique_ptr<grpc::ClientReader<v1::PathFrame>> reader =
      connection.stub().RenderPath(context.get(), request);
  v1::PathFrame frame;
  std::vector<bool> done(todo.size(), false);
  while (reader->Read(&frame)) {
    if (frame.index() >= todo.size()) continue;  // not a frame this call asked for
    const std::uint32_t index = todo[frame.index()];
    const double received_ms = milliseconds_since(progress_so_far.last);
    progress_so_far.last = Clock::now();
    const std::string name = frames.name(index);
    if (absl::Status written = write_frame(p.out, name, frame.frame()); !written.ok()) {
      context->TryCancel();
      reader->Finish();
      return {written, {}, true};
    }
    done[frame.index()] = true;
    ++progress_so_far.written;
    timings.write(index, name, frame.frame(), received_ms);
    progress_so_far.interval.push_back(received_ms);
    progress_so_far.stages.add(frame.frame().stats());
    progress(frames.count - static_cast<std::uint32_t>(todo.size()) + progress_so_far.written,
             frames.count);
  }
  PathCallEnd end{client::to_status(reader->Finish()), {}, false};
  for (std::size_t k = 0; k < todo.size(); ++k) {
    if (!done[k]) end.left.push_back(todo[k]);
  }
  return end;
}

int path(const client::Connection& connection, const PathOptions& p, const Settings& s) {
  absl::StatusOr<v1::RenderSettings> settings = to_wire(s);
  if (!settings.ok()) return fail(settings.status());
  absl::StatusOr<PathFrames> frames = path_frames(p);
  if (!frames.ok()) return fail(frames.status());
  if (absl::Status made = make_dir(p.out); !made.ok()) return fail(made);
  const std::uint32_t count = frames->count;
  PathTimings timings(p.out, p.resume);
  if (frames->todo.size() < count) {
    fmt::print(stderr, "resuming: {} of {} frames are in {} already\n", count - frames->todo.size(),
               count, p.out.string());
  }
  PathProgress so_far;
  int failed_calls = 0;
  for (auto backoff = std::chrono::seconds(1); !frames->todo.empty();) {
    PathCallEnd end = call_render_path(connection, p, *settings, *frames, timings, so_far);
    if (end.write_failed) return fail(end.status);
    if (end.status.ok() && end.left.empty()) break;
    const absl::Status failure =
        end.status.ok() ? absl::DataLossError(fmt::format("the server ended the path with {} "
                                                          "frames unsent",
                                                          end.left.size()))
                        : end.status;
    if (!worth_retrying(failure.code()) || failed_calls >= p.retries) {
      fmt::print(stderr, "\n{} frame{} not written (the first: {}); --resume goes on from there\n",
                 end.left.size(), end.left.size() == 1 ? "" : "s", frames->name(end.left.front()));
      return fail(failure);
    }
    ++failed_calls;
    fmt::print(stderr, "\n{} failed: {}; asking again in {} s for the {} frames left\n",
               frames->name(end.left.front()), std::string(failure.message()), backoff.count(),
               end.left.size());
    std::this_thread::sleep_for(backoff);
    backoff = std::min(2 * backoff, std::chrono::seconds(16));
    frames->todo = std::move(end.left);
  }
  fmt::print("{} frames written to {} (timings in {}){}\n", so_far.written, p.out.string(),
             (p.out / "timings.csv").string(),
             failed_calls > 0 ? fmt::format("; {} calls failed and were retried", failed_calls)
                              : std::string());
  const double seconds = milliseconds_since(so_far.start) / 1000.0;
  const StageSamples& stages = so_far.stages;
  fmt::print(
      "\nmedians over the path (ms):\n| frames/s | between frames | cluster | cast | "
      "passing | composite | encode | server | imbalance (busy) | imbalance (cpu) |\n"
      "|---|---|---|---|---|---|---|---|---|---|\n"
      "| {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.2f} | {:.1f} | {:.1f} | {:.2f} | "
      "{:.2f} |\n",
      static_cast<double>(so_far.written) / seconds, percentile(so_far.interval, 0.5),
      percentile(stages.cluster, 0.5), percentile(stages.cast, 0.5),
      percentile(stages.passing, 0.5), percentile(stages.composite, 0.5),
      percentile(stages.encode, 0.5), percentile(stages.server, 0.5),
      percentile(stages.imbalance, 0.5), percentile(stages.imbalance_cpu, 0.5));
  return 0;
}

struct BenchOptions {
  std::uint32_t width = 256, height = 256;
  int frames = 60;
  int warmup = 3;
  std::string encoding = "jpeg";
  int burst = 0;
  bool json = false;
  // Camera k is the standard orbit's view k mod 36 rather than a degree a frame.
  bool orbit_views = false;
  double seconds = 0.0;  // > 0: the timed frames end after this long, whatever --frames says
  // shardcast-render --orbit --json lines for the same size: every frame's primid digest is
  // checked against its view's.
  std::filesystem::path check;
};

// Closed loop over one Interact stream: camera k is sent when frame k-1 has been decoded, the
// camera turning about the scene's centre; latency is camera sent to frame decoded.
// Every view's primid digest in `path` (shardcast-render --orbit --json lines), by view stem.
absl::StatusOr<std::map<std::string, std::string>> read_expected_digests(
    const std::filesystem::path& path) {
  std::map<std::string, std::string> expected;
  std::ifstream lines(path);
  if (!lines) return absl::NotFoundError(fmt::format("cannot read {}", path.string()));
  for (std::string line; std::getline(lines, line);) {
    const nlohmann::json j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_object() && j.contains("view") && j.contains("primid_digest")) {
      expected[j["view"]] = j["primid_digest"];
    }
  }
  return expected;
}

// What a bench measured: per timed frame its latency, the server's stages, the transport and
// the decode; the frames that failed, were wrong or came late from a recovery; the burst's end.
struct BenchFigures {
  std::vector<double> latency, transport, decode;
  StageSamples stages;
  double elapsed_s = 0.0;
  int failed_frames = 0;
  int wrong_frames = 0;
  int recovered_frames = 0;
  std::uint64_t burst_last = 0, burst_frames = 0;
  double rss_before = 0.0, rss_after = 0.0;
};

void print_bench(const BenchOptions& b, const v1::SceneInfo& info, bool checked, int total,
                 const BenchFigures& f) {
  const double fps = static_cast<double>(f.latency.size()) / f.elapsed_s;
  const double p50 = percentile(f.latency, 0.5);
  const auto share = [&](const std::vector<double>& stage) {
    return fmt::format("{:.1f} ({:.0f}%)", percentile(stage, 0.5),
                       100.0 * percentile(stage, 0.5) / p50);
  };
  if (b.json) {
    fmt::print("{}\n", nlohmann::json{{"width", b.width},
                                      {"height", b.height},
                                      {"workers", info.cells_size()},
                                      {"frames", f.latency.size()},
                                      {"failed_frames", f.failed_frames},
                                      {"wrong_frames", f.wrong_frames},
                                      {"checked", checked},
                                      {"recovered_frames", f.recovered_frames},
                                      {"latency_max_ms", percentile(f.latency, 1.0)},
                                      {"encoding", b.encoding},
                                      {"fps", fps},
                                      {"latency_p50_ms", p50},
                                      {"latency_p95_ms", percentile(f.latency, 0.95)},
                                      {"cluster_p50_ms", percentile(f.stages.cluster, 0.5)},
                                      {"cast_p50_ms", percentile(f.stages.cast, 0.5)},
                                      {"passing_p50_ms", percentile(f.stages.passing, 0.5)},
                                      {"composite_p50_ms", percentile(f.stages.composite, 0.5)},
                                      {"encode_p50_ms", percentile(f.stages.encode, 0.5)},
                                      {"queue_p50_ms", percentile(f.stages.queue, 0.5)},
                                      {"transport_p50_ms", percentile(f.transport, 0.5)},
                                      {"decode_p50_ms", percentile(f.decode, 0.5)},
                                      {"burst", b.burst},
                                      {"burst_frames", f.burst_frames},
                                      {"burst_last_camera", f.burst_last},
                                      {"server_rss_before_mib", f.rss_before},
                                      {"server_rss_after_mib", f.rss_after}}
                           .dump());
    return;
  }
  fmt::print(
      "| size | workers | encoding | frames/s | latency p50 ms | p95 ms | cast | passing "
      "| composite | encode | queue | transport | decode |\n"
      "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  fmt::print("| {}x{} | {} | {} | {:.1f} | {:.1f} | {:.1f} | {} | {} | {} | {} | {} | {} | {} |\n",
             b.width, b.height, info.cells_size(), b.encoding, fps, p50,
             percentile(f.latency, 0.95), share(f.stages.cast), share(f.stages.passing),
             share(f.stages.composite), share(f.stages.encode), share(f.stages.queue),
             share(f.transport), share(f.decode));
  if (f.wrong_frames > 0) {
    fmt::print("{} frames differ from the offline render of their cameras\n", f.wrong_frames);
  }
  if (f.failed_frames > 0 || f.recovered_frames > 0) {
    fmt::print(
        "{} frames failed (their streams opened again); {} came late from a cluster that "
        "lost a worker and recovered; the slowest took {:.0f} ms\n",
        f.failed_frames, f.recovered_frames, percentile(f.latency, 1.0));
  }
  if (b.burst > 0) {
    fmt::print(
        "burst of {} updates: {} frames, the last for camera {} (sent {}); server memory "
        "{:.1f} -> {:.1f} MiB\n",
        b.burst, f.burst_frames, f.burst_last, total + b.burst, f.rss_before, f.rss_after);
  }
}

int bench(const client::Connection& connection, const BenchOptions& b, const Settings& s) {
  absl::StatusOr<v1::RenderSettings> settings = to_wire(s);
  if (!settings.ok()) return fail(settings.status());
  const absl::StatusOr<v1::Encoding> encoding = wire::parse_encoding(b.encoding);
  if (!encoding.ok() || *encoding == v1::ENCODING_EXR) {
    return fail(
        absl::InvalidArgumentError(fmt::format("--encoding {}: not png, jpeg or raw", b.encoding)));
  }
  absl::StatusOr<v1::SceneInfo> info = scene_info(connection, "");
  if (!info.ok()) return fail(info.status());
  const scene::Bounds3d box = wire::from_proto(info->bounds());

  auto context = connection.context();
  auto stream = connection.stub().Interact(context.get());
  // A stream that fails (the server lost a worker and could not recover in time, or went away)
  // counts its frame as failed and is opened again, a few times.
  BenchFigures f;
  constexpr int kMostFailedFrames = 5;
  const auto reopen = [&]() -> absl::Status {
    const absl::Status why = client::to_status(stream->Finish());
    ++f.failed_frames;
    fmt::print(stderr, "a frame failed: {}\n", why.ok() ? "the stream ended" : why.ToString());
    if (f.failed_frames > kMostFailedFrames || (!why.ok() && !worth_retrying(why.code()))) {
      return why.ok() ? absl::InternalError("the stream ended early") : why;
    }
    std::this_thread::sleep_for(std::chrono::seconds(1));
    context = connection.context();
    stream = connection.stub().Interact(context.get());
    return absl::OkStatus();
  };
  std::map<std::string, std::string> expected_digest;  // by view stem
  if (!b.check.empty()) {
    absl::StatusOr<std::map<std::string, std::string>> read = read_expected_digests(b.check);
    if (!read.ok()) return fail(read.status());
    expected_digest = *std::move(read);
  }
  const auto camera_at = [&](std::uint64_t k) {
    if (b.orbit_views) {
      return scene::orbit_camera(box, static_cast<int>(k % scene::kOrbitViews), b.width, b.height);
    }
    // Between orbit views: a degree a frame, so every frame is a new view.
    return client::turned_camera(box, static_cast<double>(k), b.width, b.height);
  };
  v1::Frame frame;
  const int total = b.warmup + b.frames;
  Clock::time_point timed_start = Clock::now();
  for (int k = 1; k <= total; ++k) {
    if (k == b.warmup + 1) timed_start = Clock::now();
    if (b.seconds > 0.0 && k > b.warmup && milliseconds_since(timed_start) > 1000.0 * b.seconds) {
      break;
    }
    v1::InteractRequest update;
    update.set_camera_id(static_cast<std::uint64_t>(k));
    *update.mutable_camera() = wire::to_proto(camera_at(static_cast<std::uint64_t>(k)));
    *update.mutable_settings() = *settings;
    update.mutable_format()->set_encoding(*encoding);
    // Every frame full: the frames this bench times and checks are those of RenderFrame.
    update.set_max_reduction(1.0);
    const Clock::time_point sent = Clock::now();
    if (!stream->Write(update) || !stream->Read(&frame)) {
      if (absl::Status reopened = reopen(); !reopened.ok()) return fail(reopened);
      continue;
    }
    f.recovered_frames += frame.stats().recovered() ? 1 : 0;
    if (b.orbit_views && !expected_digest.empty()) {
      const std::string view =
          fmt::format("view_{:02d}", static_cast<std::uint64_t>(k) % scene::kOrbitViews);
      const auto want = expected_digest.find(view);
      if (want == expected_digest.end() ||
          scene::digest_hex(frame.stats().primid_digest()) != want->second) {
        if (f.wrong_frames++ == 0) {
          fmt::print(stderr, "frame {} ({}): primid digest {} where {} was expected\n", k, view,
                     scene::digest_hex(frame.stats().primid_digest()),
                     want == expected_digest.end() ? "none" : want->second);
        }
      }
    }
    const Clock::time_point decode_start = Clock::now();
    absl::StatusOr<std::vector<std::uint8_t>> rgba = client::decode_rgba8(frame);
    if (!rgba.ok()) return fail(rgba.status());
    if (k <= b.warmup) continue;
    const double total_ms = milliseconds_since(sent);
    const v1::FrameStats& st = frame.stats();
    f.latency.push_back(total_ms);
    f.stages.add(st);
    f.decode.push_back(milliseconds_since(decode_start));
    f.transport.push_back(std::max(0.0, total_ms - st.server_ms() - f.decode.back()));
  }
  f.elapsed_s = milliseconds_since(timed_start) / 1000.0;
  if (b.burst > 0 && f.failed_frames == 0) {
    const auto rss = [&] {
      v1::ServerStatus st;
      auto c = connection.context(kCallDeadline);
      connection.stub().GetStatus(c.get(), {}, &st);
      return static_cast<double>(st.resident_bytes()) / (1 << 20);
    };
    f.rss_before = rss();
    std::thread reader([&] {
      v1::Frame burst_frame;
      while (stream->Read(&burst_frame)) {
        ++f.burst_frames;
        f.burst_last = burst_frame.camera_id();
      }
    });
    for (int i = 1; i <= b.burst; ++i) {
      v1::InteractRequest update;
      update.set_camera_id(static_cast<std::uint64_t>(total + i));
      *update.mutable_camera() = wire::to_proto(camera_at(static_cast<std::uint64_t>(total + i)));
      *update.mutable_settings() = *settings;
      update.mutable_format()->set_encoding(*encoding);
      update.set_max_reduction(1.0);
      if (!stream->Write(update)) break;
    }
    stream->WritesDone();
    reader.join();
    f.rss_after = rss();
  } else {
    stream->WritesDone();
    while (stream->Read(&frame)) {
    }
  }
  if (grpc::Status st = stream->Finish(); !st.ok()) return fail(client::to_status(st));
  if (f.latency.empty()) return fail(absl::InternalError("no frame was timed"));
  print_bench(b, *info, !expected_digest.empty(), total, f);
  return f.wrong_frames > 0 ? 1 : 0;
}

}  // namespace
}  // namespace shardcast

int main(int argc, char** argv) {
  using namespace shardcast;
  CLI::App app{"shardcast: the client of a shardcast render server"};
  app.require_subcommand(1);
  client::ConnectOptions connect;
  client::add_connect_flags(app, connect);

  Settings settings;
  std::string scene;
  auto* info_cmd = app.add_subcommand("info", "the open scene (or --scene NAME, opened)");
  info_cmd->add_option("--scene", scene, "open this scene (under the server's scene root)");
  add_settings_flags(*info_cmd, settings);

  int wait_s = 0;
  auto* status_cmd = app.add_subcommand("status", "ranks, devices, memory and recent frames");
  status_cmd->add_option("--wait", wait_s, "wait up to this many seconds for the server to serve");

  cli::CameraFlags camera;
  std::filesystem::path out;
  bool json = false;
  auto* render_cmd = app.add_subcommand("render", "render views into --out as NAME.png/.exr");
  cli::add_camera_flags(*render_cmd, camera);
  add_settings_flags(*render_cmd, settings);
  render_cmd->add_option("--out", out, "write NAME.png and NAME.exr here");
  render_cmd->add_flag("--json", json, "a JSON line per view on stdout");

  PathOptions p;
  auto* path_cmd = app.add_subcommand("path", "a camera path into numbered frames + timings.csv");
  path_cmd->add_flag("--orbit", p.orbit, "the standard 36-view orbit (view_KK files)");
  path_cmd->add_option("--file", p.file, "cameras from a .json or .csv file (frame_NNNN files)");
  path_cmd->add_option("--width", p.width, "orbit frame width")->capture_default_str();
  path_cmd->add_option("--height", p.height, "orbit frame height")->capture_default_str();
  path_cmd->add_option("--out", p.out, "output folder")->required();
  path_cmd->add_flag("--resume", p.resume,
                     "keep the frames already in --out and render only the others");
  path_cmd->add_option("--retries", p.retries,
                       "times a failed call is asked again (the server gone or recovering), from "
                       "the first frame not written, waiting 1, 2, 4... s between")
      ->capture_default_str()
      ->check(CLI::Range(0, 100));
  add_settings_flags(*path_cmd, settings);

  BenchOptions b;
  auto* bench_cmd = app.add_subcommand("bench", "Interact latency and frames/s");
  bench_cmd->add_option("--width", b.width)->capture_default_str();
  bench_cmd->add_option("--height", b.height)->capture_default_str();
  bench_cmd->add_option("--frames", b.frames, "timed frames")->capture_default_str()
      ->check(CLI::PositiveNumber);
  bench_cmd->add_option("--warmup", b.warmup, "untimed frames first")->capture_default_str();
  bench_cmd->add_option("--encoding", b.encoding, "jpeg, png or raw")->capture_default_str();
  bench_cmd->add_option("--burst", b.burst,
                        "then send this many updates at once and report server memory");
  bench_cmd->add_flag("--json", b.json, "one JSON line instead of the table");
  bench_cmd->add_option("--seconds", b.seconds,
                        "end the timed frames after this many seconds (0: after --frames)")
      ->check(CLI::NonNegativeNumber);
  bench_cmd->add_flag("--orbit-views", b.orbit_views,
                      "camera k is the standard orbit's view k mod 36 (default: a degree a frame)");
  bench_cmd->add_option("--check", b.check,
                        "with --orbit-views: shardcast-render --orbit --json lines of the same "
                        "size; every frame's primid digest is checked against its view's");
  bool motion = false;
  client::MotionOptions motion_options;
  bench_cmd->add_flag("--motion", motion,
                      "interactive quality instead: the camera moves at --rate updates a second "
                      "for --move-s, then rests, --moves times; frames are reduced while it "
                      "moves (--width/--height default 640x480, --encoding raw)");
  bench_cmd->add_option("--rate", motion_options.updates_per_s, "--motion: updates a second")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 1000.0));
  bench_cmd->add_option("--move-s", motion_options.move_s, "--motion: seconds a movement lasts")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 600.0));
  bench_cmd->add_option("--moves", motion_options.moves, "--motion: movements, each then resting")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  bench_cmd->add_option("--target-ms", motion_options.target_frame_ms,
                        "--motion: the frame time asked for while moving (0: the server's, 50)");
  bench_cmd->add_option("--max-reduction", motion_options.max_reduction,
                        "--motion: the coarsest reduction allowed (0: the server's, 8)");
  bench_cmd->add_option("--rest-ms", motion_options.rest_ms,
                        "--motion: the rest before the full frame (0: the server's, 100)");
  bench_cmd->add_option("--psnr-samples", motion_options.psnr_samples,
                        "--motion: reduced frames compared with their full frames")
      ->capture_default_str()
      ->check(CLI::Range(0, 1000));
  add_settings_flags(*bench_cmd, settings);

  CLI11_PARSE(app, argc, argv);
  absl::StatusOr<client::Connection> connection = client::Connection::open(connect);
  if (!connection.ok()) return fail(connection.status());
  if (info_cmd->parsed()) return info(*connection, scene, settings);
  if (status_cmd->parsed()) return status(*connection, wait_s);
  if (render_cmd->parsed()) return render(*connection, camera, settings, out, json);
  if (path_cmd->parsed()) return path(*connection, p, settings);
  if (motion) {
    absl::StatusOr<v1::RenderSettings> wire_settings = to_wire(settings);
    if (!wire_settings.ok()) return fail(wire_settings.status());
    absl::StatusOr<v1::SceneInfo> info = scene_info(*connection, "");
    if (!info.ok()) return fail(info.status());
    if (!bench_cmd->get_option("--width")->empty()) motion_options.width = b.width;
    if (!bench_cmd->get_option("--height")->empty()) motion_options.height = b.height;
    if (!bench_cmd->get_option("--encoding")->empty()) motion_options.encoding = b.encoding;
    motion_options.json = b.json;
    return client::motion_bench(*connection, *info, motion_options, *wire_settings);
  }
  return bench(*connection, b, settings);
}
