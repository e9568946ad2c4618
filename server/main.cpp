// shardcast-server: rank 0 of the MPI job, the cluster's master.
//
//   mpiexec -n 1 shardcast-server --scene-root DIR --scene NAME [--listen HOST:PORT]
//           : -n N shardcast-worker                      (the gRPC service, until SIGTERM)
//   mpiexec -n 1 shardcast-server --batch SCENE.ply [camera flags] [--out DIR] [--json]
//           : -n N shardcast-worker                      (render and exit)
//
// Batch mode renders the cameras on the cluster and exits, with the outputs of shardcast-render
// (view_KK / NAME / camera .png and .exr, one JSON line per view). Comma-separated
// --traversal/--schedule/--strategy lists render every combination in one launch (outputs then
// go to DIR/TRAVERSAL-SCHEDULE-STRATEGY/). Exit codes: 0 success, 1 a failure (scene, worker,
// frame), 2 a rejected option or camera; every rank ends with the master.

#include <mpi.h>
#include <pthread.h>
#include <signal.h>

#include <fmt/format.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "gpu/upload_plan.h"
#include "proto/convert.h"
#include "scene/bsp.h"
#include "scene/cli/camera_flags.h"
#include "scene/image/image_io.h"
#include "scene/timing.h"
#include "server/master.h"
#include "server/work_costs.h"
#include "server/mpi_cluster.h"
#include "server/serve.h"
#include "worker/transport.h"

