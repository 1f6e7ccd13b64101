#!/usr/bin/env bash
# Fuzzes with libFuzzer, for a bounded time, under AddressSanitizer and
# UndefinedBehaviorSanitizer. Needs Debian's clang and libclang-rt-14-dev (scripts/setup.sh
# installs both). Two targets:
#   model    the model parser and validator (tests/fuzz/model_fuzzer.cc), built apart from
#            the CMake build (which uses g++) from a few sources and the system protoc;
#   request  every request message of the service, sent to a server in the same process
#            (tests/fuzz/request_fuzzer.cc), built by a clang CMake build of the whole
#            library in DIR/cmake (CATHPLAN_FUZZERS=ON): minutes the first time.
#
#   bash scripts/fuzz.sh [--target model|request] [--build-dir DIR] [--time SECONDS] [libFuzzer flags ...]
#
# Defaults: model, build/fuzz, 20 s. New inputs go to DIR/corpus (DIR/request-corpus);
# the seeds in tests/fuzz/corpus (request_corpus) stay as they are; a crash leaves its input
# in DIR/artifacts and exits non-zero. Exit 77 (a skip for CTest) when clang or libFuzzer
# is missing.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BUILD="$ROOT/build/fuzz"
TIME=20
TARGET=model
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --target) TARGET="$2"; shift 2 ;;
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

if [ "$TARGET" = request ]; then
  FLAGS="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -O1 -g"
  echo "fuzz: building the request fuzzer in $BUILD/cmake (clang, ASan, UBSan)" >&2
  cmake -S "$ROOT" -B "$BUILD/cmake" -DCMAKE_CXX_COMPILER="$CXX" -DCMAKE_BUILD_TYPE=None \
    -DCMAKE_CXX_FLAGS="$FLAGS" -DCMAKE_EXE_LINKER_FLAGS="-fsanitize=address,undefined" \
    -DCATHPLAN_FUZZERS=ON -DCATHPLAN_BUILD_TESTS=OFF -DCATHPLAN_BUILD_BENCHMARKS=OFF >/dev/null
  cmake --build "$BUILD/cmake" -j"$(nproc)" --target request_fuzzer >&2
  mkdir -p "$BUILD/request-corpus"
  echo "fuzz: running the request fuzzer for ${TIME} s" >&2
  # Leaks: gRPC keeps process-wide state that LeakSanitizer reports at exit.
  export ASAN_OPTIONS="detect_leaks=0${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
  exec "$BUILD/cmake/server/request_fuzzer" -max_total_time="$TIME" -max_len=4096 -rss_limit_mb=4096 -timeout=20 \
    -artifact_prefix="$BUILD/artifacts/" -print_final_stats=1 "${EXTRA[@]}" "$BUILD/request-corpus" \
    "$ROOT/tests/fuzz/request_corpus"
elif [ "$TARGET" != model ]; then
  echo "fuzz: unknown --target $TARGET (model, request)" >&2
  exit 2
fi

BIN="$BUILD/model_fuzzer"
SOURCES=(model/model_io.cc model/kinematics.cc model/surface.cc model/mesh_surface.cc model/posed_surface.cc proto/json.cc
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
  # One object a source, compiled in parallel (mesh_surface.cc, with CGAL, under ASan is
  # the slow one), then linked.
  mkdir -p "$BUILD/obj"
  objects=()
  pids=()
  for src in "${SOURCES[@]/#/$ROOT/}" "$BUILD/gen/cathplan/v1/cathplan.pb.cc" "$BUILD/gen/bundled_models.cc"; do
    obj="$BUILD/obj/$(basename "$src" .cc).o"
    objects+=("$obj")
    "$CXX" "${FLAGS[@]}" -c "$src" -o "$obj" &
    pids+=($!)
    # At most as many compilers as cores.
    while [ "$(jobs -rp | wc -l)" -ge "$(nproc)" ]; do sleep 0.2; done
  done
  for pid in "${pids[@]}"; do wait "$pid"; done
  "$CXX" "${FLAGS[@]}" "${objects[@]}" -lprotobuf -lassimp -lpthread -o "$BIN.tmp"
  mv "$BIN.tmp" "$BIN"
fi

echo "fuzz: running for ${TIME} s" >&2
exec "$BIN" -max_total_time="$TIME" -max_len=16384 -rss_limit_mb=2048 -timeout=10 \
  -dict="$ROOT/tests/fuzz/model.dict" -artifact_prefix="$BUILD/artifacts/" \
  -print_final_stats=1 "${EXTRA[@]}" "$BUILD/corpus" "$ROOT/tests/fuzz/corpus"
