#!/usr/bin/env bash
# The command line end to end (interfaces.md § Command line): results, exit codes
# (0 OK, 1 a result that is not OK, 2 bad input) and messages that name the problem.
#
#   bash tests/cli/cli_test.sh path/to/cathplan
set -u

if [ $# -lt 1 ] || [ ! -x "$1" ]; then
  echo "usage: $0 path/to/cathplan" >&2
  exit 2
fi
CATHPLAN=$1
PY=/usr/bin/python3
SRC_DIR="$(cd "$(dirname "$0")/../.." && pwd)"
MODEL_JSON="$SRC_DIR/models/paper-catheter.json"

TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

PASSED=0
FAILED=0
OUT=$TMP/stdout
ERR=$TMP/stderr
RC=0

pass() { PASSED=$((PASSED + 1)); echo "ok   $1"; }
fail() {
  FAILED=$((FAILED + 1))
  echo "FAIL $1: $2"
  echo "     command: cathplan ${LAST_ARGS}"
  echo "     exit status: $RC"
  echo "     stderr: $(head -c 600 "$ERR")"
}

# run ARGS...: runs cathplan, keeps stdout, stderr and the exit status.
run() {
  LAST_ARGS="$*"
  "$CATHPLAN" "$@" >"$OUT" 2>"$ERR" </dev/null
  RC=$?
}

# expect_ok NAME PYTHON_CHECK: exit 0 and the stdout JSON passes the check (d = the document).
expect_ok() {
  local name=$1 check=$2
  if [ "$RC" -ne 0 ]; then
    fail "$name" "expected exit 0"
    return
  fi
  local why
  if why=$("$PY" -c "
import json, math, sys
d = json.load(sys.stdin)
$check
" <"$OUT" 2>&1); then
    pass "$name"
  else
    fail "$name" "stdout check failed: $(echo "$why" | tail -n 3) -- stdout: $(head -c 300 "$OUT")"
  fi
}

# expect_bad_input NAME [TEXT...]: exit 2, a non-empty stderr containing every TEXT.
expect_bad_input() {
  local name=$1
  shift
  if [ "$RC" -ne 2 ]; then
    fail "$name" "expected exit 2 (bad input)"
    return
  fi
  if [ ! -s "$ERR" ]; then
    fail "$name" "expected a message on stderr"
    return
  fi
  local text
  for text in "$@"; do
    if ! grep -qF -- "$text" "$ERR"; then
      fail "$name" "stderr does not mention '$text'"
      return
    fi
  done
  pass "$name"
}

# A model file derived from the bundled model: mutate MODEL.json with a Python statement on m.
derive_model() {
  local out=$1 statement=$2
  "$PY" -c "
import json, sys
m = json.load(open(sys.argv[1]))
$statement
json.dump(m, open(sys.argv[2], 'w'), indent=1)
" "$MODEL_JSON" "$out"
}

if [ ! -f "$MODEL_JSON" ]; then
  echo "FAIL setup: no bundled model at $MODEL_JSON"
  echo "0 passed, 1 failed"
  exit 1
fi

# --- Results -----------------------------------------------------------------------------

run equilibrium paper-catheter
expect_ok "equilibrium paper-catheter: every field, STATUS_OK, 27 theta" '
fields = ["status", "message", "theta", "tip", "surface_coords", "in_contact", "contact_force",
          "energy", "stable", "kkt_residual", "iterations", "solve_seconds", "solver"]
missing = [f for f in fields if f not in d]
assert not missing, "missing fields: %s" % missing
assert d["status"] == "STATUS_OK", d["status"]
assert isinstance(d["theta"], list) and len(d["theta"]) == 27, len(d["theta"])
assert all(isinstance(x, (int, float)) and math.isfinite(x) for x in d["theta"])
assert len(d["tip"]) == 3 and len(d["surface_coords"]) == 2
assert d["in_contact"] is False and d["stable"] is True
assert d["contact_force"] == 0
'
cp "$OUT" "$TMP/previous.json"

run equilibrium paper-catheter --currents=-0.036,0.133,0.017,0.036,-0.149,-0.050
expect_ok "equilibrium --currents=-0.036,0.133,0.017,0.036,-0.149,-0.050: in contact, contact_force > 0" '
assert d["status"] == "STATUS_OK", d["status"]
assert d["in_contact"] is True, d["in_contact"]
assert d["contact_force"] > 0, d["contact_force"]
'

run equilibrium paper-catheter --currents=-0.1,0.2,0,0,0,0
expect_ok "equilibrium --currents=-0.1,... (a list starting with a minus sign)" '
assert d["status"] == "STATUS_OK", d["status"]
assert len(d["theta"]) == 27
'

run equilibrium paper-catheter --solver ipopt
expect_ok "equilibrium --solver ipopt: SOLVER_IPOPT" '
assert d["status"] == "STATUS_OK", d["status"]
assert d["solver"] == "SOLVER_IPOPT", d["solver"]
'

run equilibrium paper-catheter --solver nlopt
expect_ok "equilibrium --solver nlopt: SOLVER_NLOPT" '
assert d["status"] == "STATUS_OK", d["status"]
assert d["solver"] == "SOLVER_NLOPT", d["solver"]
'

run equilibrium "$MODEL_JSON"
expect_ok "equilibrium MODEL.json (a file path)" '
assert d["status"] == "STATUS_OK", d["status"]
assert len(d["theta"]) == 27
'

run equilibrium paper-catheter --start "$TMP/previous.json"
expect_ok "equilibrium --start PREVIOUS_OUTPUT.json" '
assert d["status"] == "STATUS_OK", d["status"]
assert len(d["theta"]) == 27
'

"$PY" -c "import json; json.dump([0.0] * 27, open('$TMP/start_list.json', 'w'))"
run equilibrium paper-catheter --start "$TMP/start_list.json"
expect_ok "equilibrium --start LIST.json (a bare list of 27 numbers)" '
assert d["status"] == "STATUS_OK", d["status"]
'

# --- Bad input: exit 2 with a message naming the problem ----------------------------------

"$PY" -c "
import json
d = json.load(open('$TMP/previous.json'))
d['theta'] = d['theta'][:26]
json.dump(d, open('$TMP/start_short.json', 'w'))
"
run equilibrium paper-catheter --start "$TMP/start_short.json"
expect_bad_input "--start with 26 theta values" "--start" "27"

echo '[0, 0, 0]' >"$TMP/start_three.json"
run equilibrium paper-catheter --start "$TMP/start_three.json"
expect_bad_input "--start with a list of 3 numbers" "--start"

run equilibrium paper-catheter --start "$TMP/no-such-start.json"
expect_bad_input "--start with a missing file" "no-such-start.json"

run equilibrium "$TMP/no-such-model.json"
expect_bad_input "missing model file" "$TMP/no-such-model.json"

: >"$TMP/empty.json"
run equilibrium "$TMP/empty.json"
expect_bad_input "empty model file" "$TMP/empty.json" "empty"

echo 'this is not json {' >"$TMP/garbage.json"
run equilibrium "$TMP/garbage.json"
expect_bad_input "non-JSON model file" "$TMP/garbage.json"

derive_model "$TMP/unknown_field.json" 'm["nmae"] = "x"'
run equilibrium "$TMP/unknown_field.json"
expect_bad_input "model file with an unknown field" "$TMP/unknown_field.json" "nmae"

derive_model "$TMP/negative_link.json" 'm["links"][1]["length"] = -0.01'
run equilibrium "$TMP/negative_link.json"
expect_bad_input "model with a negative link length" "links[1].length"

derive_model "$TMP/nan_link.json" 'm["links"][2]["length"] = "NaN"'
run equilibrium "$TMP/nan_link.json"
expect_bad_input "model with a link length of \"NaN\"" "links[2].length"

derive_model "$TMP/reflection.json" 'm["base"]["rotation"] = [1, 0, 0, 0, 1, 0, 0, 0, -1]'
run equilibrium "$TMP/reflection.json"
expect_bad_input "model with a reflected base rotation" "base.rotation"

run equilibrium paper-catheter --currents=1,2
expect_bad_input "--currents=1,2 (wrong count)" "--currents"

run equilibrium paper-catheter --currents=0,0,0,0,0,0,0
expect_bad_input "--currents with 7 numbers" "--currents"

run equilibrium paper-catheter --currents=nan,0,0,0,0,0
expect_bad_input "--currents=nan,0,0,0,0,0" "--currents"

run equilibrium paper-catheter --currents=inf,0,0,0,0,0
expect_bad_input "--currents=inf,0,0,0,0,0" "--currents"

run equilibrium paper-catheter --currents=abc
expect_bad_input "--currents=abc" "--currents"

run equilibrium paper-catheter --solver foo
expect_bad_input "--solver foo" "foo"

# --- Friction: replay and --previous (contact.md § Friction) ---------------------------------
run plan paper-catheter --trajectory rectangle --out "$TMP/plan.json"
run replay paper-catheter "$TMP/plan.json"
expect_ok "replay of a frictionless plan reproduces its tips" "
assert d['status'] == 'STATUS_OK', d['status']
assert d['max_error'] <= 1e-6, d['max_error']
assert len(d['steps']) == len(json.load(open('$TMP/plan.json'))['steps'])"

derive_model "$TMP/friction.json" "m['surface']['friction'] = {'static': 0.3, 'kinetic': 0.2}"
run replay "$TMP/friction.json" "$TMP/plan.json" --csv "$TMP/replay.csv"
expect_ok "replay with friction drifts and reports the contacts" "
assert d['status'] == 'STATUS_OK', d['status']
assert d['max_error'] > 1e-4, d['max_error']
c = [s['contacts'][0] for s in d['steps'] if s['contacts']]
assert any(x['sticking'] for x in c) and any(not x['sticking'] for x in c)
assert all(x['ratio'] <= 0.3 * (1 + 1e-9) for x in c)
assert 'slip_margin' in open('$TMP/replay.csv').readline()"

run equilibrium "$TMP/friction.json" --currents 0.05,-0.05,0,0.05,-0.05,0.02
cp "$OUT" "$TMP/eq.json"
expect_ok "one equilibrium from nothing is frictionless and says so" "
assert not d['frictional'] and 'frictionless' in d['message'], d['message']"
run equilibrium "$TMP/friction.json" --currents 0.05,-0.048,0,0.05,-0.05,0.02 --previous "$TMP/eq.json"
expect_ok "--previous continues the contact state: friction acts" "
assert d['frictional'] and d['contacts'][0]['ratio'] > 0"

# --- Contact stability: stabilize (README § Contact stability) -----------------------------
run stabilize "$TMP/friction.json" --currents=0.05,-0.048,0,0.05,-0.05,0.02 --previous "$TMP/eq.json" \
    --max-current 0.3 --flow-direction=1,0,0 --flow-diameter 0.003
expect_ok "stabilize lowers the held ratio, the tip stays; the survivable flow" "
assert d['status'] == 'STATUS_OK', d['message']
assert d['start_ratio'] > 0 and d['ratio'] < 0.1 * d['start_ratio'], (d['start_ratio'], d['ratio'])
assert d['tip_displacement'] < 1e-4 and d['sticking']
assert max(abs(u) for u in d['currents']) <= 0.3
assert d['flow']['start_speed'] > 0 and d['flow']['start_limit'] in ('slip', 'lift-off'), d['flow']"
run stabilize "$TMP/friction.json" --currents=0.05,-0.05 --flow-direction=0,0,0
expect_bad_input "stabilize with bad flags" "--currents"
run stabilize "$TMP/friction.json" --currents=0.05,-0.05,0,0.05,-0.05,0.02 --flow-direction=1,0,0
expect_bad_input "stabilize: a flow needs a diameter" "--flow-diameter"
run stabilize "$TMP/friction.json" --currents=0.05,-0.05,0,0.05,-0.05,0.02 --max-current 0.01
expect_bad_input "stabilize: start currents beyond the limit" "max_current"

echo '{"theta": [1, 2]}' >"$TMP/bad_eq.json"
run equilibrium "$TMP/friction.json" --previous "$TMP/bad_eq.json"
expect_bad_input "--previous with the wrong theta" "--previous" "previous.theta"
echo '{"steps": []}' >"$TMP/empty_plan.json"
run replay paper-catheter "$TMP/empty_plan.json"
expect_bad_input "replay of an empty plan" "plan.steps"
run replay paper-catheter "$TMP/no_such_plan.json"
expect_bad_input "replay of a missing file" "no_such_plan.json"

run frobnicate paper-catheter
expect_bad_input "unknown subcommand" "frobnicate"

run
expect_bad_input "no subcommand" "subcommand"

run equilibrium
expect_bad_input "equilibrium without a model" "model"

run equilibrium paper-catheter --no-such-flag
expect_bad_input "unknown flag" "--no-such-flag"


# --- Calibration (calibration.md) ----------------------------------------------------------
# A true catheter (plane 1 mm off, bending stiffness 15 % low) observed with 0.1 mm noise
# at a designed sequence of currents, each from the previous equilibrium; the fit recovers it.
run design-experiment paper-catheter --fit rest-curvature,surface,stiffness --count 24 --out "$TMP/plan.csv"
if [ "$RC" -eq 0 ] && [ "$(wc -l <"$TMP/plan.csv")" -eq 25 ]; then pass "design-experiment writes 24 current vectors"; else fail "design-experiment" "exit $RC, $(wc -l <"$TMP/plan.csv") lines"; fi
derive_model "$TMP/true.json" "
pl = m['surface']['plane']
pl['point'] = [p + 0.001 * n for p, n in zip(pl['point'], pl['normal'])]
for j in m['joints']: j['stiffness'] = [0.85 * j['stiffness'][0], 0.85 * j['stiffness'][1], j['stiffness'][2]]"
{
  echo "u1,u2,u3,u4,u5,u6,x,y,z"
  prev=""
  tail -n +2 "$TMP/plan.csv" | while IFS= read -r u; do
    if [ -n "$prev" ]; then "$CATHPLAN" equilibrium "$TMP/true.json" "--currents=$u" --start "$TMP/prev.json" >"$TMP/eq.json"
    else "$CATHPLAN" equilibrium "$TMP/true.json" "--currents=$u" >"$TMP/eq.json"; fi
    cp "$TMP/eq.json" "$TMP/prev.json"; prev=1
    "$PY" -c "
import json, random, sys
random.seed(sys.argv[2])
t = json.load(open(sys.argv[1]))['tip']
print(sys.argv[3] + ',' + ','.join(repr(x + random.gauss(0, 1e-4)) for x in t))" "$TMP/eq.json" "$u" "$u"
  done
} >"$TMP/obs.csv"
run calibrate paper-catheter --observations "$TMP/obs.csv" --fit rest-curvature,surface,stiffness --out "$TMP/fitted.json" --report "$TMP/report.json"
cp "$TMP/report.json" "$OUT" 2>/dev/null
expect_ok "calibrate recovers a plane 1 mm off and stiffness 15 % low" "
p = {q['name']: q for q in d['parameters']}
b = p['stiffness.bending']; o = p['surface.offset']
assert d['rms_after'] < 1.5e-4 and d['rms_before'] > 3 * d['rms_after'], (d['rms_before'], d['rms_after'])
assert abs(b['value'] - 0.85) < 3 * b['standard_error'], b
assert abs(o['value'] - 0.001) < 3 * o['standard_error'], o
assert d['observations'] == 24"
run calibrate paper-catheter --observations "$TMP/obs.csv" --fit surface --out "$TMP/fitted2.json" --plot "$TMP/res.svg"
if [ "$RC" -eq 0 ] && grep -q "<svg" "$TMP/res.svg" && grep -q "fitted model" "$TMP/res.svg"; then pass "calibrate --plot draws the residuals"; else fail "calibrate --plot" "exit $RC or no SVG"; fi
run equilibrium "$TMP/fitted.json" --currents=0.05,-0.05,0,0.05,-0.05,0.02
expect_ok "the fitted model is a complete model file" "assert d['status'] == 'STATUS_OK'"
run calibrate paper-catheter --observations "$TMP/obs.csv" --fit stifness
expect_bad_input "calibrate: unknown group" "unknown group 'stifness'"
printf 'u1,u2,u3,u4,u5,u6,x,y,z\n0,0,0,0,0,0,0.1,0.2\n' >"$TMP/short.csv"
run calibrate paper-catheter --observations "$TMP/short.csv"
expect_bad_input "calibrate: a line with the wrong count" "short.csv:2" "6 currents"
head -3 "$TMP/obs.csv" >"$TMP/few.csv"
run calibrate paper-catheter --observations "$TMP/few.csv" --fit rest-curvature,surface,stiffness
expect_bad_input "calibrate: too few observations" "too few observations"
run calibrate paper-catheter --observations "$TMP/obs.csv" --noise -1
expect_bad_input "calibrate: negative noise" "--noise"
run design-experiment paper-catheter --fit surface --count 0
expect_bad_input "design-experiment: count 0" "--count"
run track paper-catheter --trajectory circle
expect_bad_input "track without --plant" "--plant"

run track paper-catheter --plant paper-catheter
expect_bad_input "track without a path" "--trajectory"

run track paper-catheter --plant paper-catheter --trajectory circle --gain 7
expect_bad_input "track --gain 7" "gain"

run track paper-catheter --plant paper-catheter --trajectory circle --noise -1
expect_bad_input "track --noise -1" "noise"

run track paper-catheter --plant no-such-model.json --trajectory circle
expect_bad_input "track --plant missing" "no-such-model"

run track paper-catheter --plant paper-catheter --trajectory circle --settle
expect_bad_input "track --settle without --task-space" "--settle needs --task-space"

run track paper-catheter --plant paper-catheter --trajectory circle --task-space --horizon 5
expect_bad_input "track --task-space --horizon 5" "horizon must be 0"

run track paper-catheter --plant paper-catheter --trajectory circle --task-space --settle --settle-iterations -1
expect_bad_input "track --settle-iterations -1" "--settle-iterations"
run track paper-catheter --plant paper-catheter --trajectory circle --task-space --settle --settle-height -1
expect_bad_input "track --settle-height -1" "settle_height must be"
run track paper-catheter --plant paper-catheter --trajectory circle --task-space --stick-share 2
expect_bad_input "track --stick-share 2" "stick_share must lie"

run track paper-catheter --plant paper-catheter --trajectory circle --along-share 2
expect_bad_input "track --along-share 2" "along_share"

# track end to end: the plant shifted rigidly by (1.2, -0.7, 0) mm; RUN.json and the CSV
# hold every step; the closed loop's true rms error is under a third of the open loop's.
$PY - "$MODEL_JSON" "$TMP/shifted.json" <<'PYEOF'
import json, sys
m = json.load(open(sys.argv[1]))
t = [0.0012, -0.0007, 0.0]
m["base"]["position"] = [m["base"]["position"][i] + t[i] for i in range(3)]
p = m["surface"]["plane"]
p["point"] = [p["point"][i] + t[i] for i in range(3)]
json.dump(m, open(sys.argv[2], "w"))
PYEOF
run track paper-catheter --plant "$TMP/shifted.json" --trajectory circle --out "$TMP/closed.json" --csv "$TMP/closed.csv"
closed_rc=$RC
run track paper-catheter --plant "$TMP/shifted.json" --trajectory circle --open-loop --out "$TMP/open.json"
if [ "$closed_rc" -eq 0 ] && [ "$RC" -eq 0 ] && $PY - "$TMP/closed.json" "$TMP/open.json" "$TMP/closed.csv" <<'PYEOF'
import json, sys
c, o = json.load(open(sys.argv[1])), json.load(open(sys.argv[2]))
rows = open(sys.argv[3]).read().strip().split("\n")
assert c["status"] == "STATUS_OK" and len(c["steps"]) == len(rows) - 1, (c["status"], len(rows))
assert all(len(s["measured_tip"]) == 3 and len(s["currents"]) == 6 for s in c["steps"])
assert 3 * c["rms_error"] < o["rms_error"], (c["rms_error"], o["rms_error"])
PYEOF
then pass "track closed vs open loop"; else fail "track closed vs open loop" "RUN.json, CSV or errors wrong"; fi

echo "$PASSED passed, $FAILED failed"
[ "$FAILED" -eq 0 ]
