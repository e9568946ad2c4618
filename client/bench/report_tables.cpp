#include "client/bench/report_tables.h"

#include <fmt/format.h>
#include <fmt/ranges.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <fstream>
#include <map>
#include <string>
#include <thread>

#include "scene/timing.h"

namespace shardcast::bench {

const SceneSpec& Results::spec_of(const std::string& name) const {
  return *std::find_if(plan.scenes.begin(), plan.scenes.end(),
                       [&](const SceneSpec& s) { return s.name == name; });
}

std::vector<const ViewTiming*> Results::timings_of(const std::string& scene,
                                                   std::uint32_t workers, std::uint32_t size,
                                                   const std::string& variant) const {
  std::vector<const ViewTiming*> chosen;
  for (const ViewTiming& t : timings) {
    if (t.scene == scene && t.workers == workers && t.size == size && t.variant == variant) {
      chosen.push_back(&t);
    }
  }
  return chosen;
}

double Results::median_cluster_ms(const std::string& scene, std::uint32_t workers,
                                  std::uint32_t size, const std::string& variant) const {
  std::vector<double> values;
  for (const ViewTiming* t : timings_of(scene, workers, size, variant)) {
    values.push_back(t->stats.cluster_ms());
  }
  return values.empty() ? 0.0 : percentile(values, 0.5);
}

namespace {

std::string run_text(const std::string& command) {
  std::string text;
  if (FILE* pipe = popen(command.c_str(), "r")) {
    char buffer[512];
    while (std::fgets(buffer, sizeof(buffer), pipe) != nullptr) text += buffer;
    pclose(pipe);
  }
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return text;
}

}  // namespace

absl::Status write_tables(const std::filesystem::path& dir, const Results& results) {
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InternalError(fmt::format("cannot create {}: {}", dir.string(), ec.message()));
  {
    std::ofstream out(dir / "plan.csv");
    out << "key,value\n";
    out << fmt::format("primary,{}\nsweep_size,{}\nmost_workers,{}\nrepeats,{}\nquick,{}\n",
                       results.plan.primary, results.plan.sweep_size, results.plan.workers.back(), results.plan.repeats,
                       results.quick ? 1 : 0);
  }
  {
    std::ofstream out(dir / "scenes.csv");
    out << "scene,triangles,vertices,fewest_workers_256mib,thesis_workers,workers,"
           "max_gpu_mib,load_ms\n";
    for (const SceneFit& f : results.fits) {
      const SceneSpec& spec = results.spec_of(f.scene);
      for (std::uint32_t n : results.plan.workers) {
        const auto it = f.max_gpu_bytes.find(n);
        out << fmt::format("{},{},{},{},{},{},{},{}\n", f.scene, f.triangles, f.vertices,
                           f.fewest_workers, spec.thesis_workers, n,
                           it == f.max_gpu_bytes.end()
                               ? std::string("")
                               : fmt::format("{:.2f}", static_cast<double>(it->second) / (1 << 20)),
                           it == f.max_gpu_bytes.end() ? std::string("")
                                                       : fmt::format("{:.0f}", f.load_ms.at(n)));
      }
    }
  }
  // The timings go out at full precision ({} is the shortest text that reads back to the same
  // double): a median the report rounds must be the median of what the CSV says, and one
  // rounded at three places can land on the other side of the report's last digit.
  {
    std::ofstream out(dir / "frames.csv");
    out << "scene,workers,size,variant,cluster,view,cluster_ms,cast_ms,passing_ms,composite_ms,"
           "encode_ms,server_ms,roundtrip_ms,max_busy_ms,mean_busy_ms,imbalance,rounds,"
           "max_cpu_ms,mean_cpu_ms,imbalance_cpu\n";
    for (const ViewTiming& t : results.timings) {
      const v1::FrameStats& s = t.stats;
      out << fmt::format("{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                         t.scene, t.workers, t.size, t.variant, t.cluster, t.view, s.cluster_ms(),
                         s.cast_ms(), s.passing_ms(), s.composite_ms(), s.encode_ms(),
                         s.server_ms(), t.roundtrip_ms, s.max_busy_ms(), s.mean_busy_ms(),
                         s.imbalance(), s.rounds(), s.max_cpu_ms(), s.mean_cpu_ms(),
                         s.imbalance_cpu());
    }
  }
  {
    std::ofstream out(dir / "ranks.csv");
    out << "scene,workers,size,variant,cluster,view,rank,busy_ms,cast_ms,idle_ms,routing_ms,"
           "upload_ms,rays_in,rays_passed,bytes_sent,cpu_ms\n";
    for (const ViewTiming& t : results.timings) {
      for (const v1::RankStats& r : t.stats.ranks()) {
        out << fmt::format(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n", t.scene,
            t.workers, t.size, t.variant, t.cluster, t.view, r.rank(), r.busy_ms(), r.cast_ms(),
            r.idle_ms(), r.routing_ms(), r.upload_ms(), r.rays_in(), r.rays_passed(),
            r.bytes_sent(), r.cpu_ms());
      }
    }
  }
  {
    std::ofstream out(dir / "speed_vs_error.csv");
    out << "knob,value,frame_ms,primid_mismatch,holes,z_p99,psnr_db,note\n";
    const auto optional = [](double v, const char* format) {
      return v < 0.0 ? std::string("") : fmt::format(fmt::runtime(format), v);
    };
    for (const ErrorRow& r : results.errors) {
      out << fmt::format("{},{},{:.3f},{},{},{},{:.2f},\"{}\"\n", r.knob, r.value, r.frame_ms,
                         optional(r.primid_mismatch, "{:.3e}"), optional(r.holes, "{:.1f}"),
                         optional(r.z_p99, "{:.3e}"), r.psnr_db, r.note);
    }
  }
  for (const char* name : {"plan.csv", "scenes.csv", "frames.csv", "ranks.csv", "speed_vs_error.csv"}) {
    if (std::filesystem::file_size(dir / name, ec) == 0 || ec) {
      return absl::InternalError(fmt::format("cannot write {}", (dir / name).string()));
    }
  }
  return absl::OkStatus();
}

namespace {

// The report's head, and the machine it ran on.
void head_and_machine(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const std::uint32_t most = p.workers.back();
  md.append("# shardcast results report\n\n");
  md.append(
      fmt::format("{}Generated by `{}`. Every frame was requested through the gRPC client from a "
                  "localhost cluster started with mpiexec (the server as rank 0 and the "
                  "workers), so the times are what a user gets.\n\n",
                  results.quick ? "**Quick run** (small scenes and sizes: checks the pipeline; its "
                                  "timings mean nothing). "
                                : "",
                  results.command));
  md.append("## Machine\n\n");
  md.append(fmt::format("- CPU: {} ({} cores online)\n",
                        run_text("sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1"),
                        std::thread::hardware_concurrency()));
  md.append(
      fmt::format("- memory: {}\n",
                  run_text("awk '/MemTotal/ {printf \"%.1f GiB\", $2 / 1048576}' /proc/meminfo")));
  md.append(fmt::format("- GL renderer of the workers: {}\n", results.device));
  md.append(fmt::format(
      "- commit: {}\n",
      run_text(fmt::format("git -C {} rev-parse --short HEAD 2>/dev/null || echo unknown",
                           SHARDCAST_SOURCE_DIR))));
  md.append(fmt::format("- date: {}\n", run_text("date -u '+%Y-%m-%d %H:%M UTC'")));
  md.append(
      fmt::format("- each view's time: the best of {} frames; {} orbit views; errors over views "
                  "{} against the float64 reference (scene/reference_caster.h)\n",
                  p.repeats, p.views.size(), fmt::join(p.error_views, ", ")));
  md.append(
      fmt::format("- all ranks share this machine's cores: with {} workers and the master on "
                  "{} cores the ranks take turns, so per-rank busy times matter more than "
                  "wall time\n\n",
                  most, std::thread::hardware_concurrency()));
}

// The report's scenes and the GPU memory a worker takes (the thesis's table of scenes).
void scenes_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  md.append("## Scenes and memory per worker\n\n");
  md.append(
      "GPU memory of the largest worker's cell as measured after upload, and the fewest workers "
      "the planner allows under a 256 MiB budget per worker with a 1024² frame's targets.\n\n");
  md.append("| scene | stands for | triangles |");
  for (std::uint32_t n : p.workers)
    md.append(fmt::format(" {} worker{} MiB |", n, n > 1 ? "s" : ""));
  md.append(" fewest workers (256 MiB) | thesis |\n|---|---|---|");
  for (std::size_t i = 0; i < p.workers.size(); ++i) md.append("---|");
  md.append("---|---|\n");
  for (const SceneFit& f : results.fits) {
    const SceneSpec& spec = results.spec_of(f.scene);
    md.append(fmt::format("| {} | {} | {} |", f.scene, spec.stands_for, f.triangles));
    for (std::uint32_t n : p.workers) {
      const auto it = f.max_gpu_bytes.find(n);
      md.append(it == f.max_gpu_bytes.end()
                    ? std::string(" does not fit |")
                    : fmt::format(" {:.1f} |", static_cast<double>(it->second) / (1 << 20)));
    }
    md.append(fmt::format(" {} | {} |\n", f.fewest_workers,
                          spec.thesis_workers > 0 ? std::to_string(spec.thesis_workers) : "—"));
  }
}

// The report's frame time against the orbit's angle (the thesis's Figures 4.2-4.7).
void angle_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const std::uint32_t most = p.workers.back();
  const Variant& base = results.base;
  md.append("\n## Frame time against angle (the thesis's Figures 4.2–4.7)\n\n");
  md.append(
      fmt::format("Cluster frame time (camera broadcast to composited frame) over the orbit, "
                  "{} workers, {}.\n\n",
                  most, base.label));
  md.append(
      "| scene | size | median ms | min ms | max ms | client round trip ms (median) |\n"
      "|---|---|---|---|---|---|\n");
  for (const SceneSpec& spec : p.scenes) {
    for (std::uint32_t size : p.sizes) {
      std::vector<double> ms, trip;
      for (const ViewTiming* t : results.timings_of(spec.name, most, size, base.label)) {
        ms.push_back(t->stats.cluster_ms());
        trip.push_back(t->roundtrip_ms);
      }
      if (ms.empty()) continue;
      md.append(fmt::format("| {} | {}² | {:.1f} | {:.1f} | {:.1f} | {:.1f} |\n", spec.name, size,
                            percentile(ms, 0.5), *std::min_element(ms.begin(), ms.end()),
                            *std::max_element(ms.begin(), ms.end()), percentile(trip, 0.5)));
    }
  }
  md.append("\n");
  for (const SceneSpec& spec : p.scenes) {
    md.append(fmt::format("![{0}: frame time against angle](angle_{0}.png)\n", spec.name));
  }
}

