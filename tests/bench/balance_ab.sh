#!/usr/bin/env bash
# A/B of two builds of the cluster (master and workers): for each scene, the 36-view orbit at
# 512² with balance on, the OLD and NEW builds taking turns (ROUNDS times each), then one pass with
# balance off for the CPU figure; one table row per run, imbalance over the views after the
# path's first (max / mean of the ranks' CPU time), as the load-balance goals state them.
#
#   tests/bench/balance_ab.sh OLD_BUILD NEW_BUILD WORKERS SCENE.ply...
#   (a build is a folder with server/shardcast-server and worker/shardcast-worker, as build/;
#   ROUNDS=2 by default; KEEP=DIR keeps every run's --json lines there)
set -euo pipefail

old="$1" new="$2" workers="$3"
shift 3
if [[ -n "${KEEP:-}" ]]; then
  work="$KEEP"
  mkdir -p "$work"
else
  work="$(mktemp -d)"
  trap 'rm -rf "$work"' EXIT
fi

run() {  # BUILD SCENE BALANCE OUT
  mpiexec -n 1 "$1/server/shardcast-server" --batch "$2" --orbit --width 512 --height 512 \
    --balance "$3" --json : -n "$workers" "$1/worker/shardcast-worker" >"$4" 2>"$work/log" ||
    { cat "$work/log" >&2; exit 1; }
}

for scene in "$@"; do
  name="$(basename "$scene" .ply)"
  for round in $(seq "${ROUNDS:-2}"); do
    run "$old" "$scene" on "$work/$name.old.$round.json"
    run "$new" "$scene" on "$work/$name.new.$round.json"
  done
  run "$new" "$scene" off "$work/$name.off.1.json"
done

python3 - "$work" "$workers" <<'EOF'
import glob, json, os, statistics, sys
work, workers = sys.argv[1], sys.argv[2]
print("| scene | workers | build | round | imbalance cpu, median | worst | total CPU ms | vs off |")
print("|---|---|---|---|---|---|---|---|")
runs = {}
for path in sorted(glob.glob(os.path.join(work, "*.*.*.json"))):
    name, build, rnd, _ = os.path.basename(path).rsplit(".", 3)
    frames = [json.loads(l) for l in open(path) if '"imbalance_cpu"' in l][1:]
    imbalance = [f["imbalance_cpu"] for f in frames]
    cpu = sum(r["cpu_ms"] for f in frames for r in f["ranks"])
    runs[(name, build, rnd)] = (statistics.median(imbalance), max(imbalance), cpu)
for (name, build, rnd), (median, worst, cpu) in sorted(runs.items()):
    off = runs[(name, "off", "1")][2]
    print(f"| {name} | {workers} | {build} | {rnd} | {median:.3f} | {worst:.3f} | {cpu:.0f} | "
          f"{100 * (cpu / off - 1):+.1f} % |")
EOF
