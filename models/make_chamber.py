#!/usr/bin/python3
"""Makes the bundled test chamber: models/chamber.obj and models/chamber-catheter.json.

Run: /usr/bin/python3 models/make_chamber.py   (from the repository root; needs numpy)

The chamber is a left-atrium-sized closed surface (models/README.md § The chamber): an
ellipsoid of semi-axes 20 x 17.5 x 15 mm with smooth radial bumps where the four pulmonary
veins and the appendage open, and a flattened floor where the mitral valve sits. It is an
icosphere subdivided four times (5120 triangles) pushed out radially, so it is closed,
manifold and counter-clockwise seen from outside by construction. Coordinates are metres,
rounded to 0.1 um (the OBJ file and the model file carry the same numbers).

chamber-catheter.json is the paper's catheter (models/paper-catheter.json: base, links,
joints, actuators, field, gravity) with the chamber as its surface, `inside: true`: the
clamp is where the paper has it, the catheter enters the chamber through its roof, and its
tip hangs 4 mm above the floor; the chart's origin is on the floor below the tip.
"""
import json
import math
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

LEVEL = 4                                  # icosphere subdivisions: 20 * 4^LEVEL triangles
CENTER = np.array([0.0, 0.055, -0.075])    # m, in the paper's world frame
RADII = np.array([0.020, 0.0175, 0.015])   # m: 40 x 35 x 30 mm before the bumps
SMOOTHING = 1e-4                           # m: the smooth surface stays within 0.1 mm
# (direction from the centre, amplitude as a fraction of the radius, angular width in rad)
BUMPS = [
    ((0.55, -0.55, 0.55), 0.12, 0.28),     # left superior pulmonary vein
    ((0.60, -0.55, -0.05), 0.10, 0.26),    # left inferior
    ((-0.55, -0.55, 0.55), 0.12, 0.28),    # right superior
    ((-0.60, -0.55, -0.05), 0.10, 0.26),   # right inferior
    ((0.55, 0.75, 0.30), 0.15, 0.35),      # left atrial appendage
    ((0.0, 0.0, -1.0), -0.08, 0.60),       # the mitral floor, flattened
]
ORIGIN = [0.0, 0.0589, -0.090]             # chart origin (projected onto the floor)
AXIS = [1.0, 0.0, 0.0]


def icosphere(level):
    t = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
             (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    verts = [np.array(v, float) / np.linalg.norm(v) for v in verts]
    faces = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
             (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
             (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        mid = {}

        def midpoint(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                v = verts[a] + verts[b]
                verts.append(v / np.linalg.norm(v))
                mid[key] = len(verts) - 1
            return mid[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = midpoint(a, b), midpoint(b, c), midpoint(c, a)
            new += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = new
    return np.array(verts), np.array(faces, dtype=np.int64)


def chamber():
    u, faces = icosphere(LEVEL)
    r = np.ones(len(u))
    for direction, amplitude, width in BUMPS:
        d = np.array(direction) / np.linalg.norm(direction)
        angle = np.arccos(np.clip(u @ d, -1.0, 1.0))
        r += amplitude * np.exp(-(angle / width) ** 2)
    vertices = CENTER + RADII * (u * r[:, None])
    return np.round(vertices, 7), faces


def check(vertices, faces):
    """Closed, consistently oriented, positive volume (what the C++ side checks again)."""
    directed = {}
    for f in faces:
        for k in range(3):
            e = (int(f[k]), int(f[(k + 1) % 3]))
            assert e not in directed, "an edge used twice in one direction"
            directed[e] = True
    assert all((b, a) in directed for a, b in directed), "an open edge"
    a, b, c = (vertices[faces[:, k]] - CENTER for k in range(3))
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume > 0.0
    return volume


def main():
    vertices, faces = chamber()
    volume = check(vertices, faces)
    size = vertices.max(axis=0) - vertices.min(axis=0)
    with open(os.path.join(HERE, "chamber.obj"), "w") as out:
        out.write("# The cathplan test chamber (models/make_chamber.py): %d vertices, %d triangles,\n"
                  "# metres, counter-clockwise seen from outside. %.1f x %.1f x %.1f mm, %.1f ml.\n"
                  % (len(vertices), len(faces), *(1e3 * size), 1e6 * volume))
        for v in vertices:
            out.write("v %.7f %.7f %.7f\n" % tuple(v))
        for f in faces:
            out.write("f %d %d %d\n" % tuple(f + 1))

    with open(os.path.join(HERE, "paper-catheter.json")) as f:
        paper = json.load(f)
    model = {k: paper[k] for k in ("base", "links", "joints", "actuators", "forces", "field", "gravity")}
    model = {"name": "chamber-catheter", **model}
    # The mesh inline (a bundled model cannot refer to a file), one vertex and one face a line.
    vertex_lines = ",\n".join("        %.7f, %.7f, %.7f" % tuple(v) for v in vertices)
    face_lines = ",\n".join("        %d, %d, %d" % tuple(f) for f in faces)
    text = json.dumps(model, indent=2)
    surface = ('  "surface": {\n'
               '    "mesh": {\n'
               '      "vertices": [\n%s\n      ],\n'
               '      "faces": [\n%s\n      ],\n'
               '      "smoothing": %s\n'
               '    },\n'
               '    "inside": true,\n'
               '    "origin": %s,\n'
               '    "axis": %s\n'
               '  }\n' % (vertex_lines, face_lines, repr(SMOOTHING), json.dumps(ORIGIN), json.dumps(AXIS)))
    text = text[:text.rindex("}")].rstrip() + ",\n" + surface + "}\n"
    json.loads(text)  # well-formed
    with open(os.path.join(HERE, "chamber-catheter.json"), "w") as out:
        out.write(text)
    print("chamber: %d vertices, %d triangles, %.1f x %.1f x %.1f mm, %.1f ml"
          % (len(vertices), len(faces), *(1e3 * size), 1e6 * volume))


if __name__ == "__main__":
    main()
