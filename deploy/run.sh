#!/usr/bin/env bash
# The main job on the embedded default: installs and builds (deploy/setup.sh), generates the
# embedded bunny subdivided 4 times (940,544 triangles), prints its statistics for 4 workers, and
# renders the standard orbit on a localhost MPI cluster (a master and 4 workers) into out/frames.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/setup.sh"

out="${SHARDCAST_OUT:-$root/out}"
mkdir -p "$out"
"$root/build/scene/cli/shardcast-scene" gen bunny --levels 4 -o "$out/bunny_sub4.ply"
"$root/build/scene/cli/shardcast-scene" info "$out/bunny_sub4.ply" --workers 4
echo "scene written to $out/bunny_sub4.ply"
# The standard orbit on a localhost cluster: a master and 4 workers, ray passing.
mpiexec -n 1 "$root/build/server/shardcast-server" --batch "$out/bunny_sub4.ply" --orbit \
  --width 256 --height 256 --traversal eacd --out "$out/frames" --summary \
  : -n 4 "$root/build/worker/shardcast-worker"
echo "frames written to $out/frames"
