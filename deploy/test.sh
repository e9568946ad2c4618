#!/usr/bin/env bash
# The test command: installs what is missing and builds Release (deploy/setup.sh), then builds
# the ASan+UBSan configuration with clang (where the libFuzzer target lives too) and runs every
# test there with ctest, the bounded fuzz run included.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/setup.sh"

asan_dir="${SHARDCAST_ASAN_BUILD_DIR:-$root/build-asan}"
CC=clang CXX=clang++ cmake -S "$root" -B "$asan_dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DSHARDCAST_WERROR=ON -DSHARDCAST_SANITIZE=ON -DSHARDCAST_FUZZ=ON -DSHARDCAST_BENCHMARKS=OFF \
  >/dev/null
cmake --build "$asan_dir" --parallel "$(nproc)"

# fast_unwind_on_malloc: the slow unwinder takes libgcc's unwind lock inside malloc, which
# deadlocks against llvmpipe's JIT registering its frames under that same lock.
export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1:strict_string_checks=1:fast_unwind_on_malloc=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
# MPICH asks hwloc for the machine's topology at MPI_Init, and the cluster tests' ranks, all on
# one machine, need neither of these two of its plugins:
#  - pci leaks what it allocates there (LeakSanitizer reports it at exit from the plugin's
#    unloaded frames, so no suppression can name it);
#  - gl opens every X display :0 to :N to look for NVIDIA GPUs, so a rank starting while a
#    viewer test's Xvfb runs connects to it, and Xlib ends that rank when the Xvfb goes away
#    ("X connection to :1 broken"): a cluster that then never served hung the report test.
export HWLOC_COMPONENTS=-pci,-gl
ctest --test-dir "$asan_dir" --output-on-failure --parallel "$(nproc)" --timeout 600
