#!/usr/bin/env python3
"""The results report's plots, from the CSV tables shardcast-bench report writes.

    python3 client/bench/plot_report.py docs/results

Reads plan.csv, scenes.csv, frames.csv, ranks.csv and speed_vs_error.csv in that folder and writes
angle_<scene>.png, speedup.png, overhead.png, strategies.png, imbalance.png and
speed_vs_error.png beside them. Only the standard library's csv and matplotlib (Debian's
python3-matplotlib): the tables are small.
"""

import csv
import statistics
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display: files only
import matplotlib.pyplot as plt  # noqa: E402

DEFAULT = "eacd single passing overlap"


def read(folder, name):
    with open(folder / name, newline="") as f:
        return list(csv.DictReader(f))


def save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finish(fig, ax, path, title, xlabel, ylabel):
    """Labels, a light grid and a small legend: every line plot's frame."""
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    save(fig, path)


def default_rows(frames):
    return [r for r in frames if r["variant"] == DEFAULT and r["cluster"] == "default"]


def plot_angles(folder, frames):
    rows = default_rows(frames)
    most = max(int(r["workers"]) for r in rows)
    scenes = sorted({r["scene"] for r in rows})
    for scene in scenes:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
        series = defaultdict(list)
        for r in rows:
            if r["scene"] != scene:
                continue
            n, size = int(r["workers"]), int(r["size"])
            if n == most:
                series[f"{size}², {n} workers"].append((int(r["view"]) * 10, float(r["cluster_ms"])))
        sweep = {int(r["size"]) for r in rows if r["scene"] == scene and int(r["workers"]) != most}
        for r in rows:
            n, size = int(r["workers"]), int(r["size"])
            if r["scene"] == scene and n != most and size in sweep:
                series[f"{size}², {n} worker{'s' if n > 1 else ''}"].append(
                    (int(r["view"]) * 10, float(r["cluster_ms"])))
        for label, points in sorted(series.items()):
            points.sort()
            ax.plot([p[0] for p in points], [p[1] for p in points], marker=".", label=label)
        ax.set_title(f"{scene}: frame time against view angle")
        ax.set_xlabel("orbit angle (degrees)")
        ax.set_ylabel("cluster frame time (ms)")
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        save(fig, folder / f"angle_{scene}.png")


def median_by(rows, key):
    groups = defaultdict(list)
    for r in rows:
        groups[key(r)].append(float(r["cluster_ms"]))
    return {k: statistics.median(v) for k, v in groups.items()}


def plot_speedup(folder, frames, sweep):
    rows = default_rows(frames)
    medians = median_by([r for r in rows if int(r["size"]) == sweep],
                        lambda r: (r["scene"], int(r["workers"])))
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for scene in sorted({s for s, _ in medians}):
        points = sorted((n, ms) for (s, n), ms in medians.items() if s == scene)
        base_n, base_ms = points[0]
        ax.plot([n for n, _ in points], [base_ms / ms for _, ms in points], marker="o",
                label=f"{scene} (vs {base_n})")
    finish(fig, ax, folder / "speedup.png",
           f"speedup over the fewest workers that fit, {sweep}²",
           "workers", "speedup (median frame time)")


def plot_overhead(folder, frames, ranks, sweep):
    rows = default_rows(frames)
    most = max(int(r["workers"]) for r in rows)
    chosen = [r for r in rows if int(r["workers"]) == most and int(r["size"]) == sweep]
    # The scene with the most triangles that ran on the most workers at the sweep size, as the
    # table; here every scene, one group of bars per scene, mean over the views.
    keys = {(r["scene"], r["view"]) for r in chosen}
    per_rank = defaultdict(lambda: defaultdict(list))
    for r in ranks:
        if (r["variant"] == DEFAULT and r["cluster"] == "default" and int(r["workers"]) == most
                and int(r["size"]) == sweep and (r["scene"], r["view"]) in keys):
            # cast_ms includes the upload; busy_ms is everything but idle: what is left of it
            # after the cast and the routing is the ray transfer (and bookkeeping).
            cast, upload = float(r["cast_ms"]), float(r["upload_ms"])
            routing, busy = float(r["routing_ms"]), float(r["busy_ms"])
            parts_of_rank = {"cast_ms": cast - upload, "upload_ms": upload, "routing_ms": routing,
                             "transfer_ms": max(0.0, busy - cast - routing),
                             "idle_ms": float(r["idle_ms"])}
            for part, value in parts_of_rank.items():
                per_rank[(r["scene"], int(r["rank"]))][part].append(value)
    master = defaultdict(lambda: defaultdict(list))
    for r in chosen:
        master[r["scene"]]["composite_ms"].append(float(r["composite_ms"]))
        master[r["scene"]]["encode_ms"].append(float(r["encode_ms"]))
        master[r["scene"]]["transport_ms"].append(
            float(r["roundtrip_ms"]) - float(r["server_ms"]))
    labels, stacks = [], defaultdict(list)
    parts = ["cast_ms", "upload_ms", "routing_ms", "transfer_ms", "idle_ms", "composite_ms",
             "encode_ms", "transport_ms"]
    for scene in sorted(master):
        ranks_of_scene = sorted(k for s, k in per_rank if s == scene)
        labels.append(f"{scene}\nmaster")
        for part in parts:
            stacks[part].append(statistics.mean(master[scene][part]) if part in master[scene] else 0.0)
        for k in ranks_of_scene:
            labels.append(f"{scene}\nrank {k}")
            for part in parts:
                values = per_rank[(scene, k)].get(part, [])
                stacks[part].append(statistics.mean(values) if values else 0.0)
    fig, ax = plt.subplots(figsize=(max(6.4, 0.45 * len(labels)), 4.2))
    bottom = [0.0] * len(labels)
    for part in parts:
        ax.bar(range(len(labels)), stacks[part], bottom=bottom, label=part.replace("_ms", ""))
        bottom = [b + v for b, v in zip(bottom, stacks[part])]
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, rotation=90, fontsize=6)
    ax.set_ylabel("ms per frame (mean over the orbit)")
    ax.set_title(f"where each rank's time goes, {most} workers, {sweep}²")
    ax.legend(fontsize=7, ncol=4)
    save(fig, folder / "overhead.png")


