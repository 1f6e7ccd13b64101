#!/usr/bin/python3
"""Writes the planner's test set-ups (tests/planner/setups/*.json): catheters, clamps,
fields and surfaces of our own, beside the bundled paper-catheter, so that the planner is
tested on set-ups it was not tuned on.

Run: /usr/bin/python3 tests/planner/setups/make_setups.py   (rewrites the files next to it)

Each catheter is a silicone tube with 3-coil actuators, cut into links and lumped into
joints as models/README.md describes for the bundled one (k = EI / l of the tube a joint
stands for); the set-ups differ in everything else. The start currents, workspace centres
and path sizes that go with each file are in tests/planner/setups/README.md and
tests/planner/setup_test.cc.
"""
import json
import math
import os

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(os.path.dirname(HERE)))


def rot(axis, deg):
    """Rotation matrix (rows) about a unit axis by deg degrees (Rodrigues)."""
    x, y, z = axis
    n = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / n, y / n, z / n
    t = math.radians(deg)
    c, s, C = math.cos(t), math.sin(t), 1 - math.cos(t)
    return [[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C]]


def mul(A, B):
    return [[sum(A[i][k] * B[k][j] for k in range(3)) for j in range(3)] for i in range(3)]


def apply(A, v):
    return [sum(A[i][k] * v[k] for k in range(3)) for i in range(3)]


def col(A, j):
    return [A[0][j], A[1][j], A[2][j]]


def clean(v):
    return [round(x, 15) + 0.0 for x in v]


def catheter(length, r_out, r_in, E, G, flexible_links, coil_at, coil_length=0.010,
             turns_area=(1.40e-3, 1.40e-3, 1.125e-3), rho_body=1119.6, rho_liquid=1060.0,
             coil_mass=9.5e-5):
    """Links and joints of a tube `length` long with rigid coil links of `coil_length`
    starting at the distances in `coil_at`; the flexible spans between are cut into the
    numbers of links in `flexible_links` (one more entry than coils)."""
    assert len(flexible_links) == len(coil_at) + 1
    I = math.pi / 4 * (r_out ** 4 - r_in ** 4)
    EI, GJ = E * I, G * 2 * I
    wall = math.pi * (r_out ** 2 - r_in ** 2)
    bounds = [0.0] + [c for a in coil_at for c in (a, a + coil_length)] + [length]
    links = [(0.0, False)]
    for k, count in enumerate(flexible_links):
        a, b = bounds[2 * k], bounds[2 * k + 1]
        links += [((b - a) / count, False)] * count
        if k < len(coil_at):
            links.append((coil_length, True))
    n = len(links) - 1
    flex = [0.0 if coil else l for l, coil in links]
    compliant = []
    for i in range(1, n + 1):
        l = 0.5 * flex[i - 1] + (flex[i] if i == n else 0.5 * flex[i])
        if i == 1:
            l += 0.5 * flex[0]
        compliant.append(l)
    link_objs = [{"length": round(l, 12),
                  "mass": float("%.6g" % ((rho_body - rho_liquid) * wall * l + (coil_mass if coil else 0.0)))}
                 for l, coil in links]
    joints = [{"stiffness": [float("%.6g" % (EI / l)), float("%.6g" % (EI / l)), float("%.6g" % (GJ / l))]}
              for l in compliant]
    actuators = [{"link": j, "coil_axes": [1, 0, 0, 0, 1, 0, 0, 0, 1], "turns_area": list(turns_area)}
                 for j, (_, coil) in enumerate(links) if coil]
    return link_objs, joints, actuators


def model(name, parts, R0, field, gravity, plane_point, plane_normal, plane_axis):
    links, joints, actuators = parts
    return {
        "name": name,
        "base": {"position": [0, 0, 0], "rotation": clean([v for row in R0 for v in row])},
        "links": links,
        "joints": joints,
        "actuators": actuators,
        "field": clean(field),
        "gravity": clean(gravity),
        "surface": {"plane": {"point": clean(plane_point), "normal": clean(plane_normal),
                              "axis": clean(plane_axis)}},
    }


def plane_below(R0, tilt_axis, tilt_deg, depth):
    """A plane `depth` along the clamp's axis from the clamp, its normal (towards the clamp)
    tilted by tilt_deg from the clamp's axis about tilt_axis (spatial); its axis e1 is the
    tilt axis projected onto the plane."""
    z = col(R0, 2)  # the clamp's axis, spatial
    normal = apply(rot(tilt_axis, tilt_deg), [-v for v in z])
    point = [depth * v for v in z]
    a = tilt_axis
    d = sum(a[i] * normal[i] for i in range(3))
    e1 = [a[i] - d * normal[i] for i in range(3)]
    m = math.sqrt(sum(v * v for v in e1))
    return point, normal, [v / m for v in e1]