// The report's speedup over worker counts (Figures 4.8-4.11).
void speedup_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const Variant& base = results.base;
  md.append(
      fmt::format("\n## Speedup (the thesis's Figures 4.8–4.11)\n\nMedian cluster frame time "
                  "over the orbit at {}², {}, against the fewest workers that fit each scene "
                  "(the thesis's baseline). Per-rank busy time is the work each rank did; on "
                  "{} cores, wall time cannot fall below the busy time of all ranks divided by "
                  "the cores.\n\n",
                  p.sweep_size, base.label, std::thread::hardware_concurrency()));
  md.append(
      "| scene | workers | median ms | speedup | mean busy ms per worker | max/mean busy |\n"
      "|---|---|---|---|---|---|\n");
  for (const SceneSpec& spec : p.scenes) {
    double baseline = 0.0;
    std::uint32_t baseline_n = 0;
    for (std::uint32_t n : p.workers) {
      std::vector<double> busy, imbalance;
      for (const ViewTiming* t : results.timings_of(spec.name, n, p.sweep_size, base.label)) {
        busy.push_back(t->stats.mean_busy_ms());
        imbalance.push_back(t->stats.imbalance());
      }
      if (busy.empty()) continue;
      const double ms = results.median_cluster_ms(spec.name, n, p.sweep_size, base.label);
      if (baseline_n == 0) {
        baseline = ms;
        baseline_n = n;
      }
      md.append(fmt::format("| {} | {} | {:.1f} | {:.2f} (vs {}) | {:.1f} | {:.2f} |\n", spec.name,
                            n, ms, baseline / ms, baseline_n, percentile(busy, 0.5),
                            percentile(imbalance, 0.5)));
    }
  }
  md.append("\n![speedup](speedup.png)\n");
}

