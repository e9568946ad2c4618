#!/usr/bin/env bash
# The counted work's validation (worker/counted_work.h): a batch whose ranks all run on one core
# with one llvmpipe thread, so that each rank's cast-and-route CPU (work_cpu_ms) is its own
# pieces' alone, the ranks taking turns on the core; then, per rank and frame after the path's
# first, that CPU over the counted work the costs give it (work_ms): its median, 10th and 90th
# percentiles, and the share within 10 %. The costs are fitted the same way, pinned, at 1 worker
# (--fit-work-costs).
#
#   tests/bench/work_replay.sh BUILD COSTS.json WORKERS SCENE.ply [batch flags...]
#   e.g. tests/bench/work_replay.sh build costs.json 4 bunny_sub4.ply --orbit --width 256 \
#          --height 256 --traversal dda --worker-memory 17MiB
set -euo pipefail

build="$1" costs="$2" workers="$3" scene="$4"
shift 4
out="$(mktemp)"
trap 'rm -f "$out"' EXIT
LP_NUM_THREADS=1 taskset -c 0 mpiexec -n 1 "$build/server/shardcast-server" --batch "$scene" \
  --count-work --work-costs "$costs" --json "$@" : -n "$workers" "$build/worker/shardcast-worker" \
  2>/dev/null | grep '"view"' >"$out"
python3 - "$out" <<'PY'
import json, statistics, sys
errors = []
for i, line in enumerate(open(sys.argv[1])):
    if i == 0:
        continue  # the path's first frame builds its targets
    frame = json.loads(line)
    for rank in frame["ranks"]:
        errors.append(rank["work_cpu_ms"] / rank["work_ms"] - 1.0)
errors.sort()
n = len(errors)
within = sum(abs(e) <= 0.10 for e in errors)
print(f"{n} rank-frames: CPU / counted work - 1, median {statistics.median(errors):+.3f}, "
      f"p10 {errors[n // 10]:+.3f}, p90 {errors[9 * n // 10]:+.3f}; within 10 %: {within} "
      f"({100 * within / n:.0f} %)")
PY
