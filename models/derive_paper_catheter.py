#!/usr/bin/python3
"""Derives models/paper-catheter.json from the physical parameters (models/README.md).

Run: /usr/bin/python3 models/derive_paper_catheter.py > models/paper-catheter.json
Uses only the standard library; every number's source is in models/README.md.
"""
import json
import math
import os
import sys

# Body: the authors' parameter file (data/parameters_2coilsets.yml), SI units.
E = 5.3948e6              # Young's modulus (Pa)
G = 2.3881e6              # shear modulus (Pa)
R_OUT = 1.5875e-3         # outer radius (m)
R_IN = 0.9906e-3          # inner radius (m)
RHO_BODY = 1119.6         # silicone (kg/m^3)
RHO_LIQUID = 1060.0       # surrounding liquid (kg/m^3)
RHO_WIRE = 8940.0         # copper coil wire (kg/m^3)
R_WIRE = 0.03175e-3       # wire radius (m)
TURNS = (30, 30, 100)     # x, y radial; z axial
AREA = (46.665e-6, 46.665e-6, 11.251791e-6)          # m^2
CIRCUMFERENCE = (46.8e-3, 46.8e-3, 9.97455e-3)       # m, per turn
COIL_START = (0.050, 0.080)  # m from the base to each coil set's near edge
COIL_LENGTH = 0.010          # m
LENGTH = 0.104               # the paper's prototype (Fig. 1), m
FIELD = 3.0                  # T, along the bore
GRAVITY = 9.81

# Geometry of the set-up (models/README.md § Set-up).
TILT = math.radians(float(os.environ.get("CATHPLAN_TILT_DEG", "40")))  # base tilt from the vertical, about world x
PLANE_DEPTH = float(os.environ.get("CATHPLAN_PLANE_DEPTH", "0.090"))  # plane below the base (m)

# Links: link 0 has zero length (joint 1 at the base); the two coil sets are rigid links
# of their own; the three flexible spans (0-50, 60-80, 90-104 mm) are cut into 4, 2 and 1
# links, the nearest to equal lengths that keeps the coil sets where they are (paper §V-A:
# 9 joints).
# CATHPLAN_SUBDIVIDE=k cuts every flexible link into k (n = 7k + 2 joints): the same
# catheter, finer, for convergence and scaling studies.
SUBDIVIDE = int(os.environ.get("CATHPLAN_SUBDIVIDE", "1"))
spans = [(0.0, COIL_START[0], 4 * SUBDIVIDE), (COIL_START[0] + COIL_LENGTH, COIL_START[1], 2 * SUBDIVIDE),
         (COIL_START[1] + COIL_LENGTH, LENGTH, 1 * SUBDIVIDE)]
links = [(0.0, False)]  # (length, is_coil)
for k, (a, b, count) in enumerate(spans):
    links += [((b - a) / count, False)] * count
    if k < 2:
        links.append((COIL_LENGTH, True))
n = len(links) - 1
assert n == 7 * SUBDIVIDE + 2

I = math.pi / 4 * (R_OUT ** 4 - R_IN ** 4)      # second moment of area (m^4)
J = 2 * I                                       # polar moment (m^4)
EI, GJ = E * I, G * J
A_WALL = math.pi * (R_OUT ** 2 - R_IN ** 2)     # the lumen is filled with the liquid

# Joint stiffness: every piece of flexible tube is lumped at its nearest joint, i.e.
# joint i takes the distal half of link i-1 and the proximal half of link i (all of the
# tip link, which has no joint beyond it); coil sets are rigid. A joint that stands for a
# flexible length l has k = EI / l in bending and GJ / l in torsion.
flex = [0.0 if coil else l for l, coil in links]
compliant = []
for i in range(1, n + 1):
    l = 0.5 * flex[i - 1] + (flex[i] if i == n else 0.5 * flex[i])
    if i == 1:
        l += 0.5 * flex[0]
    compliant.append(l)
assert abs(sum(compliant) - sum(flex)) < 1e-12

def coil_mass():
    """Net (buoyant) mass of one coil set's wire (kg)."""
    volume = sum(t * c * math.pi * R_WIRE ** 2 for t, c in zip(TURNS, CIRCUMFERENCE))
    return volume * (RHO_WIRE - RHO_LIQUID)

link_objs = []
for l, coil in links:
    m = (RHO_BODY - RHO_LIQUID) * A_WALL * l + (coil_mass() if coil else 0.0)
    link_objs.append({"length": round(l, 12), "mass": float("%.6g" % m)})

joints = [{"stiffness": [float("%.6g" % (EI / l)), float("%.6g" % (EI / l)), float("%.6g" % (GJ / l))],
           "rest": [0, 0, 0]} for l in compliant]

coil_links = [i for i, (_, coil) in enumerate(links) if coil]
actuators = [{"link": j, "coil_axes": [1, 0, 0, 0, 1, 0, 0, 0, 1],
              "turns_area": [float("%.6g" % (t * a)) for t, a in zip(TURNS, AREA)]}
             for j in coil_links]

# Base: the catheter hangs down (link z = world -z), tilted by TILT about world x, so the
# straight tip is above the plane and the coils bend it down onto it. The bore (and B)
# runs along world y; gravity along world -z.
c, s = math.cos(TILT), math.sin(TILT)
# R_0 = Rx(pi + TILT): columns are the link axes in the world.
R0 = [[1, 0, 0], [0, -c, s], [0, -s, -c]]
FIELD_ALONG = os.environ.get("CATHPLAN_FIELD", "axis")
if FIELD_ALONG == "axis":
    FIELD_VECTOR = [round(FIELD * R0[r][2], 15) + 0.0 for r in range(3)]
else:
    FIELD_VECTOR = [0, FIELD, 0]
model = {
    "name": "paper-catheter" if SUBDIVIDE == 1 else "paper-catheter-n%d" % n,
    "base": {"position": [0, 0, 0], "rotation": [round(v, 15) + 0.0 for row in R0 for v in row]},
    "links": link_objs,
    "joints": joints,
    "actuators": actuators,
    "forces": [],
    "field": FIELD_VECTOR,
    "gravity": [0, 0, -GRAVITY],
    "surface": {"plane": {"point": [0, 0, -PLANE_DEPTH], "normal": [0, 0, 1], "axis": [1, 0, 0]}},
}
json.dump(model, sys.stdout, indent=2)
sys.stdout.write("\n")
print("EI = %.6g N m^2, GJ = %.6g N m^2, links = %s, compliant lengths = %s" %
      (EI, GJ, [round(l, 4) for l, _ in links], [round(l, 5) for l in compliant]), file=sys.stderr)
