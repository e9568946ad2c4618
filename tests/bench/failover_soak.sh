#!/usr/bin/env bash
# The failover soak: a service cluster of a master and 5 workers under the failover launch
# (README, "What survives failures") streams Interact to 4 clients (shardcast bench --orbit-views
# --check: every frame's primid digest is checked against the offline render of its orbit view)
# while
# workers are SIGSTOPped, SIGCONTed and SIGKILLed on a schedule, and the RSS of every rank is
# sampled each second. Prints three tables: per client its frames, failed frames (each an
# error that names its cause, in the client's log), wrong frames, frames that came late from a
# recovery, and its latencies; per event when it happened and what the master logged; per rank
# its RSS at the start, its most and at the end. Then who is left running: nobody may be.
# Bounded: the clients stream for SOAK_S seconds (default 110), the whole run under 3 minutes.
#
#   tests/bench/failover_soak.sh [BUILD] [SCENE.ply]   (build/, out/scenes/bunny_sub4.ply)
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
bin="${1:-$root/build}"
scene="$(realpath "${2:-$root/out/scenes/bunny_sub4.ply}")"
soak_s="${SOAK_S:-110}"
workers=5
size=128
work="$(mktemp -d)"
export SHARDCAST_SOAK="$work"  # in every rank's environment: none may outlive the run
tagged() {
  for p in $(pgrep -f shardcast- || true); do
    grep -qz "SHARDCAST_SOAK=$work" "/proc/$p/environ" 2>/dev/null && echo "$p"
  done
  true
}
cleanup() { for p in $(tagged); do kill -KILL "$p" 2>/dev/null || true; done; }
trap cleanup EXIT
mkdir -p "$work/scenes"
ln "$scene" "$work/scenes/scene.ply" 2>/dev/null || cp "$scene" "$work/scenes/scene.ply"
now_ms() { echo $(($(date +%s%N) / 1000000)); }

"$bin/gpu/cli/shardcast-render" "$scene" --orbit --width $size --height $size --json \
  >"$work/expected.jsonl" 2>/dev/null

hosts=$(seq -s, -f "rank%g" 0 $workers)
mpiexec -launcher fork -disable-auto-cleanup -hosts "$hosts" \
  -n 1 "$bin/server/shardcast-server" --listen localhost:0 --port-file "$work/port" \
  --scene-root "$work/scenes" --scene scene.ply --worker-timeout 2 \
  : -n $workers "$bin/worker/shardcast-worker" >"$work/server.log" 2>&1 &
job=$!
for _ in $(seq 600); do [[ -s "$work/port" ]] && break; sleep 0.1; done
client="$bin/client/shardcast --server localhost:$(cat "$work/port")"
$client status --wait 300 >/dev/null
# Each rank's pid, in rank order: rank r runs under the proxy of host r ("--proxy-id r").
pids=()
for r in $(seq 0 $workers); do
  proxy=$(pgrep -P $job -f -- "--proxy-id $r\$")
  pids+=("$(pgrep -P "$proxy" | head -1)")
done

( while kill -0 $job 2>/dev/null; do
    for r in "${!pids[@]}"; do
      kb=$(ps -o rss= -p "${pids[$r]}" 2>/dev/null | tr -d ' ') && [[ -n "$kb" ]] && echo "$r $kb"
    done
    sleep 1
  done >"$work/rss.log" ) &
sampler=$!

start=$(now_ms)
for c in 1 2 3 4; do
  $client bench --orbit-views --check "$work/expected.jsonl" --width $size --height $size \
    --frames 100000000 --seconds "$soak_s" --warmup 0 --encoding raw --json \
    >"$work/client$c.json" 2>"$work/client$c.err" &
done

events=()
at() {  # at SECONDS SIGNAL RANK WHAT: sends SIGNAL to RANK at SECONDS after the clients began
  local wait_ms=$(($1 * 1000 - ($(now_ms) - start)))
  ((wait_ms > 0)) && sleep "$((wait_ms / 1000)).$(printf %03d $((wait_ms % 1000)))"
  kill "-$2" "${pids[$3]}" && events+=("$(date +%H:%M:%S.%3N) | $1 s | SIG$2 to rank $3 | $4")
}
at 10 STOP 1 "a stall of 1.5 s: past half its deadline (2.1 s), within it"
sleep 1.5
kill -CONT "${pids[1]}" && events+=("$(date +%H:%M:%S.%3N) | 11.5 s | SIGCONT to rank 1 | it answers late, and is only reported")
at 25 STOP 2 "a stall past the deadlines: dropped"
at 40 CONT 2 "the dropped rank resumes, reads its drop and exits"
at 55 KILL 3 "a worker killed"
at 80 KILL 4 "a second worker killed"
wait $(jobs -p | grep -v -e "^$job\$" -e "^$sampler\$") 2>/dev/null || true
status=$($client status)
kill -TERM "${pids[0]}"
wait $job 2>/dev/null || true
wait $sampler 2>/dev/null || true
sleep 1

echo "| client | frames | failed | wrong | late from a recovery | latency p50 ms | p95 ms | slowest ms |"
echo "|---|---|---|---|---|---|---|---|"
for c in 1 2 3 4; do
  python3 - "$work/client$c.json" "$c" <<'EOF'
import json, sys
try:
    j = json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])
    print(f"| {sys.argv[2]} | {j['frames']} | {j['failed_frames']} | {j['wrong_frames']} | "
          f"{j['recovered_frames']} | {j['latency_p50_ms']:.1f} | {j['latency_p95_ms']:.1f} | "
          f"{j['latency_max_ms']:.0f} |")
except Exception as e:
    print(f"| {sys.argv[2]} | the client printed no result ({e}) | | | | | | |")
EOF
done
for c in 1 2 3 4; do sed "s/^/    client $c: /" "$work/client$c.err"; done
echo
echo "| at | after | event | what |"
echo "|---|---|---|---|"
for e in "${events[@]}"; do echo "| $e |"; done
echo
echo "the master's log of it:"
grep -E "is lost|recovered on|is late|frame [0-9]+: " "$work/server.log" | sed 's/^/    /'
grep -E "dropped by the master" "$work/server.log" | sed 's/^/    /'
echo
echo "| rank | RSS at start MiB | most MiB | at end MiB |"
echo "|---|---|---|---|"
awk '{ if (!($1 in first)) first[$1] = $2; if ($2 > most[$1]) most[$1] = $2; last[$1] = $2 }
     END { for (r in first) printf "| %s | %.1f | %.1f | %.1f |\n", r, first[r] / 1024,
           most[r] / 1024, last[r] / 1024 }' "$work/rss.log" | sort -t'|' -k2n
echo
echo "$status" | sed -n '/^cluster/,$p'
left=$(tagged)
echo "left running after the run: ${left:-nobody}"
