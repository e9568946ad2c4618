#!/usr/bin/env bash
# The service's latency benchmark: for 1 and 4 workers, a localhost cluster serving SCENE, then
# `shardcast bench` (Interact, closed loop, camera sent -> frame decoded) at 256² and 512² for
# both strategies, and a burst of 10,000 camera updates at 256². Prints one table row per run.
#
#   tests/bench/service_bench.sh [BUILD_DIR] [SCENE.ply]   (default: build/, bunny_sub4 generated)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="$(cd "${1:-$root/build}" && pwd)"
work="$(mktemp -d)"
trap 'pkill -TERM -f "^$bin/server/shardcast-server .*$work" 2>/dev/null || true; wait; rm -rf "$work"' EXIT
if [[ $# -ge 2 ]]; then
  cp "$2" "$work/scene.ply"
else
  "$bin/scene/cli/shardcast-scene" gen bunny --levels 4 -o "$work/scene.ply" >/dev/null
fi

for workers in 1 4; do
  rm -f "$work/port"
  mpiexec -n 1 "$bin/server/shardcast-server" --listen localhost:0 --port-file "$work/port" \
    --scene-root "$work" --scene scene.ply : -n "$workers" "$bin/worker/shardcast-worker" \
    >"$work/server.log" 2>&1 &
  cluster=$!
  while [[ ! -s "$work/port" ]]; do
    kill -0 "$cluster" 2>/dev/null || { cat "$work/server.log"; exit 1; }
    sleep 0.1
  done
  client="$bin/client/shardcast --server localhost:$(cat "$work/port")"
  $client status --wait 300 >/dev/null
  for size in 256 512; do
    for strategy in passing sort-last; do
      frames=$((size == 256 ? 100 : 40))
      burst=$((size == 256 && workers == 4 ? 10000 : 0))
      echo "## $workers workers, ${size}², $strategy"
      $client bench --width "$size" --height "$size" --frames "$frames" --strategy "$strategy" \
        --burst "$burst"
    done
  done
  pkill -TERM -f "^$bin/server/shardcast-server .*$work/port"
  wait "$cluster"
done
