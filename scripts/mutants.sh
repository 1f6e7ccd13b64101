#!/usr/bin/env bash
# Planted bugs: does the suite catch them? Applies each mutant of scripts/mutants.txt (a
# sign, a dropped term, a factor) to a COPY of the tree, one at a time, rebuilds only the
# test programs the mutant names, runs them (each with its gtest filter and a timeout) and
# prints which test caught the mutant, or that it survived. The tree itself is never
# touched. Outside CI: a full run takes tens of minutes on 2 cores.
#
#   bash scripts/mutants.sh [--only NAME[,NAME...]] [--work DIR] [--list FILE]
#                           [--timeout SECONDS] [-j N] [--all]
#
#   --only     run these mutants only (names from the list)
#   --work     where the copy and its persistent build live (default /tmp/cathplan-mutants)
#   --list     the mutant list (default scripts/mutants.txt; its format is described there)
#   --timeout  per test program and mutant (default 300 s); a timeout counts as caught
#   -j         build jobs (default 2)
#   --all      run every listed test program of a mutant, not only up to the first failure
#
# A mutant whose search string is not found exactly once in its file (the code moved on)
# is reported "not applied" and counted neither way. Exit status: 0 when at least 90 % of
# the applied mutants were caught, 1 otherwise, 2 for bad usage or a failing baseline.
# Builds with ccache when it is there (CCACHE_BASEDIR is set to the copy, whose layout is
# the tree's, so the copy reuses the objects of an ordinary build).
set -euo pipefail
set -f  # the gtest filters in the list are not file names
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
LIST="$ROOT/scripts/mutants.txt"
WORK="${TMPDIR:-/tmp}/cathplan-mutants"
ONLY=""
TIMEOUT=300
JOBS=2
ALL=0
PY=/usr/bin/python3
[ -x "$PY" ] || PY="$(command -v python3)"

usage() { sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --only) ONLY="$2"; shift 2 ;;
    --work) WORK="$2"; shift 2 ;;
    --list) LIST="$2"; shift 2 ;;
    --timeout) TIMEOUT="$2"; shift 2 ;;
    -j) JOBS="$2"; shift 2 ;;
    --all) ALL=1; shift ;;
    -h|--help) usage ;;
    *) echo "mutants: unknown argument '$1'" >&2; usage ;;
  esac
done
[ -f "$LIST" ] || { echo "mutants: no mutant list '$LIST'" >&2; exit 2; }
case "$TIMEOUT$JOBS" in *[!0-9]*) echo "mutants: --timeout and -j take whole numbers" >&2; exit 2 ;; esac

SRC="$WORK/src"
BUILD="$SRC/build"
LOGS="$WORK/logs"
mkdir -p "$SRC" "$LOGS"