namespace shardcast {
namespace {

constexpr int kExitFailure = 1;
constexpr int kExitUsage = 2;
// The job did all it was asked, but worker ranks were lost on the way (README, "What survives
// failures").
constexpr int kExitWorkersLost = 3;

struct Options {
  bool batch = false;
  std::filesystem::path scene_path;
  cli::CameraFlags camera;
  // Batch mode renders each; the service takes the first as its default. Both default to the
  // traversal that is fastest here and costs no empty-space map (docs/results.md).
  std::vector<std::string> traversals;
  std::vector<std::string> schedules;
  std::vector<std::string> strategies;
  std::vector<std::string> balance;  // "on", "off"
  std::vector<std::string> local_continuation;  // "on", "off"
  std::string leaves = "auto";  // per worker's cell: "auto" or a count
  std::string leaf_migration = "on";
  server::ServeOptions serve;
  std::filesystem::path out;
  bool json = false;
  std::string worker_memory = "256MiB";
  bool no_overlap = false;
  bool count_work = false;  // the batch's frames count their walks (FrameRequest::count_work)
  std::filesystem::path work_costs;      // weights the counted work (worker/counted_work.h)
  std::filesystem::path fit_work_costs;  // fits them to this batch's frames, and writes them
  bool summary = false;
  bool send_parts = false;
  double grid_density = scene::GridOptions{}.density;
  bool no_rebase = false;
  std::uint32_t plane_move_window = server::ClusterOptions{}.plane_move_window;
  double plane_move_above = server::ClusterOptions{}.plane_move_above;
  std::uint32_t plane_move_payback = server::ClusterOptions{}.plane_move_payback;
  double worker_timeout = server::ClusterOptions{}.worker_timeout_s;
  double worker_hang = server::ClusterOptions{}.worker_hang_s;
};

int fail(int code, std::string_view message) {
  fmt::print(stderr, "shardcast-server: {}\n", message);
  return code;
}

struct Combination {
  gpu::FrameSettings settings;
  worker::Strategy strategy;
  bool balance = true;
  bool continue_locally = true;
  // "dda-single-passing", "dda-single-passing-unbalanced", "dda-single-passing-nolocal"
  std::string name;
};

// Max over mean of the ranks' CPU time outside the round exchanges (cast and route).
double imbalance_work_cpu(const server::ClusterFrameStats& stats) {
  double most = 0.0, total = 0.0;
  for (const worker::CellReport& r : stats.cells) {
    most = std::max(most, r.work_cpu_ms());
    total += r.work_cpu_ms();
  }
  return total > 0.0 ? most * static_cast<double>(stats.cells.size()) / total : 1.0;
}

// Each rank's rounds of counted work, as worker::frame_work takes them.
std::vector<std::vector<worker::RoundWork>> round_work_of(const server::ClusterFrameStats& stats) {
  std::vector<std::vector<worker::RoundWork>> out;
  for (const worker::CellReport& r : stats.cells) out.push_back(r.rounds);
  return out;
}

nlohmann::json frame_json(const cli::NamedView& view, const Combination& c, bool overlap,
                          const server::ClusterFrameStats& stats, const scene::Frame& frame,
                          const worker::FrameWork* work) {
  nlohmann::json ranks = nlohmann::json::array();
  for (std::size_t cell = 0; cell < stats.cells.size(); ++cell) {
    const worker::CellReport& r = stats.cells[cell];
    nlohmann::json cells = nlohmann::json::array();
    for (const worker::CellWork& w : r.work) {
      cells.push_back({{"cell", w.cell}, {"rays_in", w.rays_in}, {"cpu_ms", w.cpu_ms}});
    }
    nlohmann::json rounds = nlohmann::json::array();
    for (const worker::RoundWork& w : r.rounds) {
      rounds.push_back({{"rays_cast", w.rays_cast},
                        {"band_casts", w.band_casts},
                        {"rows_cast", w.rows_cast},
                        {"hits", w.hits},
                        {"pixels_routed", w.pixels_routed},
                        {"rays_sent", w.rays_sent},
                        {"rays_continued", w.rays_continued},
                        {"rays_received", w.rays_received},
                        {"steps", w.steps},
                        {"visits", w.visits},
                        {"tests", w.tests}});
    }
    ranks.push_back({{"rank", cell + 1},
                     {"cast_ms", r.frame.cast_ms},
                     {"idle_ms", r.idle_ms},
                     {"routing_ms", r.frame.routing_ms},
                     {"upload_ms", r.frame.upload_ms},
                     {"busy_ms", r.busy_ms},
                     {"cpu_ms", r.cpu_ms},
                     {"wait_cpu_ms", r.wait_cpu_ms},
                     {"work_cpu_ms", r.work_cpu_ms()},
                     {"rays_in", r.frame.rays_in},
                     {"rays_hit", r.frame.rays_hit},
                     {"rays_left", r.frame.rays_left},
                     {"rays_passed", r.frame.rays_passed},
                     {"bytes_sent", r.bytes_sent},
                     {"messages_sent", r.messages_sent},
                     {"rounds", r.frame.rounds},
                     {"cells", cells},
                     {"round_work", rounds}});
    if (work) ranks.back()["work_ms"] = work->rank_ms[cell];
    if (cell < stats.held_bytes.size()) {
      ranks.back()["held_bytes"] = stats.held_bytes[cell];
      ranks.back()["own_leaves"] = stats.own_leaves[cell];
    }
  }
  nlohmann::json line = {{"view", view.stem},
                         {"width", view.camera.width},
                         {"height", view.camera.height},
                         {"traversal", scene::to_string(c.settings.traversal)},
                         {"schedule", gpu::to_string(c.settings.schedule)},
                         {"strategy", worker::to_string(c.strategy)},
                         {"overlap", overlap},
                         {"balance", c.balance},
                         {"local_continuation", c.continue_locally},
                         {"balanced", stats.balanced},
                         {"workers", stats.cells.size()},
                         {"frame_ms", stats.frame_ms},
                         {"plan_ms", stats.plan_ms},
                         {"planes_moved", stats.planes_moved},
                         {"plane_move_ms", stats.plane_move_ms},
                         {"replicas_moved", stats.replicas_moved},
                         {"replica_move_ms", stats.replica_move_ms},
                         {"leaves_migrated", stats.leaves_migrated},
                         {"recovered", stats.recovered},
                         {"recovery_ms", stats.recovery_ms},
                         {"composite_ms", stats.composite_ms},
                         {"rounds", stats.rounds},
                         {"rays_started", stats.rays_started},
                         {"rays_ended", stats.rays_ended},
                         {"max_busy_ms", stats.max_busy_ms},
                         {"mean_busy_ms", stats.mean_busy_ms},
                         {"imbalance", stats.imbalance()},
                         {"max_cpu_ms", stats.max_cpu_ms},
                         {"mean_cpu_ms", stats.mean_cpu_ms},
                         {"imbalance_cpu", stats.imbalance_cpu()},
                         {"imbalance_work_cpu", imbalance_work_cpu(stats)},
                         {"primid_digest", scene::digest_hex(scene::primid_digest(frame))},
                         {"z_digest", scene::digest_hex(scene::z_digest(frame))},
                         {"ranks", ranks}};
  if (work) {
    line["imbalance_work"] = work->imbalance_work;
    line["imbalance_rounds"] = work->imbalance_rounds;
  }
  return line;
}

// Who holds which cells, for --json: one line before the frames.
nlohmann::json placement_json(const server::Master& master) {
  nlohmann::json workers = nlohmann::json::array();
  for (std::uint32_t w = 0; w < master.worker_count(); ++w) {
    const worker::WorkerReport& r = master.worker_reports()[w];
    nlohmann::json replicas = nlohmann::json::array();
    for (const worker::CellUpload& replica : r.replicas) {
      replicas.push_back(
          {{"cell", replica.cell}, {"gpu_bytes", replica.gpu_bytes}, {"triangles", replica.triangles}});
    }
    nlohmann::json own = nlohmann::json::array();
    for (const worker::CellUpload& leaf : r.own) {
      own.push_back(
          {{"cell", leaf.cell}, {"gpu_bytes", leaf.gpu_bytes}, {"triangles", leaf.triangles}});
    }
    workers.push_back({{"rank", w + 1},
                       {"cell", w},
                       {"own", own},
                       {"gpu_bytes", r.gpu_bytes},
                       {"bvh_bytes", r.bvh_bytes},
                       {"held_bytes", r.held_bytes()},
                       {"triangles", r.triangles},
                       {"load_ms", r.load_ms},
                       {"read_ms", r.read_ms},
                       {"face_runs_read", r.face_runs_read},
                       {"face_runs", r.face_runs},
                       {"build_ms", r.build_ms},
                       {"bvh_build_ms", r.bvh_build_ms},
                       {"upload_ms", r.upload_ms},
                       {"peak_rss_bytes", r.peak_rss_bytes},
                       {"anonymous_rss_bytes", r.anonymous_rss_bytes},
                       {"replicas", replicas}});
  }
  return {{"placement", workers},
          {"replicas", master.placement().replica_count()},
          {"leaves_per_cell", master.leaves_per_cell()},
          {"master",
           {{"bsp_ms", master.bsp_ms()},
            {"peak_rss_bytes", peak_rss_bytes()},
            {"anonymous_rss_bytes", anonymous_rss_bytes()}}}};
}

// The benchmark's row for one combination over its views (medians), with each rank's median
// CPU time: on an oversubscribed machine the wall time says little; CPU time says what each
// rank's work took. The balance figures leave out the path's first frame (no history).
struct SummaryRow {
  double frame_median = 0.0, frame_spread = 1.0, imbalance_cpu_median = 1.0,
         imbalance_cpu_worst = 1.0, total_cpu_ms = 0.0;
  // Over the views, max / min of the busiest rank's CPU time: the frame time's spread on a
  // cluster with a core per rank, which the wall time of an oversubscribed machine hides.
  double max_cpu_spread = 1.0;
  double rounds_median = 0.0;
  // The CPU outside the exchanges (cast and route), and with costs, the counted work
  // (worker/counted_work.h): imbalance median and worst, the work summed over the ranks and
  // views, and the busiest rank's work max / min over the views.
  double work_cpu_median = 1.0, work_cpu_worst = 1.0;
  bool counted = false;
  double work_median = 1.0, work_worst = 1.0, total_work_ms = 0.0, max_work_spread = 1.0;
};

SummaryRow print_summary_row(const Combination& c, bool overlap,
                             const std::vector<server::ClusterFrameStats>& frames) {
  std::vector<double> frame_ms, max_busy, mean_busy, imbalance, imbalance_cpu, kib_passed,
      rays_passed, rounds, max_cpu;
  std::vector<std::vector<double>> rank_cpu;
  SummaryRow row;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    const server::ClusterFrameStats& f = frames[k];
    // A plane or replica move's pause is counted apart.
    frame_ms.push_back(f.frame_ms - f.plane_move_ms - f.replica_move_ms);
    max_busy.push_back(f.max_busy_ms);
    mean_busy.push_back(f.mean_busy_ms);
    imbalance.push_back(f.imbalance());
    if (k > 0 || frames.size() == 1) imbalance_cpu.push_back(f.imbalance_cpu());
    max_cpu.push_back(f.max_cpu_ms);
    double bytes = 0.0, passed = 0.0;
    rank_cpu.resize(f.cells.size());
    for (std::size_t r = 0; r < f.cells.size(); ++r) {
      bytes += static_cast<double>(f.cells[r].bytes_sent);
      passed += static_cast<double>(f.cells[r].frame.rays_passed);
      rank_cpu[r].push_back(f.cells[r].cpu_ms);
      row.total_cpu_ms += f.cells[r].cpu_ms;
    }
    kib_passed.push_back(bytes / 1024.0);
    rays_passed.push_back(passed);
    rounds.push_back(f.rounds);
  }
  std::string ranks;
  for (const auto& cpu : rank_cpu) {
    ranks += fmt::format("{}{:.0f}", ranks.empty() ? "" : " / ", median(cpu));
  }
  row.frame_median = median(frame_ms);
  if (!frame_ms.empty()) {
    const auto [low, high] = std::minmax_element(frame_ms.begin(), frame_ms.end());
    row.frame_spread = *low > 0.0 ? *high / *low : 1.0;
  }
  if (!max_cpu.empty()) {
    const auto [low, high] = std::minmax_element(max_cpu.begin(), max_cpu.end());
    row.max_cpu_spread = *low > 0.0 ? *high / *low : 1.0;
  }
  row.imbalance_cpu_median = median(imbalance_cpu);
  row.rounds_median = median(rounds);
  if (!imbalance_cpu.empty()) {
    row.imbalance_cpu_worst = *std::max_element(imbalance_cpu.begin(), imbalance_cpu.end());
  }
  fmt::print("| {} | {} | {} | {} | {:.1f} | {:.2f} | {:.1f} | {:.1f} | {:.2f} | {:.2f} | {:.2f} "
             "| {:.0f} | {:.0f} | {:.1f} | {:.0f} | {} |\n",
             c.name, overlap ? "on" : "off", c.balance ? "on" : "off", rank_cpu.size(),
             row.frame_median, row.frame_spread, median(max_busy), median(mean_busy),
             median(imbalance), row.imbalance_cpu_median, row.imbalance_cpu_worst,
             row.total_cpu_ms, median(rays_passed), median(kib_passed), median(rounds), ranks);
  return row;
}

// Under the summary row, over the views (median and worst): the imbalance of the CPU time
// spent casting and routing, and with costs, of the counted work, in the frame form and the
// rounds form (worker/counted_work.h); into `row` for the balance's goals. As the CPU figures,
// the imbalances leave out the path's first frame.
void print_work_row(const std::vector<server::ClusterFrameStats>& frames,
                    const std::vector<worker::FrameWork>& works, SummaryRow& row) {
  std::vector<double> work_cpu, frame_form, rounds_form, busiest;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    if (k > 0 || frames.size() == 1) work_cpu.push_back(imbalance_work_cpu(frames[k]));
  }
  for (std::size_t k = 0; k < works.size(); ++k) {
    const worker::FrameWork& work = works[k];
    if (k > 0 || works.size() == 1) {
      frame_form.push_back(work.imbalance_work);
      rounds_form.push_back(work.imbalance_rounds);
    }
    for (double ms : work.rank_ms) row.total_work_ms += ms;
    if (!work.rank_ms.empty()) {
      busiest.push_back(*std::max_element(work.rank_ms.begin(), work.rank_ms.end()));
    }
  }
  const auto worst = [](const std::vector<double>& v) {
    return v.empty() ? 1.0 : *std::max_element(v.begin(), v.end());
  };
  row.work_cpu_median = median(work_cpu);
  row.work_cpu_worst = worst(work_cpu);
  std::string counted;
  if (!works.empty()) {
    row.counted = true;
    row.work_median = median(frame_form);
    row.work_worst = worst(frame_form);
    const auto [low, high] = std::minmax_element(busiest.begin(), busiest.end());
    row.max_work_spread = *low > 0.0 ? *high / *low : 1.0;
    counted = fmt::format(
        "; counted work: imbalance median {:.2f}, worst {:.2f}; rounds form "
        "median {:.2f}, worst {:.2f}",
        row.work_median, row.work_worst, median(rounds_form), worst(rounds_form));
  }
  fmt::print("|  | cast-and-route CPU: imbalance median {:.2f}, worst {:.2f}{} |\n",
             row.work_cpu_median, row.work_cpu_worst, counted);
}

