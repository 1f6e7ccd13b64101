#!/bin/bash
# The tracking experiment of README § Closed-loop tracking (issue #13): on the paper's three
# paths, the true tip's rms and max path error for open loop on the nominal model, open loop
# on a model calibrated from COUNT observations simulated on the plant, closed loop on the
# nominal and closed loop on the calibrated model. Prints a Markdown table.
#
#   scripts/track_experiment.sh [OUT_DIR]      (env: CATHPLAN, NOMINAL, PLANT_ARGS, COUNT,
#                                               FIT, NOISE, TRACK_ARGS)
# PLANT_ARGS are scripts/track_plant.py's (default: the issue's plant: rest deflection, the
# plane 2 mm off and 3 deg tilted, stiffness -15 %, mu_s 0.3, mu_k 0.2). TRACK_ARGS go to
# every `cathplan track` (README: --task-space --settle ... for the settled runs; --settle is
# the settle on measurements, --settle-oracle the plant's own plan).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=/usr/bin/python3
CATHPLAN=${CATHPLAN:-build/cli/cathplan}
NOMINAL=${NOMINAL:-models/paper-catheter.json}
COUNT=${COUNT:-30}
FIT=${FIT:-rest-curvature,surface,stiffness}
NOISE=${NOISE:-2e-4}
OUT=${1:-build/track_experiment}
mkdir -p "$OUT"
# shellcheck disable=SC2086
$PY scripts/track_plant.py "$NOMINAL" "$OUT/true.json" ${PLANT_ARGS:-}

# Observations on the plant: the D-optimal currents of the nominal model, each equilibrium
# from the previous one (friction acts: --previous), the tip plus Gaussian noise (seed 1).
"$CATHPLAN" design-experiment "$NOMINAL" --fit "$FIT" --count "$COUNT" --out "$OUT/obs_plan.csv" 2>/dev/null
$PY - "$CATHPLAN" "$OUT" "$NOISE" <<'PYEOF'
import csv, json, random, subprocess, sys
cathplan, out, noise = sys.argv[1], sys.argv[2], float(sys.argv[3])
rows = [r for r in csv.reader(open(out + "/obs_plan.csv")) if r and not r[0].startswith("u")]
rng = random.Random(1)
prev = None
with open(out + "/obs.csv", "w") as f:
    m = len(rows[0])
    f.write(",".join(["u%d" % (i + 1) for i in range(m)] + ["x", "y", "z"]) + "\n")
    for r in rows:
        cmd = [cathplan, "equilibrium", out + "/true.json", "--currents", ",".join(r)]
        if prev:
            cmd += ["--previous", prev]
        eq = subprocess.run(cmd, capture_output=True, text=True)
        if eq.returncode != 0:
            continue  # an observation the plant cannot reach: left out
        open(out + "/prev.json", "w").write(eq.stdout)
        prev = out + "/prev.json"
        tip = json.loads(eq.stdout)["tip"]
        f.write(",".join(r + ["%.9g" % (t + rng.gauss(0.0, noise)) for t in tip]) + "\n")
PYEOF
"$CATHPLAN" calibrate "$NOMINAL" --observations "$OUT/obs.csv" --fit "$FIT" --noise "$NOISE" \
  --out "$OUT/calibrated.json" --report "$OUT/calibration_report.json" 2>/dev/null || true

for path in circle rectangle rhomboid; do
  for model in nominal calibrated; do
    file=$NOMINAL
    [ "$model" = calibrated ] && file=$OUT/calibrated.json
    for loop in open closed; do
      flag=""
      [ "$loop" = open ] && flag=--open-loop
      # shellcheck disable=SC2086
      "$CATHPLAN" track "$file" --plant "$OUT/true.json" --trajectory "$path" --noise "$NOISE" --delay 1 $flag \
        ${TRACK_ARGS:-} --out "$OUT/$path-$model-$loop.json" 2>/dev/null || true
    done
  done
done
$PY - "$OUT" <<'PYEOF'
import json, sys
out = sys.argv[1]
STALL_MM = 4.0  # two plan steps
def cell(path, model, loop):
    try:
        r = json.load(open("%s/%s-%s-%s.json" % (out, path, model, loop)))
    except (OSError, ValueError):
        return "(no run)"
    s = "%.3f / %.3f" % (1e3 * r.get("rms_error", 0.0), 1e3 * r.get("max_error", 0.0))
    if r.get("status", "STATUS_OK") != "STATUS_OK":
        msg = r.get("message", "")
        if msg.startswith("the nominal plan"):
            return "the plan fails"
        if msg.startswith("the settle"):
            if "free equilibrium" in msg:
                return "settle: no stable free shape, step %d" % (len(r.get("steps", [])) - 1)
            for phase in ("hover", "descend", "position"):
                if "phase " + phase in msg or "(" + phase + ")" in msg:
                    return "settle: stuck in %s" % phase
            return "settle fails, step %d" % (len(r.get("steps", [])) - 1)
        what = "lifts" if "left the surface" in msg else "snaps" if "snapped" in msg else r["status"].replace("STATUS_", "")
        return "%s, step %d" % (what, len(r.get("steps", [])) - 1)
    # The path error does not see a tip that stays on the path without moving along it
    # (a closed path ends where it starts): the largest distance from the plan's point.
    def d(st):
        a, b = st.get("true_surface", {}), st.get("desired", {})
        return 1e3 * ((a.get("y1", 0) - b.get("y1", 0)) ** 2 + (a.get("y2", 0) - b.get("y2", 0)) ** 2) ** 0.5
    gap = max(d(st) for st in r["steps"][max(0, r.get("first_path_step", 0)):])
    if gap > STALL_MM:
        s = "stalled (%s, %.1f mm behind the plan's point)" % (s, gap)
    return s
print("| path | open, nominal | open, calibrated | closed, nominal | closed, calibrated |")
print("|---|---|---|---|---|")
for path in ("circle", "rectangle", "rhomboid"):
    print("| %s | %s |" % (path, " | ".join(cell(path, m, l) for m, l in
          (("nominal", "open"), ("calibrated", "open"), ("nominal", "closed"), ("calibrated", "closed")))))
print("\n(true tip rms / max path error, mm; a run that stopped: its status and step; stalled: the tip")
print("fell more than 4 mm, two plan steps, behind the plan's point)")
PYEOF