def plot_strategies(folder, frames, sweep, primary):
    rows = [r for r in frames if r["cluster"] == "default" and int(r["size"]) == sweep]
    medians = median_by([r for r in rows if r["scene"] == primary],
                        lambda r: (r["variant"], int(r["workers"])))
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for variant in sorted({v for v, _ in medians}):
        points = sorted((n, ms) for (v, n), ms in medians.items() if v == variant)
        ax.plot([n for n, _ in points], [ms for _, ms in points], marker="o", label=variant)
    finish(fig, ax, folder / "strategies.png",
           f"{primary}, {sweep}²: strategies, overlap, traversals, schedules",
           "workers", "median cluster frame time (ms)")


def plot_imbalance(folder, frames, sweep):
    rows = default_rows(frames)
    most = max(int(r["workers"]) for r in rows)
    fig, ax = plt.subplots(figsize=(7.2, 4.2))
    for k, scene in enumerate(sorted({r["scene"] for r in rows})):
        color = f"C{k}"
        for variant, style, suffix in ((DEFAULT, "-", "on"), (DEFAULT + " unbalanced", "--", "off")):
            points = sorted((int(r["view"]) * 10, float(r["imbalance_cpu"])) for r in frames
                            if r["variant"] == variant and r["cluster"] == "default"
                            and r["scene"] == scene and int(r["workers"]) == most
                            and int(r["size"]) == sweep)
            if points:
                ax.plot([p[0] for p in points], [p[1] for p in points], style, color=color,
                        marker="." if suffix == "on" else None, label=f"{scene}, balance {suffix}")
    finish(fig, ax, folder / "imbalance.png",
           f"load imbalance across the orbit, {most} workers, {sweep}², balance on and off",
           "orbit angle (degrees)", "max / mean worker CPU time")


def plot_speed_vs_error(folder, errors):
    knobs = list(dict.fromkeys(r["knob"] for r in errors))
    fig, axes = plt.subplots(1, len(knobs), figsize=(3.2 * len(knobs), 3.6), squeeze=False)
    for ax, knob in zip(axes[0], knobs):
        rows = [r for r in errors if r["knob"] == knob]
        xs = [float(r["frame_ms"]) for r in rows]
        ys = [float(r["psnr_db"]) for r in rows]
        ordered = knob in ("resolution", "jpeg quality", "interactive reduction")
        ax.plot(xs, ys, marker="o", linestyle="-" if ordered else "")
        for r, x, y in zip(rows, xs, ys):
            ax.annotate(r["value"].replace(" (default)", "*"), (x, y), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
        ax.set_title(knob, fontsize=9)
        ax.set_xlabel("frame time (ms)", fontsize=8)
        against = "the full frame" if knob == "interactive reduction" else "the float64 reference"
        ax.set_ylabel(f"PSNR against {against} (dB)", fontsize=8)
        ax.grid(True, alpha=0.3)
    save(fig, folder / "speed_vs_error.png")


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: plot_report.py RESULTS_DIR")
    folder = Path(sys.argv[1])
    plan = {r["key"]: r["value"] for r in read(folder, "plan.csv")}
    sweep, primary = int(plan["sweep_size"]), plan["primary"]
    frames = read(folder, "frames.csv")
    ranks = read(folder, "ranks.csv")
    errors = read(folder, "speed_vs_error.csv")
    if not frames or not errors:
        sys.exit(f"plot_report.py: {folder} has no frames or no speed_vs_error rows")
    plot_angles(folder, frames)
    plot_speedup(folder, frames, sweep)
    plot_overhead(folder, frames, ranks, sweep)
    plot_strategies(folder, frames, sweep, primary)
    plot_imbalance(folder, frames, sweep)
    plot_speed_vs_error(folder, errors)


if __name__ == "__main__":
    main()