// The balance's goals (issue 32, docs/results.md): median / worst frame, max over mean. Where
// no worker's budget holds a whole cell of another beside its own (a tight budget, 1.25 cells a
// worker), the goals are looser.
struct BalanceGoals {
  double work_median, work_worst, cpu_median, cpu_worst;
};
BalanceGoals balance_goals(bool tight, std::uint32_t workers) {
  if (tight) return {1.15, 1.35, 1.20, 1.40};
  if (workers >= 16) return {1.08, 1.20, 1.08, 1.20};
  return {1.05, 1.12, 1.08, 1.20};
}

// One line of a balanced row's goals against its unbalanced twin: each figure, its goal, and
// whether it is met.
void print_goals(const std::string& name, const SummaryRow& on, const SummaryRow& off,
                 const BalanceGoals& goals, std::uint32_t workers) {
  const auto met = [](bool ok) { return ok ? "met" : "missed"; };
  std::string line = fmt::format("goals {}: ", name);
  if (on.counted && off.counted) {
    const double total =
        off.total_work_ms > 0.0 ? 100.0 * (on.total_work_ms / off.total_work_ms - 1.0) : 0.0;
    line += fmt::format(
        "counted work {:.2f} / {:.2f} (off {:.2f} / {:.2f}; goal {:.2f} / {:.2f}: {}); total "
        "counted work {:+.1f} % against off (goal +5 %: {}); busiest rank's counted work "
        "max/min over the views {:.2f} (off {:.2f}; goal half off's excess: {}); ",
        on.work_median, on.work_worst, off.work_median, off.work_worst, goals.work_median,
        goals.work_worst,
        met(on.work_median <= goals.work_median && on.work_worst <= goals.work_worst),
        total, met(total <= 5.0), on.max_work_spread, off.max_work_spread,
        met(on.max_work_spread - 1.0 <= 0.5 * (off.max_work_spread - 1.0)));
  }
  if (workers <= 4) {
    line += fmt::format(
        "cast-and-route cpu {:.2f} / {:.2f} (off {:.2f} / {:.2f}; goal {:.2f} / {:.2f}: {}); ",
        on.work_cpu_median, on.work_cpu_worst, off.work_cpu_median, off.work_cpu_worst,
        goals.cpu_median, goals.cpu_worst,
        met(on.work_cpu_median <= goals.cpu_median && on.work_cpu_worst <= goals.cpu_worst));
  }
  line += fmt::format("rounds median {:.0f} (off {:.0f}; goal off + 1: {})", on.rounds_median,
                      off.rounds_median, met(on.rounds_median <= off.rounds_median + 1.0));
  fmt::print("{}\n", line);
}

