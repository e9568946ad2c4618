#!/usr/bin/env bash
# Where llvmpipe's JIT-compiled kernels spend their time, instruction by instruction: runs
# shardcast-render under `perf record` (Debian's linux-perf), copies the executable anonymous
# mappings (the code LLVM emitted) out of the running process through /proc/PID/mem, and
# prints each loop of the hottest kernel with its share of the JIT samples and its instruction
# mix; an annotated disassembly per region is left in OUT. perf cannot name JIT code (Mesa 22.3
# writes no perf map), and the copy must be taken while the kernels exist, hence the long run.
#
#   tests/bench/jit_profile.sh RENDER OUT [shardcast-render arguments...]
#   e.g. tests/bench/jit_profile.sh build/gpu/cli/shardcast-render /tmp/jit scene.ply
#        --view 0 --width 1024 --height 1024 --repeat 200
# The arguments must keep it rendering for more than COPY_AFTER seconds (default 15).
set -euo pipefail

render="$(realpath "$1")" out="$2"
shift 2
command -v perf >/dev/null || { echo "jit_profile: needs perf (Debian: linux-perf)" >&2; exit 2; }
mkdir -p "$out"
HWLOC_COMPONENTS=-pci,-gl perf record -F 4000 -o "$out/perf.data" "$render" "$@" >/dev/null \
  2>"$out/render.log" &
recorder=$!
sleep "${COPY_AFTER:-15}"
pid="$(pgrep -f -n "^$render" || true)"
[[ -n "$pid" ]] || { echo "jit_profile: the render ended before the copy; render longer" >&2; exit 1; }
python3 - "$pid" "$out" <<'EOF'
import sys
pid, out = sys.argv[1], sys.argv[2]
with open(f"/proc/{pid}/maps") as maps, open(f"/proc/{pid}/mem", "rb") as mem, \
     open(f"{out}/regions.txt", "w") as regions:
    for line in maps:
        fields = line.split()
        if "x" not in fields[1] or len(fields) > 5:  # executable, and no file behind it
            continue
        lo, hi = (int(v, 16) for v in fields[0].split("-"))
        if hi - lo > 1 << 22:  # LLVM's own reservations, not a kernel
            continue
        mem.seek(lo)
        with open(f"{out}/jit_{lo:x}.bin", "wb") as f:
            f.write(mem.read(hi - lo))
        regions.write(f"{lo:x} {hi:x}\n")
EOF
wait "$recorder"
perf script -i "$out/perf.data" -F ip,dso 2>/dev/null | awk '/perf-[0-9]+\.map/ {print $1}' \
  >"$out/jit_samples.txt"
python3 - "$out" <<'EOF'
import collections, re, subprocess, sys
out = sys.argv[1]
samples = collections.Counter(int(v, 16) for v in open(f"{out}/jit_samples.txt"))
total = sum(samples.values()) or 1
for line in open(f"{out}/regions.txt"):
    lo, hi = (int(v, 16) for v in line.split())
    share = sum(n for a, n in samples.items() if lo <= a < hi) * 100 / total
    if share < 2:
        continue
    asm = subprocess.run(["objdump", "-D", "-b", "binary", "-m", "i386:x86-64",
                          f"--adjust-vma={lo:#x}", f"{out}/jit_{lo:x}.bin"],
                         capture_output=True, text=True, check=True).stdout
    code = []  # (address, text, share of the JIT samples)
    with open(f"{out}/annotated_{lo:x}.txt", "w") as annotated:
        for row in asm.splitlines():
            m = re.match(r"\s*([0-9a-f]+):\s+(?:[0-9a-f]{2} )+\s*(.*)", row)
            if not m:
                continue
            a = int(m.group(1), 16)
            code.append((a, m.group(2), samples.get(a, 0) * 100 / total))
            annotated.write(f"{code[-1][2]:6.2f} {row}\n")
    print(f"region {lo:x}-{hi:x}: {share:.1f} % of the JIT samples")
    loops = {}  # a backward jump's target: the loop's head, and its last jump
    for a, text, _ in code:
        m = re.match(r"j\w+\s+0x([0-9a-f]+)", text)
        if m and int(m.group(1), 16) < a:
            head = int(m.group(1), 16)
            loops[head] = max(loops.get(head, 0), a)
    for head, end in sorted(loops.items()):
        body = [(text, s) for a, text, s in code if head <= a <= end]
        share = sum(s for _, s in body)
        if share < 1:
            continue
        spills = sum(1 for t, _ in body if "(%rsp)" in t and t.startswith(("vmov", "mov")))
        loads = sum(1 for t, _ in body if re.search(r"\(%r(?!sp)[a-z0-9]+[,)]", t))
        gathers = sum(1 for t, _ in body if "gather" in t)
        print(f"  loop {head:x}-{end:x}: {share:5.1f} %, {len(body)} instructions "
              f"({loads} loads, {gathers} gathers, {spills} spills or reloads)")
EOF
