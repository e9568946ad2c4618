#!/usr/bin/env bash
# What built programs link, as the dynamic loader will load it (readelf's NEEDED entries; the
# build links --as-needed, so a library named here is one the program uses):
#
#   check_links.sh REGEX BINARY...   exit 1 naming each BINARY that needs a library matching REGEX
set -euo pipefail

forbidden=$1
shift
failures=0
for binary in "$@"; do
  needed=$(readelf -d "$binary" | sed -nE 's/.*\(NEEDED\).*\[(.*)\]/\1/p')
  if bad=$(grep -E "$forbidden" <<<"$needed"); then
    echo "$(basename "$binary") needs $(tr '\n' ' ' <<<"$bad")"
    failures=$((failures + 1))
  else
    echo "$(basename "$binary"): none of /$forbidden/ among $(wc -l <<<"$needed") libraries"
  fi
done
((failures == 0))