# ------------------------------------------------------------------ the mutant list
# Blocks of "key: value" lines separated by blank lines; '#' starts a comment line.
# Keys: name, file, find, replace, tests, why. Parsed into parallel arrays.
NAMES=(); FILES=(); FINDS=(); REPLACES=(); TESTS=(); WHYS=()
parse_list() {
  local line key value name="" file="" find="" replace="" tests="" why="" have_replace=0 n=0
  flush() {
    if [ -n "$name$file$find$tests" ]; then
      if [ -z "$name" ] || [ -z "$file" ] || [ -z "$find" ] || [ $have_replace -eq 0 ] || [ -z "$tests" ]; then
        echo "mutants: $LIST: the mutant block ending at line $n needs name, file, find, replace and tests" >&2
        exit 2
      fi
      NAMES+=("$name"); FILES+=("$file"); FINDS+=("$find"); REPLACES+=("$replace")
      TESTS+=("$tests"); WHYS+=("$why")
    fi
    name=""; file=""; find=""; replace=""; tests=""; why=""; have_replace=0
  }
  while IFS= read -r line || [ -n "$line" ]; do
    n=$((n + 1))
    case "$line" in
      '#'*) continue ;;
      '') flush; continue ;;
    esac
    key="${line%%:*}"
    value="${line#*:}"
    value="${value# }"
    case "$key" in
      name) name="$value" ;;
      file) file="$value" ;;
      find) find="$value" ;;
      replace) replace="$value"; have_replace=1 ;;
      tests) tests="$value" ;;
      why) why="$value" ;;
      *) echo "mutants: $LIST:$n: unknown key '$key'" >&2; exit 2 ;;
    esac
  done < "$LIST"
  flush
}
parse_list
[ ${#NAMES[@]} -gt 0 ] || { echo "mutants: $LIST lists no mutant" >&2; exit 2; }

SELECTED=()
for i in "${!NAMES[@]}"; do
  if [ -z "$ONLY" ] || [[ ",$ONLY," == *",${NAMES[$i]},"* ]]; then SELECTED+=("$i"); fi
done
[ ${#SELECTED[@]} -gt 0 ] || { echo "mutants: --only '$ONLY' matches no mutant" >&2; exit 2; }

# ------------------------------------------------------------------ the copy
# Every file git knows of (tracked, or new and not ignored), copied where its content
# differs, with a fresh time stamp so that make rebuilds what depends on it.
sync_copy() {
  local list="$WORK/files.txt" f
  (cd "$ROOT" && git ls-files -co --exclude-standard) > "$list"
  while IFS= read -r f; do
    [ -f "$ROOT/$f" ] || continue
    if ! cmp -s "$ROOT/$f" "$SRC/$f"; then
      mkdir -p "$(dirname "$SRC/$f")"
      cp "$ROOT/$f" "$SRC/$f"
    fi
  done < "$list"
  # Files the tree no longer has (outside the build).
  (cd "$SRC" && find . -path ./build -prune -o -type f -print | sed 's|^\./||') | sort > "$WORK/copy.txt"
  sort "$list" | comm -23 "$WORK/copy.txt" - | while IFS= read -r f; do rm -f "$SRC/$f"; done
}

# The pristine content of a file of the copy, back with a fresh time stamp.
restore() { cp "$ROOT/$1" "$SRC/$1"; }

# Applies mutant i: 0 when applied, 3 when its search string is not found exactly once.
apply_mutant() {
  local i="$1"
  "$PY" - "$SRC/${FILES[$i]}" "${FINDS[$i]}" "${REPLACES[$i]}" <<'PY'
import sys
path, find, replace = sys.argv[1:4]
try:
    text = open(path).read()
except OSError:
    print("no such file")
    sys.exit(3)
count = text.count(find)
if count != 1:
    print("found %d times" % count)
    sys.exit(3)
open(path, "w").write(text.replace(find, replace))
PY
}

configure() {
  local launcher=()
  if command -v ccache > /dev/null; then
    launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
    export CCACHE_BASEDIR="$SRC"
  fi
  cmake -S "$SRC" -B "$BUILD" -DCMAKE_BUILD_TYPE=Release "${launcher[@]}" > "$LOGS/configure.log" 2>&1 || {
    echo "mutants: configuring the copy failed, see $LOGS/configure.log" >&2
    exit 2
  }
}

# Test program names of a "tests:" value ("prog[:gtest filter] ...").
programs_of() {
  local spec
  for spec in $1; do echo "${spec%%:*}"; done
}

build_targets() {  # log, targets...
  local log="$1"
  shift
  cmake --build "$BUILD" -j"$JOBS" --target "$@" > "$log" 2>&1
}

find_program() {
  find "$BUILD" -maxdepth 3 -type f -name "$1" -perm -u+x -print -quit
}

# Runs one "prog[:filter]": prints the failing tests' names (or "timeout" / "crash").
# Returns 0 when everything passed.
run_spec() {
  local spec="$1" log="$2" prog filter path rc=0
  prog="${spec%%:*}"
  filter="*"
  [[ "$spec" == *:* ]] && filter="${spec#*:}"
  path="$(find_program "$prog")"
  if [ -z "$path" ]; then
    echo "no program $prog"
    return 1
  fi
  (cd "$(dirname "$path")" && timeout "$TIMEOUT" "$path" --gtest_filter="$filter" > "$log" 2>&1) || rc=$?
  [ $rc -eq 0 ] && return 0
  if [ $rc -eq 124 ]; then
    echo "timeout ($prog, ${TIMEOUT} s)"
    return 1
  fi
  # The failed tests in the order they ran, parametrised instances counted under their
  # test's name: "Suite.Test (3 cases)".
  local failed
  failed="$(sed -n 's/^\[  FAILED  \] \([A-Za-z_][A-Za-z0-9_/.]*\).*/\1/p' "$log" | awk '
    !seen[$0]++ {
      dot = index($0, "."); if (!dot) next
      n = split(substr($0, 1, dot - 1), left, "/"); split(substr($0, dot + 1), right, "/")
      base = left[n] "." right[1]
      if (!(base in count)) order[++k] = base
      count[base]++
    }
    END {
      for (i = 1; i <= k && i <= 3; i++) {
        s = order[i]; if (count[s] > 1) s = s " (" count[s] " cases)"
        out = out (i > 1 ? ", " : "") s
      }
      if (k > 3) out = out ", +" (k - 3) " more"
      print out
    }')"
  if [ -n "$failed" ]; then echo "$failed"; else echo "crash ($prog, exit $rc)"; fi
  return 1
}

# ------------------------------------------------------------------ the run
sync_copy
configure
echo "mutants: copy in $SRC, logs in $LOGS, ${#SELECTED[@]} mutants" >&2

# Baseline: every test program the selected mutants name, unmutated, must pass.
declare -A SPECS=()
targets=()
for i in "${SELECTED[@]}"; do
  for spec in ${TESTS[$i]}; do SPECS["$spec"]=1; done
  while IFS= read -r t; do targets+=("$t"); done < <(programs_of "${TESTS[$i]}")
done
mapfile -t targets < <(printf '%s\n' "${targets[@]}" | sort -u)
echo "mutants: baseline build of ${targets[*]}" >&2
build_targets "$LOGS/baseline-build.log" "${targets[@]}" || {
  echo "mutants: the unmutated copy does not build, see $LOGS/baseline-build.log" >&2
  exit 2
}
for spec in "${!SPECS[@]}"; do
  if ! out="$(run_spec "$spec" "$LOGS/baseline-$(echo "$spec" | tr -c 'A-Za-z0-9_\n' '_').log")"; then
    echo "mutants: the baseline fails ($spec: $out); fix the suite first" >&2
    exit 2
  fi
done

caught=0; survived=0; skipped=0; broken=0
RESULTS="$WORK/results.txt"
: > "$RESULTS"
row() { printf '%-30s %-13s %s\n' "$1" "$2" "$3" | tee -a "$RESULTS"; }
row "mutant" "result" "caught by / reason"
for i in "${SELECTED[@]}"; do
  name="${NAMES[$i]}"
  file="${FILES[$i]}"
  t0=$SECONDS
  if ! why_not="$(apply_mutant "$i")"; then
    skipped=$((skipped + 1))
    row "$name" "not applied" "$file: search string $why_not"
    continue
  fi
  mapfile -t progs < <(programs_of "${TESTS[$i]}" | sort -u)
  if ! build_targets "$LOGS/$name-build.log" "${progs[@]}"; then
    restore "$file"
    broken=$((broken + 1))
    row "$name" "no build" "see $LOGS/$name-build.log"
    continue
  fi
  by=""
  for spec in ${TESTS[$i]}; do
    if ! out="$(run_spec "$spec" "$LOGS/$name-$(echo "${spec%%:*}").log")"; then
      by="${by:+$by; }$out"
      [ $ALL -eq 1 ] || break
    fi
  done
  restore "$file"
  if [ -n "$by" ]; then
    caught=$((caught + 1))
    row "$name" "caught" "$by ($((SECONDS - t0)) s)"
  else
    survived=$((survived + 1))
    row "$name" "SURVIVED" "${WHYS[$i]} ($((SECONDS - t0)) s)"
  fi
done

applied=$((caught + survived))
pct=0
[ $applied -gt 0 ] && pct=$((100 * caught / applied))
{
  echo
  echo "caught $caught of $applied applied mutants ($pct %); survived $survived; not applied $skipped; did not build $broken"
} | tee -a "$RESULTS"
[ $applied -gt 0 ] && [ $((100 * caught)) -ge $((90 * applied)) ]
