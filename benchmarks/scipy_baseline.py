#!/usr/bin/python3
"""The baseline a user would otherwise write: the PRB catheter model in numpy, minimised with
scipy.optimize.minimize(method='SLSQP') subject to the plane.

    /usr/bin/python3 benchmarks/scipy_baseline.py [--repeat 5] [--max-seconds 20]
        [--budget-seconds 10] [--tolerance 1e-11] [--ladder 1e-11,1e-12,...]
        [--sweep 1e-05,...,1e-14] [--sweep-repeat 3] [--sweep-budget-seconds 10] PROBLEM.json ...

Each PROBLEM.json is an EquilibriumRequest (proto3 JSON, its model inline; currents and
start_theta optional) or a plain Model (currents zero). The model is exactly
../shared/spec/model.md:

    R_0 = base.rotation, p_0 = base.position, R_i = R_{i-1} Exp(phi_i) (phi_i in link i-1's
    frame), p_i = p_{i-1} + R_{i-1} [0, 0, l_{i-1}], tip x = p_n + R_n [0, 0, l_n];
    U = 1/2 sum (phi_i - rest_i)^T K_i (phi_i - rest_i) - sum m_j g^T c_j - sum F^T p_F
        - sum B^T R_j C_k S_k u_k;
    h = n^T (p0 - x) <= 0.

The gradient is analytic: dU/dphi_i = K_i (phi_i - rest_i) - S_i^T tau_i, with
S_i = R_{i-1} J_l(phi_i) and tau_i the moment about p_i of every load on links i..n (forces
(r - p_i) x F, magnetic moments m x B); grad h likewise with a unit force n at the tip.

SLSQP's stopping test on f is absolute, so U is divided by the mean bending stiffness (a
dimensionless energy of order rad^2) and h by the catheter's length; ftol = 1e-14 (the
default setting).

At a target t (the ladder's and the sweep's settings; benchmarks/harness/harness.h) the solve
stops at the first evaluated point that is feasible (h <= 1e-9 m) and whose scaled KKT
residual ||grad U + lambda grad h|| / max(1, ||grad U||) is at most t (lambda the
least-squares fit on the plane, |h| <= 1e-9 m, as the harness measures it), a test SLSQP has
not got; ftol = 1e-20 then only stops a solve that can no longer improve. The ladder runs
only while the point misses --tolerance (by this script's own measure; the harness judges
every point again), then the sweep's other targets until the problem's total time passes
--sweep-budget-seconds.

Prints one JSON line per problem, in the order given:
    {"name", "file", "theta", "energy" (U at theta, J), "seconds" (median), "min_seconds",
     "max_seconds", "repeats", "runs_agree" (every repeat gave the same theta), "iterations",
     "status" ("OK" or "NOT_CONVERGED"), "message",
     "sweep": [{"target", "theta", "seconds", "min_seconds", "max_seconds", "repeats",
                "iterations", "status", "message", "runs_agree"}, ...]}
Repeats stop early once their total passes --budget-seconds; a solve stops at --max-seconds.
If numpy or scipy is missing: one line {"error": "..."} and exit status 3.
"""
import argparse
import json
import os
import statistics
import sys
import time

try:
    import numpy as np
    from scipy.optimize import minimize
except ImportError as e:  # the harness reports this and goes on without the baseline
    print(json.dumps({"error": "%s (%s): install python3-numpy and python3-scipy" % (e, sys.executable)}))
    sys.exit(3)


def num(x):
    return float(x)  # proto3 JSON may write numbers as strings ("1e-3", "NaN")


def vec(d, key, size=3, alt=None):
    v = d.get(key, d.get(alt, [])) if alt else d.get(key, [])
    if not v:
        return np.zeros(size)
    return np.array([num(x) for x in v], dtype=float)


