#!/usr/bin/python3
"""The true catheter of the tracking experiment (README § Closed-loop tracking): a model
file perturbed as the paper's was (§ V): a rest deflection per joint, the plane moved along
its free normal and tilted about its axis through a pivot (chart coordinates), stiffness
scaled, friction. Usage: track_plant.py NOMINAL.json OUT.json [--offset 0.002] [--tilt-deg 3]
[--pivot -0.025,0.018] [--stiffness 0.85] [--rest 0.01,-0.006,0] [--mu-s 0.3] [--mu-k 0.2]
[--shift y1,y2]  (a rigid shift of base and plane in the chart instead, m)."""
import argparse, json, math, sys


def unit(v):
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


def cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def rotate(v, axis, angle):  # Rodrigues
    c, s = math.cos(angle), math.sin(angle)
    d = sum(a * b for a, b in zip(axis, v))
    k = cross(axis, v)
    return [v[i] * c + k[i] * s + axis[i] * d * (1 - c) for i in range(3)]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("nominal")
    p.add_argument("out")
    p.add_argument("--offset", type=float, default=0.002)
    p.add_argument("--tilt-deg", type=float, default=3.0)
    p.add_argument("--pivot", default="-0.025,0.018")
    p.add_argument("--stiffness", type=float, default=0.85)
    p.add_argument("--rest", default="0.01,-0.006,0")
    p.add_argument("--mu-s", type=float, default=0.3)
    p.add_argument("--mu-k", type=float, default=0.2)
    p.add_argument("--shift", default="")
    a = p.parse_args()
    m = json.load(open(a.nominal))
    pl = m["surface"]["plane"]
    n, e1, p0 = unit(pl["normal"]), unit(pl["axis"]), pl["point"]
    # The free side: the base's side of the plane.
    base = m.get("base", {}).get("position", [0, 0, 0])
    if sum(n[i] * (base[i] - p0[i]) for i in range(3)) < 0:
        n = [-x for x in n]
    e2 = cross(n, e1)
    if a.shift:
        y = [float(x) for x in a.shift.split(",")]
        t = [y[0] * e1[i] + y[1] * e2[i] for i in range(3)]
        m.setdefault("base", {})["position"] = [base[i] + t[i] for i in range(3)]
        pl["point"] = [p0[i] + t[i] for i in range(3)]
    else:
        c = [float(x) for x in a.pivot.split(",")]
        pivot = [p0[i] + c[0] * e1[i] + c[1] * e2[i] for i in range(3)]
        ang = math.radians(a.tilt_deg)
        rn = rotate(n, e1, ang)
        sign = 1 if sum(x * y for x, y in zip(n, unit(pl["normal"]))) > 0 else -1
        pl["point"] = [pivot[i] + a.offset * rn[i] for i in range(3)]
        pl["normal"] = [sign * x for x in rn]
        pl["axis"] = rotate(e1, e1, ang)
        for j in m["joints"]:
            j["stiffness"] = [a.stiffness * k for k in j["stiffness"]]
            j["rest"] = [float(x) for x in a.rest.split(",")]
    if a.mu_s > 0:
        m["surface"]["friction"] = {"static": a.mu_s, "kinetic": a.mu_k}
    m["name"] = m.get("name", "model") + "-true"
    json.dump(m, open(a.out, "w"), indent=1)


if __name__ == "__main__":
    sys.exit(main())