// Balance on against off for each combination run both ways: the goals of the balance work
// (docs/results.md) as one line each, and the replicas it had to work with.
void print_balance_comparison(const std::vector<std::pair<Combination, SummaryRow>>& rows,
                              const server::Master& master) {
  std::uint64_t replica_bytes = 0, budget_used = 0;
  for (const worker::WorkerReport& r : master.worker_reports()) {
    replica_bytes += r.held_bytes() - r.gpu_bytes;
    budget_used = std::max(budget_used, r.held_bytes());
  }
  fmt::print("\nreplicas: {} over {} workers, {} in all; the fullest worker holds {}\n",
             master.placement().replica_count(), master.worker_count(),
             gpu::format_bytes(replica_bytes), gpu::format_bytes(budget_used));
  // The leaves' cuts hold a triangle crossing a plane on both sides.
  std::uint64_t own_triangles = 0, smallest_cell = std::numeric_limits<std::uint64_t>::max(),
                most_room = 0;
  for (std::uint32_t w = 0; w < master.worker_count(); ++w) {
    own_triangles += master.worker_reports()[w].triangles;
    smallest_cell = std::min(smallest_cell, master.worker_reports()[w].gpu_bytes);
    most_room = std::max(most_room, master.replica_room(w));
  }
  const bool tight = most_room < smallest_cell;
  fmt::print("leaves: {} a cell; the workers' own leaves hold {} triangles, {:+.2f} % over the "
             "scene's {} (triangles on the cuts, held on both sides); {} budget\n",
             master.leaves_per_cell(), own_triangles,
             master.triangle_count() > 0
                 ? 100.0 * (static_cast<double>(own_triangles) /
                                static_cast<double>(master.triangle_count()) -
                            1.0)
                 : 0.0,
             master.triangle_count(), tight ? "a tight" : "a full");
  if (master.placement().replica_count() == 0 && master.worker_count() > 1) {
    // Then the imbalance is all the memory's: say by how much a replica misses.
    std::uint64_t room = 0, smallest = std::numeric_limits<std::uint64_t>::max();
    for (std::uint32_t w = 0; w < master.worker_count(); ++w) {
      room = std::max(room, master.replica_room(w));
      smallest = std::min(smallest, master.worker_reports()[w].gpu_bytes);
    }
    fmt::print("no replica fits: the most room a worker's budget leaves beside its cell and its "
               "frame is {}, the smallest cell takes {}; balance has nothing to split, and the "
               "imbalance below is the memory's\n",
               gpu::format_bytes(room), gpu::format_bytes(smallest));
  }
  for (const server::Master::PlaneMove& m : master.plane_moves()) {
    fmt::print("plane move before frame {}: the window's cpu imbalance {:.2f} (its frames' "
               "{:.2f}); the new cut predicted {:.2f}, {:.2f} with no cap on a cell's triangles "
               "(the budget holds back {:.2f}); pause {:.0f} ms\n",
               m.before_frame, m.window_sum_imbalance, m.window_imbalance, m.predicted,
               m.predicted_unbounded, m.predicted - m.predicted_unbounded, m.pause_ms);
  }
  for (const server::Master::ReplicaMove& m : master.replica_moves()) {
    fmt::print("replica move before frame {}: {} busiest worker {:.2f} of the mean "
               "over the replicas before it, {:.2f} over the {} after it ({} leaves migrated); "
               "pause {:.0f} ms\n",
               m.before_frame, m.for_view ? "for the view's rays, the" : "the window's",
               m.predicted_before, m.predicted_after, m.replicas, m.leaves_migrated, m.pause_ms);
  }
  // Each balanced row against the nearest unbalanced row of the same settings after it (or
  // before it), each row used once: `--balance on,off,on,off` interleaves the two.
  std::vector<bool> used(rows.size(), false);
  const auto same = [](const Combination& a, const Combination& b) {
    return a.settings.traversal == b.settings.traversal &&
           a.settings.schedule == b.settings.schedule && a.strategy == b.strategy &&
           a.continue_locally == b.continue_locally;
  };
  for (std::size_t i = 0; i < rows.size(); ++i) {
    if (!rows[i].first.balance) continue;
    std::size_t match = rows.size();
    for (std::size_t j = i + 1; j < rows.size() && match == rows.size(); ++j) {
      if (!used[j] && !rows[j].first.balance && same(rows[i].first, rows[j].first)) match = j;
    }
    for (std::size_t j = i; j-- > 0 && match == rows.size();) {
      if (!used[j] && !rows[j].first.balance && same(rows[i].first, rows[j].first)) match = j;
    }
    if (match == rows.size()) continue;
    used[match] = true;
    const SummaryRow& on = rows[i].second;
    const SummaryRow& off = rows[match].second;
    fmt::print("balance {}: imbalance cpu median {:.2f} (off {:.2f}), worst {:.2f} (off {:.2f}); "
               "total cpu {:+.1f} % against off; busiest rank's cpu max/min over the views "
               "{:.2f} (off {:.2f}); wall frame max/min {:.2f} (off {:.2f})\n",
               rows[i].first.name, on.imbalance_cpu_median, off.imbalance_cpu_median,
               on.imbalance_cpu_worst, off.imbalance_cpu_worst,
               off.total_cpu_ms > 0.0 ? 100.0 * (on.total_cpu_ms / off.total_cpu_ms - 1.0) : 0.0,
               on.max_cpu_spread, off.max_cpu_spread, on.frame_spread, off.frame_spread);
    print_goals(rows[i].first.name, on, off, balance_goals(tight, master.worker_count()),
                master.worker_count());
  }
}

