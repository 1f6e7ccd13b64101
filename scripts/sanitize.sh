#!/usr/bin/env bash
# The server under ThreadSanitizer and AddressSanitizer (+ UBSan): builds the server tests
# in build-tsan/ and build-asan/ (separate from build/, Debug-like -O1 -g) and runs the
# concurrency test (8 client threads, mixed requests), the other server tests (the Track
# stream's included) and the request fuzzer's seeds (every RPC, tests/fuzz/request_corpus)
# in each.
# Not in the default CI path: a sanitizer build of the whole chain takes several minutes.
#
#   bash scripts/sanitize.sh [tsan|asan ...]     (default: both)
#
# The Debian libraries (gRPC, protobuf, Ipopt/MUMPS, SuiteSparse) are not instrumented:
# ThreadSanitizer sees the project's own code and the C++ standard library's locks, and
# cannot see inside gRPC's; tests/server/tsan.supp holds the suppressions that follow from
# that, each with its reason.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$(pwd)"
KINDS=("$@")
[ ${#KINDS[@]} -gt 0 ] || KINDS=(tsan asan)
TARGETS=(server_concurrency_tests server_e2e_tests server_bad_requests_tests server_security_tests
         server_track_tests)
JOBS="$(nproc)"

for kind in "${KINDS[@]}"; do
  case "$kind" in
    tsan) FLAGS="-fsanitize=thread -O1 -g" ;;
    asan) FLAGS="-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -O1 -g"
          export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1"
          export UBSAN_OPTIONS="print_stacktrace=1" ;;
    *) echo "sanitize: unknown kind '$kind' (tsan, asan)" >&2; exit 2 ;;
  esac
  DIR="build-$kind"
  echo "sanitize: $kind: building in $DIR" >&2
  cmake -S . -B "$DIR" -DCMAKE_BUILD_TYPE=None -DCMAKE_CXX_FLAGS="$FLAGS" \
    -DCMAKE_EXE_LINKER_FLAGS="${FLAGS%% *}" -DCATHPLAN_BUILD_BENCHMARKS=OFF >/dev/null
  cmake --build "$DIR" -j"$JOBS" --target "${TARGETS[@]}" request_fuzzer_replay >/dev/null
  if [ "$kind" = tsan ]; then
    SUPP="$DIR/tsan.supp"
    cp tests/server/tsan.supp "$SUPP"
    ldd "$DIR/server/${TARGETS[0]}" | awk '{print $1}' |
      grep -E '^lib(grpc|gpr|upb|address_sorting|re2|cares|absl_|ssl|crypto)' | sed 's/^/called_from_lib:/' >>"$SUPP"
    export TSAN_OPTIONS="suppressions=$ROOT/$SUPP halt_on_error=1 second_deadlock_stack=1"
  fi
  for t in "${TARGETS[@]}"; do
    echo "sanitize: $kind: $t" >&2
    CATHPLAN_CONCURRENCY_ROUNDS=2 "$DIR/server/$t" --gtest_brief=1
  done
  echo "sanitize: $kind: request_fuzzer_replay" >&2
  "$DIR/server/request_fuzzer_replay" tests/fuzz/request_corpus
done
echo "sanitize: no reports from ${KINDS[*]}" >&2
