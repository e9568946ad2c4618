#!/usr/bin/env python3
"""The cost model's plots, from the CSV tables shardcast-bench scale writes.

    python3 client/bench/scale_plot.py docs/scale

Reads predictions.csv (and validation_views.csv where present) in that folder and writes
frame_time.png (predicted frame time against workers, every scene, per network),
efficiency.png (T1 / (N TN)), parts_<scene>.png (the frame's parts, stacked, per network) and
validation.png (measured against predicted hottest-rank CPU ms). Only the standard library's
csv and matplotlib (Debian's python3-matplotlib).
"""

import csv
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display: files only
import matplotlib.pyplot as plt  # noqa: E402

PARTS = [
    ("compute_ms", "hottest rank's work (wall)"),
    ("latency_ms", "rounds x latency"),
    ("bytes_ms", "bytes / bandwidth"),
    ("composite_ms", "master: composite"),
    ("encode_ms", "master: PNG encode"),
]


def read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def series(rows):
    """(scene, size, network) -> rows sorted by workers; a replicated placement's rows are a
    scene of their own, "SCENE+replicas"."""
    out = defaultdict(list)
    for r in rows:
        scene = r["scene"] + ("+replicas" if r.get("replicated") == "1" else "")
        out[(scene, r["size"], r["network"])].append(r)
    for v in out.values():
        v.sort(key=lambda r: int(r["workers"]))
    return out


def plot_lines(by, networks, column, path, ylabel, title, logy):
    """A panel per frame size (rows) and network (columns), a line per scene."""
    sizes = sorted({size for (_, size, _) in by}, key=int)
    scenes = sorted({scene for (scene, _, _) in by})
    # A scene's replicated rows in its colour, dashed.
    bases = sorted({scene.split("+")[0] for scene in scenes})
    colour = {scene: plt.cm.tab10(bases.index(scene.split("+")[0]) % 10) for scene in scenes}
    fig, axes = plt.subplots(len(sizes), len(networks),
                             figsize=(6 * len(networks), 4.2 * len(sizes)), squeeze=False)
    for row, size in enumerate(sizes):
        for ax, net in zip(axes[row], networks):
            for scene in scenes:
                rows = by.get((scene, size, net))
                if not rows:
                    continue
                ax.plot([int(r["workers"]) for r in rows], [float(r[column]) for r in rows],
                        marker="o", color=colour[scene], label=scene,
                        linestyle="--" if "+" in scene else "-")
            ax.set_xscale("log", base=2)
            if logy:
                ax.set_yscale("log")
            ax.set_title(f"{title}, {size}², {net}")
            ax.set_xlabel("workers")
            ax.set_ylabel(ylabel)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    save(fig, path)


def plot_parts(by, folder):
    scenes = sorted({(s, size) for (s, size, _) in by})
    for scene, size in scenes:
        nets = sorted(n for (s, z, n) in by if s == scene and z == size)
        fig, axes = plt.subplots(1, len(nets), figsize=(6 * len(nets), 4.5), squeeze=False)
        for ax, net in zip(axes[0], nets):
            rows = by[(scene, size, net)]
            x = [str(r["workers"]) for r in rows]
            bottom = [0.0] * len(rows)
            for column, label in PARTS:
                y = [float(r[column]) for r in rows]
                ax.bar(x, y, bottom=bottom, label=label)
                bottom = [b + v for b, v in zip(bottom, y)]
            ax.set_title(f"{scene} {size}², {net}: the frame's parts")
            ax.set_xlabel("workers")
            ax.set_ylabel("ms")
            ax.legend(fontsize=7)
        save(fig, folder / f"parts_{scene}_{size}.png")


def plot_validation(folder):
    path = folder / "validation_views.csv"
    if not path.exists():
        return
    rows = read(path)
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for w in sorted({int(r["workers"]) for r in rows}):
        sel = [r for r in rows if int(r["workers"]) == w]
        ax.scatter([float(r["measured_max_cpu_ms"]) for r in sel],
                   [float(r["predicted_max_cpu_ms"]) for r in sel], s=14, label=f"{w} workers")
    top = max(max(float(r["measured_max_cpu_ms"]), float(r["predicted_max_cpu_ms"])) for r in rows)
    ax.plot([0, top], [0, top], color="black", lw=0.8)
    ax.plot([0, top], [0, 1.2 * top], color="grey", lw=0.6, ls="--")
    ax.plot([0, top], [0, 0.8 * top], color="grey", lw=0.6, ls="--", label="±20 %")
    ax.set_xlabel("measured hottest rank CPU ms")
    ax.set_ylabel("predicted")
    ax.set_title("validation: odd orbit views, one frame each")
    ax.legend(fontsize=7)
    save(fig, folder / "validation.png")


def main():
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/scale")
    plot_validation(folder)
    path = folder / "predictions.csv"
    if not path.exists():
        return
    by = series(read(path))
    networks = sorted({n for (_, _, n) in by})
    plot_lines(by, networks, "frame_ms", folder / "frame_time.png", "predicted frame ms",
               "frame time", True)
    plot_lines(by, networks, "efficiency", folder / "efficiency.png", "T1 / (N TN)",
               "efficiency", False)
    plot_parts(by, folder)


if __name__ == "__main__":
    main()
