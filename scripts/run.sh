#!/usr/bin/env bash
# The main job on a fresh Debian 12 machine: set up, build, and plan the paper's circular
# trajectory on the bundled catheter (summary on stderr, plan in circle-plan.json, picture
# in circle-plan.svg). Extra arguments replace the default job's arguments.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/build.sh
if [ $# -gt 0 ]; then
  exec ./build/cli/cathplan "$@"
fi
exec ./build/cli/cathplan plan paper-catheter --trajectory circle --out circle-plan.json --plot circle-plan.svg