// Everything that can be refused before the cluster starts.
absl::StatusOr<std::vector<Combination>> combinations(Options& o) {
  const auto or_default = [](std::vector<std::string>& names, const char* name) {
    if (names.empty()) names = {name};
  };
  // The hierarchy: the fastest at 512^2 and 1024^2 for the fewest bytes (docs/design.md).
  or_default(o.traversals, "bvh");
  or_default(o.schedules, "single");
  or_default(o.strategies, "passing");
  or_default(o.balance, "on");
  or_default(o.local_continuation, "on");
  const auto on_off = [](const std::vector<std::string>& values,
                         std::string_view flag) -> absl::StatusOr<std::vector<bool>> {
    std::vector<bool> out;
    for (const std::string& b : values) {
      if (b != "on" && b != "off") {
        return absl::InvalidArgumentError(
            fmt::format("{} \"{}\" is neither on nor off", flag, b));
      }
      out.push_back(b == "on");
    }
    return out;
  };
  const absl::StatusOr<std::vector<bool>> balances = on_off(o.balance, "--balance");
  if (!balances.ok()) return balances.status();
  const absl::StatusOr<std::vector<bool>> locals =
      on_off(o.local_continuation, "--local-continuation");
  if (!locals.ok()) return locals.status();
  std::vector<Combination> out;
  for (const std::string& t : o.traversals) {
    absl::StatusOr<scene::Traversal> traversal = scene::parse_traversal(t);
    if (!traversal.ok()) return traversal.status();
    for (const std::string& s : o.schedules) {
      absl::StatusOr<gpu::Schedule> schedule = gpu::parse_schedule(s);
      if (!schedule.ok()) return schedule.status();
      for (const std::string& k : o.strategies) {
        absl::StatusOr<worker::Strategy> strategy = worker::parse_strategy(k);
        if (!strategy.ok()) return strategy.status();
        for (bool balance : *balances) {
          for (bool local : *locals) {
            out.push_back({{*traversal, *schedule},
                           *strategy,
                           balance,
                           local,
                           fmt::format("{}-{}-{}{}{}", t, s, k, balance ? "" : "-unbalanced",
                                       local ? "" : "-nolocal")});
          }
        }
      }
    }
  }
  return out;
}

// The worker ranks lost during the job, as the master last saw them: where there are any, the
// job ends through MPI_Abort (MPI_Finalize would wait for them forever).
std::vector<server::RankHealth>& lost_ranks() {
  static std::vector<server::RankHealth> lost;
  return lost;
}
std::vector<server::RankHealth> lost_of(const server::ClusterHealth& health) {
  std::vector<server::RankHealth> lost;
  for (const server::RankHealth& h : health.ranks) {
    if (h.state == server::RankState::kLost) lost.push_back(h);
  }
  return lost;
}

// The traversals of `combos`, each once, in their order.
std::vector<scene::Traversal> traversals_of(const std::vector<Combination>& combos) {
  std::vector<scene::Traversal> out;
  for (const Combination& c : combos) {
    if (std::find(out.begin(), out.end(), c.settings.traversal) == out.end()) {
      out.push_back(c.settings.traversal);
    }
  }
  return out;
}

// What the batch and the service both take from the flags; each adds the scene, traversals,
// warm kernels, replicas and frame size of its own.
server::ClusterOptions cluster_options_of(const Options& o, std::uint64_t worker_memory) {
  server::ClusterOptions options;
  options.worker_memory = worker_memory;
  options.grid_density = o.grid_density;
  options.send_parts = o.send_parts;
  options.plane_move_window = o.plane_move_window;
  options.plane_move_above = o.plane_move_above;
  options.plane_move_payback = o.plane_move_payback;
  options.worker_timeout_s = o.worker_timeout;
  options.worker_hang_s = o.worker_hang;
  options.rebase = !o.no_rebase;
  options.leaves = o.leaves == "auto" ? 0 : static_cast<std::uint32_t>(std::stoul(o.leaves));
  options.leaf_migration = o.leaf_migration == "always"
                               ? server::ClusterOptions::LeafMigration::kAlways
                           : o.leaf_migration == "on" ? server::ClusterOptions::LeafMigration::kOn
                                                      : server::ClusterOptions::LeafMigration::kOff;
  return options;
}

