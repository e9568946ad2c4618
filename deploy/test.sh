#!/usr/bin/env bash
# The test command: installs what is missing (deploy/install.sh), builds the ASan+UBSan
# configuration with clang (the `asan` presets of CMakePresets.json: every test and the
# libFuzzer target, nothing the tests do not run) and runs every test there with ctest, the
# bounded 60 s fuzz run included.
#
# ctest runs one test more than there are cores: the tests wait on their child processes and
# sockets for about a fifth of their time, so the cores stay busy (on the 2-core VM, 329 s of
# tests at 2 at a time, 264 s at 3, 287 s at 4).
#
# The configure preset debugs with line tables only (-gline-tables-only): the sanitizers' stack
# traces name every file and line as with -g, and the build takes 12 % less per file (the
# client's main.cpp: 48.5 s against 55.0 s of clang under ASan, measured while another build ran).
# The programs' front ends, the RPC layers, the master's control and the tests that drive them
# compile at -O0, the sanitizers still on (cmake/ShardcastOptions.cmake, shardcast_front_end):
# they were two thirds of the build's compile, and their run time is that of what they call;
# what makes frames stays at -O2 (the test command at 7c74f2f: 8 min 11 s to 9 min 27 s from
# a clean clone, five runs; 11 min 37 s to 12 min 36 s at 542f223).
#
# The test preset's environment (JSON holds no comments, so the reasons are here):
#  - fast_unwind_on_malloc=1: the slow unwinder takes libgcc's unwind lock inside malloc, which
#    deadlocks against llvmpipe's JIT registering its frames under that same lock.
#  - intercept_tls_get_addr=0: clang 14's runtime takes a thread's dynamic TLS block that glibc
#    (2.25 and later: Debian 12 has 2.36) mallocs 16 bytes into a page for glibc 2.19's, reads
#    the 16 bytes before it as that block's bounds, and LeakSanitizer's tracer then scans that
#    garbage at exit and dies ("Tracer caught signal 11", exit 1): a worker rank now and then,
#    as the order of its threads' allocations varies (LLVM 17 fixed the guess). The blocks are
#    malloc'd, so LeakSanitizer still finds what they hold through the threads' vectors.
#  - HWLOC_COMPONENTS=-pci,-gl: MPICH asks hwloc for the machine's topology at MPI_Init, and the
#    ranks, all on one machine, need neither plugin: pci leaks what it allocates there (reported
#    from the plugin's unloaded frames, which no suppression can name); gl opens every X display
#    to look for NVIDIA GPUs, so a rank started beside a viewer test's Xvfb connected to it and
#    was ended when that Xvfb went away.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/install.sh"
cd "$root"
cmake --preset asan >/dev/null
cmake --build --preset asan --parallel "$(nproc)"
ctest --preset asan --parallel "$(($(nproc) + 1))"