# The authors' tube (data/parameters_2coilsets.yml of RANHAOHR/catheter_contact_stability_,
# as models/README.md lists): radii 1.5875 / 0.9906 mm, E 5.3948 MPa, G 2.3881 MPa.
PAPER_TUBE = dict(r_out=1.5875e-3, r_in=0.9906e-3, E=5.3948e6, G=2.3881e6)

setups = {}

# 1. The user: hanging along -y from the clamp, a 30 degree ramp below, the field
#    along the clamp. Tilt about world x, in the plane the catheter bends in (y-z).
R = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # link z = world -y
pt, nrm, ax = plane_below(R, [1, 0, 0], 30.0, 0.085)
setups["ramp30-hanging"] = model(
    "ramp30-hanging", catheter(0.104, coil_at=(0.050, 0.080), flexible_links=(4, 2, 1), **PAPER_TUBE),
    R, field=[3.0 * v for v in col(R, 2)], gravity=[0, -9.81, 0], plane_point=pt, plane_normal=nrm,
    plane_axis=ax)

# 2. A short, stiff, pre-curved catheter (a clinical curve of 60 degrees over its distal
#    half, rest rotations about the links' y axes) clamped horizontally along +x, gravity
#    across it, the field across both (world y): rotating about its axis swings the curved
#    tip. The surface is square to the clamp (tilt 0), a wall the curve presses against.
R = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # link z = world +x, link x = world -z
stiff = dict(r_out=2.0e-3, r_in=1.0e-3, E=20e6, G=7.5e6)
links, joints, actuators = catheter(0.050, coil_at=(0.020, 0.040), flexible_links=(2, 2, 1), coil_length=0.008,
                                    turns_area=(3.0e-3, 3.0e-3, 2.0e-3), **stiff)
bend = math.radians(60.0) / 3  # on the three distal flexible joints
for j in (3, 4, 5):
    joints[j]["rest"] = [0, bend, 0]
WALL = float(os.environ.get("CATHPLAN_WALL", "0.0415"))
pt, nrm, ax = plane_below(R, [0, 1, 0], 0.0, WALL)
setups["wall-precurved"] = model(
    "wall-precurved", (links, joints, actuators), R, field=[0, 0, 3.0], gravity=[0, 0, -9.81],
    plane_point=pt, plane_normal=nrm, plane_axis=[0, 1, 0])

# 3. A long soft catheter, 12 joints, clamped along an oblique axis; the surface at 60
#    degrees from the clamp's axis; the field along world y.
R = rot([1, 1, 0], 140.0)
soft = dict(r_out=1.5875e-3, r_in=0.9906e-3, E=3.0e6, G=1.3e6)
pt, nrm, ax = plane_below(R, col(R, 0), 60.0, 0.080)
setups["oblique60-soft"] = model(
    "oblique60-soft", catheter(0.120, coil_at=(0.060, 0.095), flexible_links=(6, 3, 1), **soft),
    R, field=[0, 3.0, 0], gravity=[0, 0, -9.81], plane_point=pt, plane_normal=nrm, plane_axis=ax)

# 4. The bundled catheter's clamp (40 degrees from the vertical in the y-z plane, its bending
#    plane), the surface tilted 30 degrees about the clamp's bending-plane normal's
#    perpendicular (world y): out of the bending plane.
c, s = math.cos(math.radians(40)), math.sin(math.radians(40))
R = [[1, 0, 0], [0, -c, s], [0, -s, -c]]
pt, nrm, ax = plane_below(R, [0, 1, 0], 30.0, 0.080)
setups["outofplane30"] = model(
    "outofplane30", catheter(0.104, coil_at=(0.050, 0.080), flexible_links=(4, 2, 1), **PAPER_TUBE),
    R, field=[3.0 * v for v in col(R, 2)], gravity=[0, 0, -9.81], plane_point=pt, plane_normal=nrm,
    plane_axis=ax)

for name, m in setups.items():
    with open(os.path.join(HERE, name + ".json"), "w") as f:
        json.dump(m, f, indent=1)
        f.write("\n")

# 5. The authors' two-coil-set catheter (models/derive_paper_catheter.py, as bundled) with
#    the field horizontal, across the bore (world y) instead of along the clamp: the set-up
#    models/README.md says leaves only a thin band of stable contact.
import subprocess  # noqa: E402

env = dict(os.environ, CATHPLAN_FIELD="across")
text = subprocess.run(["/usr/bin/python3", os.path.join(REPO, "models", "derive_paper_catheter.py")],
                      env=env, check=True, capture_output=True, text=True).stdout
m = json.loads(text)
m["name"] = "paper-field-across"
with open(os.path.join(HERE, "paper-field-across.json"), "w") as f:
    json.dump(m, f, indent=1)
    f.write("\n")
