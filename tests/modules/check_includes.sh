#!/usr/bin/env bash
# The modules' one-way rules, on what each source file includes, directly or through the
# project's own headers:
#   scene/                     no GL, MPI or gRPC; no gpu/, worker/, server/, client/, proto/
#   gpu/                       no MPI or gRPC; no worker/, server/, client/, proto/
#   worker/                    no gRPC; no server/, client/, proto/
#   proto/                     no GL or MPI
#   server/ but the master     no GL or MPI (server/master.*, server/master_*, server/mpi_cluster.*
#                              and the program's main.cpp are the MPI side)
#   client/                    no GL or MPI, but the viewer's window (client/view/viewer_main.cpp),
#                              which may open a GL window
#
#   check_includes.sh ROOT              exit 0, or 1 listing each violation and its chain
#   check_includes.sh --self-test ROOT  plants a violation in a copy of ROOT: exit 0 if the
#                                       check catches it, 1 if not
set -euo pipefail

readonly kMpi='^mpi\.h$'
readonly kGl='^(GL|EGL|GLFW|KHR)/'
readonly kGrpc='^(grpc|grpcpp)/|^google/protobuf/|\.pb\.h$'

# The names a file includes, one a line ("gpu/renderer.h", "mpi.h").
includes_of() {
  sed -nE 's/^[[:space:]]*#[[:space:]]*include[[:space:]]*[<"]([^>"]+)[>"].*/\1/p' "$1"
}

# Prints "NAME<TAB>CHAIN" for everything `file` includes, through the project headers it
# includes (those under ROOT), each once.
closure() {
  local root=$1 file=$2
  local -A seen=()
  local -a queue=("$file") chains=("$file")
  local i=0
  while ((i < ${#queue[@]})); do
    local current=${queue[i]} chain=${chains[i]}
    ((i += 1))
    local name
    while IFS= read -r name; do
      [[ -n ${seen[$name]:-} ]] && continue
      seen[$name]=1
      printf '%s\t%s\n' "$name" "$chain"
      if [[ -f "$root/$name" ]]; then
        queue+=("$name")
        chains+=("$chain -> $name")
      fi
    done < <(includes_of "$root/$current")
  done
}

# The rules of a source file: "LABEL=PATTERN" lines, empty for a file no rule covers.
rules_of() {
  case $1 in
    scene/*)
      printf '%s\n' "GL=$kGl" "MPI=$kMpi" "gRPC=$kGrpc" \
        "another module=^(gpu|worker|server|client|proto)/" ;;
    gpu/*) printf '%s\n' "MPI=$kMpi" "gRPC=$kGrpc" "a later module=^(worker|server|client|proto)/" ;;
    worker/*) printf '%s\n' "gRPC=$kGrpc" "a later module=^(server|client|proto)/" ;;
    proto/*) printf '%s\n' "GL=$kGl" "MPI=$kMpi" ;;
    server/master.* | server/master_* | server/mpi_cluster.* | server/main.cpp) ;;
    server/*) printf '%s\n' "GL=$kGl" "MPI=$kMpi" ;;
    client/view/viewer_main.cpp) printf '%s\n' "MPI=$kMpi" ;;
    client/*) printf '%s\n' "GL=$kGl" "MPI=$kMpi" ;;
  esac
}

check() {
  local root=$1 violations=0 file rule name chain
  while IFS= read -r file; do
    local -a rules=()
    mapfile -t rules < <(rules_of "$file")
    ((${#rules[@]})) || continue
    while IFS=$'\t' read -r name chain; do
      for rule in "${rules[@]}"; do
        if [[ $name =~ ${rule#*=} ]]; then
          echo "$file includes ${rule%%=*}: $name (through $chain)"
          violations=$((violations + 1))
        fi
      done
    done < <(closure "$root" "$file")
  done < <(cd "$root" && find scene gpu worker proto server client -type f \
             \( -name '*.h' -o -name '*.cpp' \) | sort)
  if ((violations)); then
    echo "$violations include(s) break the modules' one-way rules (tests/modules/check_includes.sh)"
    return 1
  fi
  echo "every file of scene, gpu, worker, proto, server and client keeps its module's rules"
}

self_test() {
  local root=$1 copy
  copy=$(mktemp -d)
  trap 'rm -rf "$copy"' RETURN
  (cd "$root" && cp -r scene gpu worker proto server client "$copy/")
  # A GL-free header that the service and every client reach, made to include MPI.
  printf '#include <mpi.h>\n' >>"$copy/gpu/frame_settings.h"
  local out
  if out=$(check "$copy"); then
    echo "the check passed a tree where gpu/frame_settings.h includes <mpi.h>"
    return 1
  fi
  for expected in "gpu/frame_settings.h includes MPI: mpi.h" \
                  "client/cli/main.cpp includes MPI: mpi.h (through client/cli/main.cpp" \
                  "server/service.cpp includes MPI: mpi.h"; do
    if ! grep -qF "$expected" <<<"$out"; then
      echo "the planted violation was not reported as \"$expected\":"
      echo "$out"
      return 1
    fi
  done
  echo "the planted <mpi.h> in gpu/frame_settings.h is caught where it reaches:"
  grep -F "mpi.h" <<<"$out" | head -5
}

if [[ ${1:-} == --self-test ]]; then
  self_test "$2"
else
  check "$1"
fi