// The service: the traversals named by --traversal can be asked for (the hierarchy alone where
// it names none), the first the default; the default settings' kernels are built and
// JIT-compiled at start, the others on first use. The workers' budget holds what the served
// traversals need: a grid where one is a grid's, room for the widest map of those, the
// hierarchy where bvh is among them.
int serve(Options o, const std::vector<Combination>& combos, std::uint64_t budget) {
  const Combination& defaults = combos.front();
  const std::vector<scene::Traversal> served = traversals_of(combos);
  server::ServeOptions& serve = o.serve;
  if (serve.scene_root.empty() || serve.scene.empty()) {
    server::Master::dismiss_workers();
    return fail(kExitUsage, "the service needs --scene-root DIR and --scene NAME (or --batch)");
  }
  server::ClusterOptions cluster_options = cluster_options_of(o, budget);
  cluster_options.traversals = served;
  serve.traversals = served;
  cluster_options.warm = {defaults.settings};
  cluster_options.replicas = defaults.balance;
  // The memory plan assumes frames up to 1024 a side; a larger one is refused at render time
  // if its targets do not fit beside the cell.
  cluster_options.frame_width = std::min<std::uint32_t>(serve.max_side, 1024);
  cluster_options.frame_height = cluster_options.frame_width;
  serve.defaults =
      wire::to_proto(defaults.settings, defaults.strategy, !o.no_overlap, defaults.balance);
  server::MpiCluster cluster(cluster_options);  // dismisses the workers on every early return
  const int code = server::serve(serve, cluster);
  cluster.shutdown();
  lost_ranks() = lost_of(cluster.health());
  return code;
}

int run(Options o) {
  const auto refuse = [](int code, std::string_view message) {
    server::Master::dismiss_workers();
    return fail(code, message);
  };
  int world = 0;
  MPI_Comm_size(MPI_COMM_WORLD, &world);
  if (world < 2) {
    return fail(kExitUsage,
                "no worker ranks: launch as mpiexec -n 1 shardcast-server ... : -n N "
                "shardcast-worker");
  }
  absl::StatusOr<std::vector<Combination>> combos = combinations(o);
  if (!combos.ok()) return refuse(kExitUsage, std::string(combos.status().message()));
  const std::optional<std::uint64_t> budget = cli::parse_bytes(o.worker_memory);
  if (!budget) {
    return refuse(kExitUsage, fmt::format("--worker-memory \"{}\" is not a size (e.g. 256MiB)",
                                          o.worker_memory));
  }
  if (!o.batch) return serve(o, *combos, *budget);
  if (o.scene_path.empty()) return refuse(kExitUsage, "--batch needs a SCENE.ply");
  if (o.count_work && std::any_of(combos->begin(), combos->end(), [](const Combination& c) {
        return c.settings.schedule != gpu::Schedule::kSinglePass;
      })) {
    return refuse(kExitUsage,
                  "--count-work needs --schedule single: the passes' kernels do not "
                  "count their walks");
  }
  std::optional<worker::WorkCosts> costs;
  if (!o.work_costs.empty()) {
    absl::StatusOr<worker::WorkCosts> read = server::read_work_costs(o.work_costs);
    if (!read.ok()) return refuse(kExitUsage, std::string(read.status().message()));
    costs = *read;
  }
  // The cameras need the scene's box: the header and a streaming pass would give it, but the
  // views are resolved against the BSP's root box, which the master computes anyway.
  server::ClusterOptions options = cluster_options_of(o, *budget);
  options.scene = o.scene_path;
  for (const Combination& c : *combos) {
    const bool warmed = std::any_of(options.warm.begin(), options.warm.end(), [&](auto& w) {
      return w.traversal == c.settings.traversal && w.schedule == c.settings.schedule;
    });
    if (!warmed) options.warm.push_back(c.settings);
  }
  options.traversals = traversals_of(*combos);
  options.replicas = std::any_of(combos->begin(), combos->end(),
                                 [](const Combination& c) { return c.balance; });
  options.frame_width = o.camera.width;
  options.frame_height = o.camera.height;
  if (!o.camera.cameras.empty()) {
    // A cameras file names each frame's size: the budget plans for its largest.
    absl::StatusOr<std::vector<scene::NamedCamera>> named = scene::read_cameras(o.camera.cameras);
    if (!named.ok()) return refuse(kExitUsage, std::string(named.status().message()));
    options.frame_width = 1;
    options.frame_height = 1;
    for (const scene::NamedCamera& n : *named) {
      options.frame_width = std::max(options.frame_width, n.camera.width);
      options.frame_height = std::max(options.frame_height, n.camera.height);
    }
  }
  absl::StatusOr<std::unique_ptr<server::Master>> master = server::Master::start(options);
  if (!master.ok()) return fail(kExitFailure, std::string(master.status().message()));
  struct KeepLostRanks {
    const server::Master& master;
    ~KeepLostRanks() { lost_ranks() = lost_of(master.health()); }
  } keep_lost_ranks{**master};
  absl::StatusOr<std::vector<cli::NamedView>> views =
      cli::resolve_views(o.camera, (*master)->tree().root_box);
  if (!views.ok()) return fail(kExitUsage, std::string(views.status().message()));

  if (!o.fit_work_costs.empty() && ((*master)->worker_count() != 1 || !o.count_work)) {
    return fail(kExitUsage,
                fmt::format("--fit-work-costs fits one worker's frames, with --count-work: this "
                            "batch has {} workers{}",
                            (*master)->worker_count(), o.count_work ? "" : " and no --count-work"));
  }
  std::vector<worker::WorkSample> samples;

  scene::Frame frame;
  if (o.summary) {
    fmt::print("| combination | overlap | balance | workers | frame ms | frame max/min | max busy "
               "ms | mean busy ms | imbalance (busy) | imbalance cpu | worst imbalance cpu | "
               "total cpu ms | rays passed | KiB passed | rounds | cpu ms per rank |\n"
               "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
  }
  if (o.json) fmt::print("{}\n", placement_json(**master).dump());
  std::vector<std::pair<Combination, SummaryRow>> rows;
  for (const Combination& c : *combos) {
    std::vector<server::ClusterFrameStats> frames;
    std::vector<worker::FrameWork> works;
    std::filesystem::path out = o.out;
    if (!out.empty() && combos->size() > 1) out /= c.name;
    if (!out.empty()) {
      std::error_code error;
      std::filesystem::create_directories(out, error);
      if (error) {
        return fail(kExitFailure, fmt::format("cannot create {}: {}", out.string(), error.message()));
      }
    }
    (*master)->forget_balance_history();  // each combination is a path of its own
    for (const cli::NamedView& view : *views) {
      worker::FrameRequest request{view.camera, c.settings, c.strategy, !o.no_overlap, c.balance,
                                   c.continue_locally};
      request.count_work = o.count_work;
      absl::StatusOr<server::ClusterFrameStats> stats = (*master)->render(request, frame);
      if (!stats.ok()) {
        return fail(stats.status().code() == absl::StatusCode::kInvalidArgument ? kExitUsage
                                                                                 : kExitFailure,
                    fmt::format("{}: {}", view.stem, std::string(stats.status().message())));
      }
      if (!out.empty()) {
        if (absl::Status written = scene::write_frame_files(out, view.stem, frame);
            !written.ok()) {
          return fail(kExitFailure, std::string(written.message()));
        }
      }
      if (o.summary) frames.push_back(*stats);
      std::optional<worker::FrameWork> work;
      if (costs) work = worker::frame_work(round_work_of(*stats), view.camera.width, *costs);
      if (o.summary && work) works.push_back(*work);
      if (!o.fit_work_costs.empty()) {
        worker::WorkSample sample{{}, view.camera.width, stats->cells[0].cpu_ms};
        for (const worker::RoundWork& w : stats->cells[0].rounds) sample.work += w;
        samples.push_back(sample);
      }
      if (o.json) {
        fmt::print(
            "{}\n",
            frame_json(view, c, !o.no_overlap, *stats, frame, work ? &*work : nullptr).dump());
      } else {
        spdlog::info(
            "{} {} {}x{}: {:.1f} ms on {} workers, {} rounds, imbalance {:.2f} (cpu "
            "{:.2f})",
            view.stem, c.name, view.camera.width, view.camera.height, stats->frame_ms,
            stats->cells.size(), stats->rounds, stats->imbalance(), stats->imbalance_cpu());
      }
    }
    if (o.summary) {
      SummaryRow row = print_summary_row(c, !o.no_overlap, frames);
      print_work_row(frames, works, row);
      rows.emplace_back(c, row);
    }
  }
  if (o.summary) print_balance_comparison(rows, **master);
  if (!o.fit_work_costs.empty()) {
    absl::StatusOr<worker::WorkCosts> fitted = worker::fit_work_costs(samples);
    if (!fitted.ok()) return fail(kExitFailure, std::string(fitted.status().message()));
    if (absl::Status written = server::write_work_costs(o.fit_work_costs, *fitted); !written.ok()) {
      return fail(kExitFailure, std::string(written.message()));
    }
    spdlog::info("the counted work's costs, fitted to {} frames, written to {}", samples.size(),
                 o.fit_work_costs.string());
  }
  return 0;
}

}  // namespace
}  // namespace shardcast