// The report's overhead per rank (Figure 4.12).
void overhead_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const std::uint32_t most = p.workers.back();
  const Variant& base = results.base;
  md.append(
      fmt::format("\n## Overhead per rank (the thesis's Figure 4.12)\n\nMeans over the orbit, "
                  "{} at {}², {} workers, {}. Rank 0 is the master: its row is the frame's "
                  "composite, encode and transport (client round trip less the server's "
                  "time).\n\n",
                  p.primary, p.sweep_size, most, base.label));
  // cast_ms includes the upload; busy_ms is all but idle, so what is left of it after the cast
  // and the routing is the ray transfer (and bookkeeping).
  md.append(
      "| rank | cast ms (of it upload) | CPU routing ms | ray transfer ms | idle ms | busy ms | "
      "rays in | rays passed |\n|---|---|---|---|---|---|---|---|\n");
  {
    std::map<std::uint32_t, std::array<double, 8>> sums;
    double composite = 0.0, encode = 0.0, transport = 0.0;
    int frames = 0;
    for (const ViewTiming* t : results.timings_of(p.primary, most, p.sweep_size, base.label)) {
      ++frames;
      composite += t->stats.composite_ms();
      encode += t->stats.encode_ms();
      transport += t->roundtrip_ms - t->stats.server_ms();
      for (const v1::RankStats& r : t->stats.ranks()) {
        auto& s = sums[r.rank()];
        s[0] += r.cast_ms();
        s[1] += r.routing_ms();
        s[2] += std::max(0.0, r.busy_ms() - r.cast_ms() - r.routing_ms());
        s[3] += r.idle_ms();
        s[4] += r.busy_ms();
        s[5] += static_cast<double>(r.rays_in());
        s[6] += static_cast<double>(r.rays_passed());
        s[7] += r.upload_ms();
      }
    }
    const double f = std::max(frames, 1);
    for (const auto& [rank, s] : sums) {
      md.append(fmt::format(
          "| {} | {:.1f} ({:.2f}) | {:.1f} | {:.1f} | {:.1f} | {:.1f} | {:.0f} | {:.0f} |\n", rank,
          s[0] / f, s[7] / f, s[1] / f, s[2] / f, s[3] / f, s[4] / f, s[5] / f, s[6] / f));
    }
    md.append(
        fmt::format("| 0 (master) | composite {:.2f} ms | encode {:.2f} ms | transport {:.2f} ms "
                    "| | | | |\n",
                    composite / f, encode / f, transport / f));
  }
  md.append("\n![overhead per rank](overhead.png)\n");
}

