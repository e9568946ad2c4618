#!/usr/bin/env bash
# The caster on a lent NVIDIA GPU, prepared to run as one command within 8 minutes:
# a Release build of the benchmark, then render_bench for every traversal and both schedules at
# 1024² through EGL's device platform (the first hardware device; SHARDCAST_EGL_DEVICE picks
# another), with Embree at full strength on the same host for scale, and the walk counters.
# The tables go to $OUT (the device tool's folder) or build/gpu_check, beside the GPU's name.
# Both entry points of the single-pass kernel run: the fragment shader and the compute one.
# Run it again from a checkout of the branch wide4 (the 4-wide quantized hierarchy, slower than
# the binary one on llvmpipe: docs/caster_tuning.md) to compare the two layouts on the GPU.
#
#   bash tests/gpu/gpu_check.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out="${OUT:-build/gpu_check}"
mkdir -p "$out"

for tool in cmake ninja; do
  command -v "$tool" >/dev/null || { echo "gpu_check: $tool is missing (deploy/setup.sh installs it)" >&2; exit 2; }
done
if command -v nvidia-smi >/dev/null; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$out/gpu.csv"
else
  echo "gpu_check: no nvidia-smi; EGL will report the device it finds" | tee "$out/gpu.csv"
fi

start=$(date +%s)
cmake --preset release >"$out/configure.log"
timeout 300 cmake --build --preset release --parallel "$(nproc)" --target render_bench \
  >"$out/build.log" 2>&1 || { tail -20 "$out/build.log" >&2; exit 1; }
echo "gpu_check: built in $(( $(date +%s) - start )) s"

timeout 180 build/tests/bench/render_bench --sizes 1024 --views 12 --repeats 3 \
  --traversals dda,pc,acd,eacd,bvh --schedules single,multipass --entries fragment,compute \
  2>"$out/render_bench.log" |
  tee "$out/render_bench.md"
timeout 60 build/tests/bench/render_bench --sizes 1024 --views 12 --repeats 1 \
  --traversals dda,bvh --schedules single --counters 2>>"$out/render_bench.log" |
  tee "$out/counters.md"
echo "gpu_check: done in $(( $(date +%s) - start )) s"
