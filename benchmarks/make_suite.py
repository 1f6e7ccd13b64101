#!/usr/bin/python3
"""Writes the bundled benchmark suite, benchmarks/suite/*.json.

    /usr/bin/python3 benchmarks/make_suite.py      # (re)writes benchmarks/suite/

Every file is an EquilibriumRequest in proto3 JSON (proto/cathplan/v1/cathplan.proto) with
its model inline, solved from the straight catheter (no start_theta). The file name is the
problem's name. Units are SI.

  paper-free-space        the paper catheter without its plane (free space)
  paper-above-plane       the paper catheter beside its plane, not touching it
  paper-contact           the tip pressed on the plane (3 mN)
  paper-contact-mixed     mixed currents, lightly in contact (0.8 mN)
  paper-contact-saddle    pushed straight onto the plane: a saddle, UNSTABLE for every backend
  rod-gravity             a horizontal cantilever under its own weight, q L^3 / EI = 5
  rod-large-deflection-5  uniform rod, dead perpendicular tip force P L^2 / EI = 5
  rod-large-deflection-10                                          P L^2 / EI = 10
  column-near-buckling    a column under 0.95 of its Euler load, pushed sideways onto a plane
  rod-rest-curvature      a precurved rod (rest rotations, 90 deg in all) meeting a plane
  two-coil-set-free-space the authors' two-coil-set catheter (their parameter file, as
                          models/derive_paper_catheter.py reads it) cut finer, n = 16,
                          hanging from a vertical clamp with the 3 T field across it, as in
                          their set-up; no surface; the tip bent 51 deg from the vertical
  two-coil-set-free-space-63deg   the same, bent further (63 deg)
  ramp-30-contact         the same catheter over a ramp tilted 30 deg from the horizontal,
                          its tip pressed onto it (5.8 mN)
  ramp-30-free            the same ramp, the catheter bent 24 deg away from it (the
                          constraint inactive, 21 mm off)
  uniform-rod-n<N>        the scaling series, N = 9 ... 1000: tip force P L^2 / EI = 2

The scaling series' models are named "uniform-rod-<N>": the harness fits growth exponents
over the problems whose model name starts with "uniform-rod" (benchmarks/harness/harness.h).
The rods are those of tests/fixtures.h UniformRodProto: length L = 0.1 m along +z, n joints
at the centres of n equal segments (end links L/2n, inner L/n), k = EI/(L/n), GJ/(L/n).
"""
import json
import math
import os
import re
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SUITE = os.path.join(HERE, "suite")

L = 0.1      # m
EI = 2e-5    # N m^2
GJ = 1.5e-5  # N m^2
IDENTITY = [1, 0, 0, 0, 1, 0, 0, 0, 1]
SERIES = [9, 25, 50, 100, 200, 500, 1000]


def uniform_rod(n, name, length=L, ei=EI, gj=GJ, rotation=IDENTITY):
    seg = length / n
    return {
        "name": name,
        "base": {"position": [0, 0, 0], "rotation": list(rotation)},
        "links": [{"length": 0.5 * seg if j in (0, n) else seg} for j in range(n + 1)],
        "joints": [{"stiffness": [ei / seg, ei / seg, gj / seg]} for _ in range(n)],
    }


def tip_force(model, force):
    n = len(model["joints"])
    model["forces"] = [{"link": n, "distance": model["links"][n]["length"], "force": force}]
    return model


def request(model, currents=None):
    r = {"model": model}
    if currents:
        r["currents"] = currents
    return r


def paper():
    with open(os.path.join(ROOT, "models", "paper-catheter.json")) as f:
        return json.load(f)


