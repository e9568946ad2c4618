#!/usr/bin/env bash
# Installs the Debian packages shardcast needs (deploy/install.sh), then configures and builds
# Release into build/ (the `release` preset of CMakePresets.json): what deploy/run.sh runs.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/deploy/install.sh"
cd "$root"
cmake --preset release >/dev/null
cmake --build --preset release --parallel "$(nproc)"