class Prb:
    """The model of model.md, read from its proto3 JSON (snake_case or lowerCamelCase)."""

    def __init__(self, m):
        base = m.get("base", {})
        self.p0 = vec(base, "position")
        self.R0 = vec(base, "rotation", 9).reshape(3, 3)
        links = m.get("links", [])
        joints = m.get("joints", [])
        self.n = len(joints)
        self.length = np.array([num(l.get("length", 0)) for l in links])
        self.mass = np.array([num(l.get("mass", 0)) for l in links])
        self.k = np.array([vec(j, "stiffness") for j in joints]).reshape(self.n, 3)
        self.rest = np.array([vec(j, "rest") for j in joints]).reshape(self.n, 3)
        self.actuators = []
        for a in m.get("actuators", []):
            C = vec(a, "coil_axes", 9, "coilAxes").reshape(3, 3)
            S = vec(a, "turns_area", 3, "turnsArea")
            self.actuators.append((int(a.get("link", 0)), C * S[None, :]))  # C_k S_k
        self.forces = [(int(f.get("link", 0)), num(f.get("distance", 0)), vec(f, "force"))
                       for f in m.get("forces", [])]
        self.field = vec(m, "field")
        self.gravity = vec(m, "gravity")
        plane = m.get("surface", {}).get("plane")
        self.plane = None
        if plane is not None:
            self.plane = (vec(plane, "point"), vec(plane, "normal"))
        if len(links) != self.n + 1:
            raise ValueError("links must have joints + 1 entries")

    # -- kinematics (model.md § Geometry) --------------------------------------------------
    @staticmethod
    def hat(v):
        """Skew matrices of the rows of v (k, 3) -> (k, 3, 3)."""
        z = np.zeros(len(v))
        return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                         np.stack([v[:, 2], z, -v[:, 0]], -1),
                         np.stack([-v[:, 1], v[:, 0], z], -1)], 1)

    def frames(self, phi):
        """R_j, p_j (j = 0..n), the tip x and S_i = R_{i-1} J_l(phi_i) (i = 1..n)."""
        t2 = np.einsum("ij,ij->i", phi, phi)
        t = np.sqrt(t2)
        small = t < 1e-4
        ts = np.where(small, 1.0, t)
        a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, np.sin(ts) / ts)            # sin t / t
        b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, (1 - np.cos(ts)) / ts**2)  # (1-cos t)/t^2
        c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, (ts - np.sin(ts)) / ts**3)
        P = self.hat(phi)
        P2 = P @ P
        eye = np.eye(3)[None]
        E = eye + a[:, None, None] * P + b[:, None, None] * P2   # Exp(phi_i)
        Jl = eye + b[:, None, None] * P + c[:, None, None] * P2  # left Jacobian J_l(phi_i)
        n = self.n
        R = np.empty((n + 1, 3, 3))
        R[0] = self.R0
        for i in range(1, n + 1):
            R[i] = R[i - 1] @ E[i - 1]
        z = R[:, :, 2]  # each link's axis, spatial
        p = np.empty((n + 1, 3))
        p[0] = self.p0
        p[1:] = self.p0 + np.cumsum(z[:-1] * self.length[:-1, None], axis=0)
        tip = p[n] + z[n] * self.length[n]
        S = R[:-1] @ Jl
        return R, p, tip, S, z

    # -- energy and gradient (model.md § Potential energy) ---------------------------------
    def loads(self, R, p, z, u):
        """Per link: the sum of forces (N) and of moments about the origin (N m)."""
        n = self.n
        F = np.zeros((n + 1, 3))
        M = np.zeros((n + 1, 3))
        c = p + z * (0.5 * self.length[:, None])
        w = self.mass[:, None] * self.gravity[None, :]
        F += w
        M += np.cross(c, w)
        energy = -np.sum(w * c)
        for link, s, f in self.forces:
            r = p[link] + z[link] * s
            F[link] += f
            M[link] += np.cross(r, f)
            energy -= f @ r
        for k, (link, CS) in enumerate(self.actuators):
            mu = R[link] @ (CS @ u[3 * k:3 * k + 3])
            M[link] += np.cross(mu, self.field)
            energy -= self.field @ mu
        return F, M, energy

    @staticmethod
    def moments_about_joints(F, M, p):
        """tau_i = sum_{j>=i} (M_j) - p_i x sum_{j>=i} F_j, for i = 1..n (rows 0..n-1)."""
        SF = np.cumsum(F[::-1], axis=0)[::-1]
        SM = np.cumsum(M[::-1], axis=0)[::-1]
        return SM[1:] - np.cross(p[1:], SF[1:])

    def energy_and_gradient(self, theta, u):
        phi = theta.reshape(self.n, 3)
        R, p, tip, S, z = self.frames(phi)
        F, M, energy = self.loads(R, p, z, u)
        d = phi - self.rest
        energy += 0.5 * np.sum(self.k * d * d)
        tau = self.moments_about_joints(F, M, p)
        grad = self.k * d - np.einsum("iab,ia->ib", S, tau)
        return energy, grad.ravel()

    def h_and_gradient(self, theta):
        """h = n^T (p0 - x) and grad h = -S_i^T ((x - p_i) x n)."""
        point, normal = self.plane
        R, p, tip, S, z = self.frames(theta.reshape(self.n, 3))
        arm = np.cross(tip[None, :] - p[1:], normal[None, :])
        return normal @ (point - tip), -np.einsum("iab,ia->ib", S, arm).ravel()


CONTACT_TOLERANCE = 1e-9  # m: |h| below it is contact, h above it infeasible (model.h)
DEFAULT_FTOL = 1e-14
TARGET_FTOL = 1e-20


class TimeLimit(Exception):
    pass


class KktStop(Exception):
    def __init__(self, x, evaluations):
        super().__init__()
        self.x = x
        self.evaluations = evaluations


def kkt_residual(model, x, u, g=None):
    """The scaled KKT residual of x as the harness measures it, or None where x is infeasible."""
    if g is None:
        g = model.energy_and_gradient(x, u)[1]
    r = g
    if model.plane is not None:
        h, a = model.h_and_gradient(x)
        if h > CONTACT_TOLERANCE:
            return None
        if abs(h) <= CONTACT_TOLERANCE and a.dot(a) > 0:
            r = g + max(0.0, -a.dot(g) / a.dot(a)) * a
    return float(np.linalg.norm(r) / max(1.0, np.linalg.norm(g)))