def derived_catheter(**settings):
    """models/derive_paper_catheter.py's catheter with its CATHPLAN_* settings."""
    env = dict(os.environ)
    env.update({"CATHPLAN_" + k.upper(): str(v) for k, v in settings.items()})
    out = subprocess.run([sys.executable, os.path.join(ROOT, "models", "derive_paper_catheter.py")],
                         env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def two_coil_set():
    """The two-coil-set catheter hanging straight down from the origin (n = 16), the field
    across it (world y, as the authors' parameter file has it: [0, 3, 0] T in the base
    frame), gravity along it; no surface."""
    m = derived_catheter(tilt_deg=0, field="across", subdivide=2)
    m["name"] = "two-coil-set"
    del m["surface"]
    return m


def problems():
    out = {}

    # The currents were chosen for models/paper-catheter.json as of this suite (clamp tilted
    # 40 deg, field along the clamp, plane 90 mm down); RESULTS.md shows the outcome of each.
    free = paper()
    free["name"] = "paper-catheter-free-space"
    del free["surface"]
    out["paper-free-space"] = request(free, [0.05, 0.02, 0, 0.05, 0.02, 0])
    out["paper-above-plane"] = request(paper(), [0.05, 0.02, 0, 0.05, 0.02, 0])
    out["paper-contact"] = request(paper(), [0.1, -0.3, 0.1, 0.1, -0.3, 0.1])
    out["paper-contact-mixed"] = request(paper(), [0.05, -0.05, 0, 0.05, -0.05, 0.02])
    # Pushed straight down onto the plane: a stationary point that is a saddle (UNSTABLE).
    out["paper-contact-saddle"] = request(paper(), [0, -0.1, 0, 0, -0.1, 0])

    # Horizontal cantilever (base z axis along world +x) sagging under its weight:
    # q L^3 / EI = 5 with q = M g / L the weight per length.
    n = 20
    g = 9.81
    ry90 = [0, 0, 1, 0, 1, 0, -1, 0, 0]
    rod = uniform_rod(n, "rod-gravity", rotation=ry90)
    total_mass = 5 * EI / (g * L * L)
    for link in rod["links"]:
        link["mass"] = total_mass * link["length"] / L
    rod["gravity"] = [0, 0, -g]
    out["rod-gravity"] = request(rod)

    for load in (5, 10):
        rod = tip_force(uniform_rod(50, "rod-tip-load-%d" % load), [load * EI / L**2, 0, 0])
        out["rod-large-deflection-%d" % load] = request(rod)

    # tests/solver/contact_test.cc PressedColumn, but with the plane 5 mm beside the column so
    # that the lateral force must bend it there: the out-of-plane mode is within 5% of
    # buckling (the Euler load of the clamped-free column, pi^2 EI / 4 L^2).
    n = 20
    euler = math.pi**2 * EI / (4 * L * L)
    col = tip_force(uniform_rod(n, "column-near-buckling"), [0.002, 0, -0.95 * euler])
    col["surface"] = {"plane": {"point": [0.005, 0, 0], "normal": [-1, 0, 0], "axis": [0, 0, 1]}}
    out["column-near-buckling"] = request(col)

    # A precurved rod: 90 degrees of rest bending (about y, towards +x) with some twist and
    # out-of-plane rest, meeting the plane x = 30 mm; gravity along -z (its length).
    n = 30
    rod = uniform_rod(n, "rod-rest-curvature")
    a = 0.5 * math.pi / n
    for joint in rod["joints"]:
        joint["rest"] = [0.15 * a, a, 0.1 * a]
    for link in rod["links"]:
        link["mass"] = 1e-3 * link["length"] / L
    rod["gravity"] = [0, 0, -9.81]
    rod["surface"] = {"plane": {"point": [0.03, 0, 0], "normal": [-1, 0, 0], "axis": [0, 0, 1]}}
    out["rod-rest-curvature"] = request(rod)

    # The authors' two-coil-set catheter in free space: both coil sets driven, radial and
    # axial coils mixed, its tip bent 51 deg out of the vertical; and further, 63 deg.
    out["two-coil-set-free-space"] = request(two_coil_set(), [0.03, -0.02, 0.08, -0.02, 0.03, 0.06])
    out["two-coil-set-free-space-63deg"] = request(two_coil_set(), [0.05, -0.03, 0.1, -0.03, 0.05, 0.08])

    # A ramp 30 deg from the horizontal under the hanging catheter: its normal leans
    # towards world +y, and it passes 2 mm below the straight tip (104 mm down). Negative
    # axial currents swing the tip towards -y, onto the ramp; positive ones away from it.
    ramp = two_coil_set()
    ramp["name"] = "two-coil-set-ramp-30"
    slope = math.radians(30)
    ramp["surface"] = {"plane": {"point": [0, 0, -0.106], "normal": [0, math.sin(slope), math.cos(slope)],
                                 "axis": [1, 0, 0]}}
    out["ramp-30-contact"] = request(ramp, [0.01, 0, -0.04, 0, 0.01, -0.03])
    out["ramp-30-free"] = request(ramp, [0, 0, 0.03, 0, 0, 0.03])

    for n in SERIES:
        rod = tip_force(uniform_rod(n, "uniform-rod-%d" % n), [2 * EI / L**2, 0, 0])
        out["uniform-rod-n%d" % n] = request(rod)
    return out


def dump(obj):
    """Indented JSON with every list of numbers on one line (keeps n = 1000 under 300 KB)."""
    text = json.dumps(obj, indent=1)
    return re.sub(r"\[\s*([-+0-9.eE,\s]+?)\s*\]",
                  lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)


def main():
    os.makedirs(SUITE, exist_ok=True)
    for old in os.listdir(SUITE):
        if old.endswith(".json"):
            os.remove(os.path.join(SUITE, old))
    for name, req in sorted(problems().items()):
        path = os.path.join(SUITE, name + ".json")
        with open(path, "w") as f:
            f.write(dump(req) + "\n")
        print("%-28s %4d joints %8d bytes" % (name, len(req["model"]["joints"]), os.path.getsize(path)))


if __name__ == "__main__":
    main()
