#!/usr/bin/env bash
# How late a frame comes when a worker is lost mid-stream: a service of a master and 4 workers
# under the failover launch (README, "What survives failures"), one Interact client (shardcast bench
# --orbit-views --check: every frame's primid digest checked against the offline render of its
# view) for 25 s, SIGNAL (KILL or STOP) sent to rank 2 8 s in. Prints the client's JSON line
# (latency_max_ms: the frame in flight at the loss; failed_frames, wrong_frames) and what the
# master logged (the loss, the re-plan).
#
#   tests/bench/failover_latency.sh KILL|STOP [BUILD] [SCENE.ply] [SIZE]
#   (build/, out/scenes/bunny_sub4.ply, 256)
set -euo pipefail

signal="${1:?usage: failover_latency.sh KILL|STOP [BUILD] [SCENE.ply] [SIZE]}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${2:-$root/build}"
scene="$(realpath "${3:-$root/out/scenes/bunny_sub4.ply}")"
size="${4:-256}"
work="$(mktemp -d)"
mkdir -p "$work/scenes"
ln "$scene" "$work/scenes/scene.ply" 2>/dev/null || cp "$scene" "$work/scenes/scene.ply"
"$bin/gpu/cli/shardcast-render" "$scene" --orbit --width "$size" --height "$size" --json \
  >"$work/expected.jsonl" 2>/dev/null
mpiexec -launcher fork -disable-auto-cleanup -hosts rank0,rank1,rank2,rank3,rank4 \
  -n 1 "$bin/server/shardcast-server" --listen localhost:0 --port-file "$work/port" \
  --scene-root "$work/scenes" --scene scene.ply \
  : -n 4 "$bin/worker/shardcast-worker" >"$work/server.log" 2>&1 &
job=$!
rank() {  # the pid of rank $1: the child of the proxy of host $1
  local proxy
  proxy=$(pgrep -P $job -f -- "--proxy-id $1\$") || return 0
  pgrep -P "$proxy" | head -1 || true
}
stop() {
  local pid
  for r in 2 0; do
    pid=$(rank $r)
    [[ -n "$pid" ]] && kill "-$([[ $r == 0 ]] && echo TERM || echo KILL)" "$pid" 2>/dev/null
  done
  wait $job 2>/dev/null || true
}
trap stop EXIT
for _ in $(seq 600); do [[ -s "$work/port" ]] && break; sleep 0.1; done
client="$bin/client/shardcast --server localhost:$(cat "$work/port")"
$client status --wait 300 >/dev/null
$client bench --orbit-views --check "$work/expected.jsonl" --width "$size" --height "$size" \
  --frames 100000000 --seconds 25 --warmup 3 --encoding raw --json >"$work/bench.json" &
bench=$!
sleep 8
echo "$(date +%H:%M:%S.%3N) SIG$signal to rank 2"
kill "-$signal" "$(rank 2)"
wait $bench
cat "$work/bench.json"
grep -E "is lost|recovered on|is late" "$work/server.log"