def solve(model, u, start, max_seconds, target=0.0):
    """One SLSQP solve, to the default ftol or to `target`: (theta, iterations, converged, message)."""
    k_scale = float(np.mean(model.k[:, :2]))
    l_scale = max(float(np.sum(model.length)), 1e-12)
    t0 = time.perf_counter()
    evaluations = [0]

    def f(x):
        if time.perf_counter() - t0 > max_seconds:
            raise TimeLimit()
        e, g = model.energy_and_gradient(x, u)
        evaluations[0] += 1
        if target > 0:
            r = kkt_residual(model, x, u, g)
            if r is not None and r <= target:
                raise KktStop(np.array(x), evaluations[0])
        return e / k_scale, g / k_scale

    constraints = ()
    if model.plane is not None:
        def g_ineq(x):  # SLSQP's 'ineq' is fun(x) >= 0: -h / L
            return -model.h_and_gradient(x)[0] / l_scale

        def g_jac(x):
            return -model.h_and_gradient(x)[1] / l_scale
        constraints = ({"type": "ineq", "fun": g_ineq, "jac": g_jac},)
    try:
        res = minimize(f, start, jac=True, method="SLSQP", constraints=constraints,
                       options={"ftol": TARGET_FTOL if target > 0 else DEFAULT_FTOL, "maxiter": 1000})
    except TimeLimit:
        return start, 0, False, "stopped at the time limit (%g s)" % max_seconds
    except KktStop as stop:
        return stop.x, stop.evaluations, True, "KKT residual <= %.3g (evaluations)" % target
    return res.x, int(res.nit), bool(res.success), str(res.message)


def timed(model, u, start, a, repeats, target=0.0):
    """`repeats` solves (fewer past --budget-seconds): the first one's outcome and the times."""
    times = []
    agree = True
    for k in range(max(1, repeats)):
        t0 = time.perf_counter()
        outcome = solve(model, u, start, a.max_seconds, target)
        times.append(time.perf_counter() - t0)
        if k == 0:
            theta, nit, ok, message = outcome
        else:
            agree = agree and np.array_equal(outcome[0], theta) and outcome[1:3] == (nit, ok)
        if sum(times) >= a.budget_seconds:
            break
    return dict(theta=[float(x) for x in theta], seconds=statistics.median(times), min_seconds=min(times),
                max_seconds=max(times), repeats=len(times), runs_agree=agree, iterations=nit,
                status="OK" if ok else "NOT_CONVERGED", message=message), sum(times)


def targets(text):
    return [float(x) for x in text.split(",") if x] if text else []


def load(path):
    with open(path) as fh:
        doc = json.load(fh)
    if "model" in doc:
        m = doc["model"]
        u = doc.get("currents", [])
        start = doc.get("start_theta", doc.get("startTheta", []))
    else:
        m, u, start = doc, [], []
    model = Prb(m)
    u = np.array([num(x) for x in u]) if u else np.zeros(3 * len(model.actuators))
    start = np.array([num(x) for x in start]) if start else np.zeros(3 * model.n)
    return model, u, start


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--max-seconds", type=float, default=20.0)
    ap.add_argument("--budget-seconds", type=float, default=10.0)
    ap.add_argument("--tolerance", type=float, default=1e-11)
    ap.add_argument("--ladder", type=targets, default=[])
    ap.add_argument("--sweep", type=targets, default=[])
    ap.add_argument("--sweep-repeat", type=int, default=3)
    ap.add_argument("--sweep-budget-seconds", type=float, default=10.0)
    ap.add_argument("problems", nargs="*")
    a = ap.parse_args()
    for path in a.problems:
        name = os.path.splitext(os.path.basename(path))[0]
        line = {"name": name, "file": path}
        try:
            model, u, start = load(path)
        except (OSError, ValueError, KeyError, TypeError) as e:
            line.update(status="INVALID_REQUEST", message="%s: %s" % (path, e))
            print(json.dumps(line), flush=True)
            continue
        point, total = timed(model, u, start, a, a.repeat)
        theta = np.array(point["theta"])
        line.update(point, energy=float(model.energy_and_gradient(theta, u)[0]), sweep=[])
        done = set()
        residual = kkt_residual(model, theta, u)
        if residual is None or residual > a.tolerance:
            for t in a.ladder:
                point, seconds = timed(model, u, start, a, a.sweep_repeat, t)
                line["sweep"].append(dict(point, target=t))
                done.add(t)
                total += seconds
                residual = kkt_residual(model, np.array(point["theta"]), u)
                if residual is not None and residual <= a.tolerance:
                    break
        for t in a.sweep:
            if t in done:
                continue
            if total >= a.sweep_budget_seconds:
                break
            point, seconds = timed(model, u, start, a, a.sweep_repeat, t)
            line["sweep"].append(dict(point, target=t))
            done.add(t)
            total += seconds
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