// The report's strategies, overlap, traversals and schedules (Figures 4.13-4.14).
void strategies_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  md.append(
      fmt::format("\n## Strategies, overlap, traversals and schedules (Figures 4.13–4.14)\n\n"
                  "{} at {}², median cluster frame time over the orbit.\n\n",
                  p.primary, p.sweep_size));
  md.append("| settings |");
  for (std::uint32_t n : p.workers)
    md.append(fmt::format(" {} worker{} ms |", n, n > 1 ? "s" : ""));
  md.append("\n|---|");
  for (std::size_t i = 0; i < p.workers.size(); ++i) md.append("---|");
  md.append("\n");
  std::vector<std::string> labels;
  for (const ViewTiming& t : results.timings) {
    if (t.scene == p.primary && t.size == p.sweep_size &&
        std::find(labels.begin(), labels.end(), t.variant) == labels.end()) {
      labels.push_back(t.variant);
    }
  }
  for (const std::string& label : labels) {
    md.append(fmt::format("| {} |", label));
    for (std::uint32_t n : p.workers) {
      const double ms = results.median_cluster_ms(p.primary, n, p.sweep_size, label);
      md.append(ms > 0.0 ? fmt::format(" {:.1f} |", ms) : std::string(" — |"));
    }
    md.append("\n");
  }
  md.append("\n![strategies and overlap](strategies.png)\n");
}