int main(int argc, char** argv) {
  // SIGINT and SIGTERM are blocked before MPI_Init_thread so that no thread it starts takes
  // them: the service waits for them on a thread of its own (server/serve.cpp); batch mode
  // unblocks them again on this thread below, keeping their default action.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  if (const absl::Status mpi = shardcast::worker::init_mpi(argc, argv); !mpi.ok()) {
    // The workers wait for a setup that cannot come: the job ends, naming the reason.
    shardcast::fail(shardcast::kExitFailure, std::string(mpi.message()));
    MPI_Abort(MPI_COMM_WORLD, shardcast::kExitFailure);
  }
  shardcast::Options o;
  CLI::App app{"The shardcast master (rank 0): mpiexec -n 1 shardcast-server --batch SCENE.ply "
               "... : -n N shardcast-worker"};
  app.add_flag("--batch", o.batch, "render the cameras on the cluster and exit");
  app.add_option("scene", o.scene_path, "PLY scene (batch mode)");
  auto* service = app.add_option_group("service", "the gRPC service (without --batch)");
  service->add_option("--listen", o.serve.listen, "HOST:PORT to listen on (port 0: any free)")
      ->capture_default_str();
  service->add_option("--port-file", o.serve.port_file, "write the bound port here");
  service->add_option("--scene-root", o.serve.scene_root,
                      "the folder OpenScene names resolve in");
  service->add_option("--scene", o.serve.scene, "the scene opened at start, under the root");
  service->add_option("--tls-cert", o.serve.tls_cert, "PEM certificate chain (TLS)");
  service->add_option("--tls-key", o.serve.tls_key, "PEM private key (TLS)");
  service->add_option("--token-file", o.serve.token_file,
                      "file holding the bearer token every call must carry");
  service->add_option("--max-side", o.serve.max_side, "the resolution cap, pixels a side")
      ->capture_default_str()
      ->check(CLI::Range(1u, shardcast::scene::kMaxImageSide));
  shardcast::cli::add_camera_flags(app, o.camera);
  app.add_option("--traversal", o.traversals,
                 "dda, pc, acd, eacd or bvh (comma-separated: each in a batch; the service "
                 "serves those named, the first its default; default bvh)")
      ->delimiter(',');
  app.add_option("--schedule", o.schedules, "multipass or single (comma-separated: each)")
      ->delimiter(',');
  app.add_option("--strategy", o.strategies, "passing or sort-last (comma-separated: each)")
      ->delimiter(',');
  app.add_option("--balance", o.balance,
                 "on: split each cell's rays among the workers holding it (replicas, where the "
                 "budget leaves room); off: each cell's rays on its own worker, and no replicas "
                 "held (comma-separated: each; the service takes the first as its default; "
                 "default on)")
      ->delimiter(',');
  app.add_option("--local-continuation", o.local_continuation,
                 "on: a ray passed between two cells one worker casts it in goes on in the same "
                 "round; off: it waits for the round's exchange (comma-separated: each; default "
                 "on)")
      ->delimiter(',');
  app.add_option("--leaves", o.leaves,
                 "leaves each worker's BSP cell is cut into, each replicated on its own: auto "
                 "(from the budget: 1 where two whole cells of replica fit) or 1 to " +
                     std::to_string(shardcast::scene::kMostLeavesPerCell))
      ->capture_default_str()
      ->check([](const std::string& v) -> std::string {
        if (v == "auto") return {};
        if (v.empty() || v.size() > 3 || !std::all_of(v.begin(), v.end(), ::isdigit)) {
          return "--leaves is auto or a count";
        }
        const unsigned long k = std::stoul(v);
        if (k < 1 || k > shardcast::scene::kMostLeavesPerCell) {
          return fmt::format("--leaves {} is not from 1 to {}", v,
                             shardcast::scene::kMostLeavesPerCell);
        }
        return {};
      });
  app.add_option("--leaf-migration", o.leaf_migration,
                 "where the cells are cut into leaves, let a replica move also give leaves new "
                 "primaries where that evens the load out better than replicas alone (on), "
                 "keep every leaf on its cell's worker (off), or migrate whatever the packing "
                 "moves at every window (always: for tests and experiments)")
      ->capture_default_str()
      ->check(CLI::IsMember({"on", "off", "always"}));
  app.add_option("--out", o.out, "write NAME.png and NAME.exr here");
  app.add_flag("--json", o.json, "one JSON line per view and combination on stdout");
  app.add_option("--worker-memory", o.worker_memory,
                 "GPU memory budget per worker (B, KiB, MiB, GiB; 0: none)")
      ->capture_default_str();
  app.add_flag("--summary", o.summary,
               "the benchmark: one table row per combination, medians over the views");
  app.add_flag("--send-parts", o.send_parts,
               "send every worker its triangles over MPI (by default only workers that cannot "
               "read the scene file get them so)");
  app.add_option("--grid-density", o.grid_density,
                 "grid cells per triangle in each worker's grid (more: fewer triangle tests per "
                 "ray, more memory)")
      ->capture_default_str()
      ->check(CLI::Range(0.01, 64.0));
  app.add_option("--plane-move-window", o.plane_move_window,
                 "where no replica fits, move the BSP's planes toward the measured cost after "
                 "every window of this many balanced frames whose CPU time summed per worker is "
                 "imbalanced over --plane-move-above (0: never)")
      ->capture_default_str();
  app.add_option("--plane-move-above", o.plane_move_above,
                 "the CPU imbalance (max / mean) over which a window moves the planes")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 100.0));
  app.add_option("--plane-move-payback", o.plane_move_payback,
                 "move the planes only where the predicted saving repays the move's pause (the "
                 "last move's, or the last load) within this many frames (0: whatever the pause)")
      ->capture_default_str();
  app.add_option("--worker-timeout", o.worker_timeout,
                 "seconds: a worker that answers no ping for this long is lost (dropped, and "
                 "the cells re-planned over the others); also the floor of every deadline a "
                 "worker is given (a frame's adds an allowance per ray, a load's its measured "
                 "cost), past which a worker that answers is reported late and waited for")
      ->capture_default_str()
      ->check(CLI::Range(0.1, 3600.0));
  app.add_option("--worker-hang-limit", o.worker_hang,
                 "seconds: a worker that answers pings but stays this long (and 4 deadlines) in "
                 "one step of work is taken for hung, and lost")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 86400.0));
  app.add_flag("--no-rebase", o.no_rebase,
               "keep world coordinates when rounding to float (for measuring what re-basing "
               "gains)");
  app.add_flag("--no-overlap", o.no_overlap,
               "route a round's rays after its whole cast, not band by band beside the GPU");
  app.add_option("--work-costs", o.work_costs,
                 "batch: weight the counted work by these costs (a --fit-work-costs file): "
                 "--json's work_ms, imbalance_work and imbalance_rounds, and a --summary row")
      ->check(CLI::ExistingFile);
  app.add_option("--fit-work-costs", o.fit_work_costs,
                 "batch, one worker, with --count-work: fit the counted work's costs to the "
                 "frames' CPU time and write them to this file");
  app.add_flag("--count-work", o.count_work,
               "batch: the kernels count each ray's walk (steps, leaves or listed cells, "
               "triangle tests) into --json's round_work; the digests are unchanged, the colours "
               "are counts (single-pass only)");
  int code = 0;
  try {
    app.parse(argc, argv);
    // Logs go to stderr: stdout carries the --json lines.
    spdlog::set_default_logger(spdlog::stderr_color_mt("master"));
    spdlog::set_pattern("[%H:%M:%S.%e] [master] %v");
    if (o.batch) pthread_sigmask(SIG_UNBLOCK, &stop_signals, nullptr);
    code = shardcast::run(o);
  } catch (const CLI::CallForHelp& e) {
    shardcast::server::Master::dismiss_workers();
    code = app.exit(e);
  } catch (const CLI::ParseError& e) {
    shardcast::server::Master::dismiss_workers();
    code = shardcast::fail(shardcast::kExitUsage, e.what());
  }
  const std::vector<shardcast::server::RankHealth>& lost = shardcast::lost_ranks();
  if (!lost.empty()) {
    // A lost rank may be stopped, not dead (SIGSTOP, a hung driver): under
    // -disable-auto-cleanup hydra would wait for it forever. MPI_Abort has hydra SIGKILL every
    // rank left, stopped ones included, and mpiexec exit with the code.
    std::string named;
    for (const shardcast::server::RankHealth& h : lost) {
      named += fmt::format("{}rank {} ({})", named.empty() ? "" : "; ", h.rank, h.detail);
    }
    const int exit_code = code != 0 ? code : shardcast::kExitWorkersLost;
    spdlog::error("{} worker rank(s) were lost during the job: {}. Ending every rank of the job "
                  "through MPI_Abort, exit code {}",
                  lost.size(), named, exit_code);
    shardcast::worker::abort_job(exit_code);
  }
  shardcast::worker::end_process(code, /*world_intact=*/true);
}
