#!/usr/bin/env bash
# Fuzzes the model parser and validator (tests/fuzz/model_fuzzer.cc) with libFuzzer, for a
# bounded time, under AddressSanitizer and UndefinedBehaviorSanitizer. Needs Debian's clang
# and libclang-rt-14-dev (scripts/setup.sh installs both); builds apart from the CMake
# build (which uses g++), from the sources and the system protoc:
#
#   bash scripts/fuzz.sh [--build-dir DIR] [--time SECONDS] [more libFuzzer flags ...]
#
# Defaults: build/fuzz, 20 s. New inputs go to DIR/corpus (the seeds in tests/fuzz/corpus
# stay as they are); a crash leaves its input in DIR/artifacts and exits non-zero.
# Exit 77 (a skip for CTest) when clang or libFuzzer is missing.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BUILD="$ROOT/build/fuzz"
TIME=20
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --build-dir) BUILD="$2"; shift 2 ;;
    --time) TIME="$2"; shift 2 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done

CXX="$(command -v clang++ || true)"
if [ -z "$CXX" ]; then
  echo "fuzz: clang++ not found (Debian: clang, libclang-rt-14-dev; scripts/setup.sh)" >&2
  exit 77
fi
mkdir -p "$BUILD/gen/cathplan/v1" "$BUILD/corpus" "$BUILD/artifacts"
if ! echo 'extern "C" int LLVMFuzzerTestOneInput(const char*, unsigned long) { return 0; }' |
     "$CXX" -fsanitize=fuzzer -x c++ - -o "$BUILD/probe" 2>/dev/null; then
  echo "fuzz: $CXX cannot link -fsanitize=fuzzer (Debian: libclang-rt-14-dev)" >&2
  exit 77
fi

BIN="$BUILD/model_fuzzer"
SOURCES=(model/model_io.cc model/kinematics.cc model/surface.cc model/mesh_surface.cc proto/json.cc
         tests/fuzz/model_fuzzer.cc)
stale=0
[ -x "$BIN" ] || stale=1
for f in "${SOURCES[@]}" proto/cathplan/v1/cathplan.proto model/*.h proto/json.h scripts/fuzz.sh; do
  [ "$ROOT/$f" -nt "$BIN" ] && stale=1
done
if [ $stale -eq 1 ]; then
  echo "fuzz: building $BIN" >&2
  protoc --cpp_out="$BUILD/gen" -I "$ROOT/proto" "$ROOT/proto/cathplan/v1/cathplan.proto"
  # No bundled models: the target parses what it is given.
  cat > "$BUILD/gen/bundled_models.cc" <<'CC'
#include "model/bundled_models.h"
namespace cathplan {
const std::vector<BundledModel>& BundledModels() {
  static const std::vector<BundledModel> none;
  return none;
}
}  // namespace cathplan
CC
  FLAGS=(-std=c++17 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined
         -I"$ROOT" -I"$BUILD/gen" -isystem /usr/include/eigen3 -DNDEBUG)
  "$CXX" "${FLAGS[@]}" "${SOURCES[@]/#/$ROOT/}" "$BUILD/gen/cathplan/v1/cathplan.pb.cc" \
    "$BUILD/gen/bundled_models.cc" -lprotobuf -lassimp -lpthread -o "$BIN.tmp"
  mv "$BIN.tmp" "$BIN"
fi

echo "fuzz: running for ${TIME} s" >&2
exec "$BIN" -max_total_time="$TIME" -max_len=16384 -rss_limit_mb=2048 -timeout=10 \
  -dict="$ROOT/tests/fuzz/model.dict" -artifact_prefix="$BUILD/artifacts/" \
  -print_final_stats=1 "${EXTRA[@]}" "$BUILD/corpus" "$ROOT/tests/fuzz/corpus"