// The report's load imbalance across the orbit.
void imbalance_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const std::uint32_t most = p.workers.back();
  const Variant& base = results.base;
  md.append(fmt::format(
      "\n## Load imbalance across the orbit\n\nmax / mean of the workers' CPU time per view "
      "(on {} cores the balance is judged on CPU time: busy time also counts the slices other "
      "ranks took), {} workers, {}², {}, with balance on (rays split among the holders of each "
      "cell by predicted cost, worker/balance.h) and off (the thesis's: each cell's rays on its "
      "own worker). Frame max/min is the cluster frame time's spread over the orbit; total CPU "
      "is over all ranks and views, on against off. 1 is perfect balance.\n\n",
      std::thread::hardware_concurrency(), most, p.sweep_size, base.label));
  md.append(
      "| scene | replicas (bytes) | median on | median off | worst on | worst off | busy median "
      "on / off | frame max/min on / off | total CPU on vs off |\n"
      "|---|---|---|---|---|---|---|---|---|\n");
  const std::string off_label = base.label + " unbalanced";
  for (const SceneSpec& spec : p.scenes) {
    struct Side {
      std::vector<double> cpu, busy, ms;
      double total_cpu = 0.0;
    };
    const auto side = [&](const std::string& label) {
      Side out;
      for (const ViewTiming* t : results.timings_of(spec.name, most, p.sweep_size, label)) {
        // Unrounded, as frames.csv has it, so that this table's medians are the CSV's also
        // where one falls on a rounding boundary.
        out.cpu.push_back(t->stats.imbalance_cpu());
        out.busy.push_back(t->stats.imbalance());
        out.ms.push_back(t->stats.cluster_ms());
        for (const v1::RankStats& r : t->stats.ranks()) out.total_cpu += r.cpu_ms();
      }
      return out;
    };
    const Side on = side(base.label), off = side(off_label);
    if (on.cpu.empty() || off.cpu.empty()) continue;
    const auto worst = [](const std::vector<double>& v) {
      return *std::max_element(v.begin(), v.end());
    };
    const auto spread = [&](const std::vector<double>& v) {
      const double low = *std::min_element(v.begin(), v.end());
      return low > 0.0 ? worst(v) / low : 1.0;
    };
    const auto fit = std::find_if(results.fits.begin(), results.fits.end(),
                                  [&](const SceneFit& f) { return f.scene == spec.name; });
    const std::uint32_t replicas = fit != results.fits.end() ? fit->replicas : 0;
    const double replica_mib =
        fit != results.fits.end() ? static_cast<double>(fit->replica_bytes) / (1 << 20) : 0.0;
    md.append(fmt::format(
        "| {} | {} ({:.1f} MiB) | {:.2f} | {:.2f} | {:.2f} | {:.2f} | {:.2f} / {:.2f} "
        "| {:.2f} / {:.2f} | {:+.1f} % |\n",
        spec.name, replicas, replica_mib, percentile(on.cpu, 0.5), percentile(off.cpu, 0.5),
        worst(on.cpu), worst(off.cpu), percentile(on.busy, 0.5), percentile(off.busy, 0.5),
        spread(on.ms), spread(off.ms),
        off.total_cpu > 0.0 ? 100.0 * (on.total_cpu / off.total_cpu - 1.0) : 0.0));
  }
  md.append("\n![load imbalance](imbalance.png)\n");
}

// The report's speed against error, and the tables behind the plots.
void speed_vs_error_section(const Results& results, std::string& md) {
  const Plan& p = results.plan;
  const std::uint32_t most = p.workers.back();
  md.append(
      fmt::format("\n## Speed against error\n\nEach knob that trades one for the other, on {} "
                  "({} workers, {}² unless said), against the float64 reference over views {}: "
                  "primid mismatch (fraction of pixels), holes (pixels the reference hits and "
                  "the frame misses, per frame), Z relative error (p99, worst view), PSNR of "
                  "the sRGB image (worst view; 99 dB: identical). Frame time is the median "
                  "best cluster time, or the client round trip for JPEG.\n\n",
                  p.primary, most, p.sweep_size, fmt::join(p.error_views, ", ")));
  md.append(
      "| knob | value | frame ms | primid mismatch | holes | Z p99 | PSNR dB | note |\n"
      "|---|---|---|---|---|---|---|---|\n");
  for (const ErrorRow& r : results.errors) {
    const auto opt = [](double v, const char* format) {
      return v < 0.0 ? std::string("—") : fmt::format(fmt::runtime(format), v);
    };
    md.append(fmt::format("| {} | {} | {:.1f} | {} | {} | {} | {:.1f} | {} |\n", r.knob, r.value,
                          r.frame_ms, opt(r.primid_mismatch, "{:.2e}"), opt(r.holes, "{:.1f}"),
                          opt(r.z_p99, "{:.2e}"), r.psnr_db, r.note));
  }
  md.append("\n![speed against error](speed_vs_error.png)\n");
  md.append(
      "\nThe tables behind every plot: `scenes.csv`, `frames.csv` (one row per view and "
      "setting), `ranks.csv` (per rank), `speed_vs_error.csv`.\n");
}

}  // namespace

absl::Status write_markdown(const std::filesystem::path& dir, const Results& results) {
  std::string md;
  for (const auto& section :
       {head_and_machine, scenes_section, angle_section, speedup_section, overhead_section,
        strategies_section, imbalance_section, speed_vs_error_section}) {
    section(results, md);
  }

  std::ofstream out(dir / "report.md");
  out << md;
  if (!out)
    return absl::InternalError(fmt::format("cannot write {}", (dir / "report.md").string()));
  return absl::OkStatus();
}

}  // namespace shardcast::bench
