#!/usr/bin/env bash
# The main job on the embedded default: installs and builds (deploy/setup.sh), generates the
# embedded bunny subdivided 4 times (940,544 triangles), starts a localhost cluster (the gRPC
# server as rank 0 and 4 workers on llvmpipe), renders the standard orbit through the shardcast
# client into out/frames, prints the timing summary and shuts the cluster down.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/setup.sh"

bin="$root/build"
out="${SHARDCAST_OUT:-$root/out}"
mkdir -p "$out/scenes"
"$bin/scene/cli/shardcast-scene" gen bunny --levels 4 -o "$out/scenes/bunny_sub4.ply"
"$bin/scene/cli/shardcast-scene" info "$out/scenes/bunny_sub4.ply" --workers 4
echo "scene written to $out/scenes/bunny_sub4.ply"

port_file="$out/server.port"
rm -f "$port_file"
# The failover launch (README, "What survives failures"): every rank under a hydra proxy of its own
# (a host name a rank, started by fork) and -disable-auto-cleanup, so that a worker that dies or
# stalls is dropped and the others go on serving.
mpiexec -launcher fork -disable-auto-cleanup -hosts rank0,rank1,rank2,rank3,rank4 \
  -n 1 "$bin/server/shardcast-server" --listen localhost:0 --port-file "$port_file" \
  --scene-root "$out/scenes" --scene bunny_sub4.ply \
  : -n 4 "$bin/worker/shardcast-worker" >"$out/server.log" 2>&1 &
cluster=$!
stop_cluster() {
  # SIGTERM to the server rank: it stops serving and tells the workers to exit.
  pkill -TERM -f "^$bin/server/shardcast-server .*$port_file" 2>/dev/null || true
  wait "$cluster" 2>/dev/null || true
}
trap stop_cluster EXIT
for _ in $(seq 600); do
  [[ -s "$port_file" ]] && break
  kill -0 "$cluster" 2>/dev/null || { cat "$out/server.log"; echo "the cluster did not start" >&2; exit 1; }
  sleep 0.1
done
server="localhost:$(cat "$port_file")"
client="$bin/client/shardcast --server $server"
echo "cluster: 1 master (gRPC on $server) + 4 workers; log in $out/server.log"
$client status --wait 300
$client path --orbit --width 256 --height 256 --out "$out/frames"
$client status
echo "frames written to $out/frames"
