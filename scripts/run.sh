#!/usr/bin/env bash
# The main job on a fresh Debian 12 machine: set up, build, and run cathplan on the
# bundled catheter. Extra arguments replace the default job's arguments.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
if [ $# -gt 0 ]; then
  exec ./build/cli/cathplan "$@"
fi
exec ./build/cli/cathplan equilibrium paper-catheter --currents=0.3,0,0,0.3,0,0
