"""The paper's trajectories and via-point files, exactly as `cathplan plan` makes them
(planner/planner.cc Trajectory, cli/main.cc ReadViaCsv): the same operations in the same
order, so that the via points, and so the plans, are the command line's to the last bit."""

import math

# planner/planner.h's DefaultTrajectoryCenter(), kDefaultTrajectorySize and PlanOptions
# defaults, written by the build (clients/python/defaults_main.cc).
from ._defaults import (DEFAULT_ALPHA, DEFAULT_CENTER, DEFAULT_FORCE_POLICY, DEFAULT_FORCE_RATE,  # noqa: F401
                        DEFAULT_FORCE_SLACK, DEFAULT_GAMMA, DEFAULT_MAX_STEPS, DEFAULT_RELAXATION, DEFAULT_SIZE,
                        DEFAULT_STALL_STEPS, DEFAULT_STEP)


TRAJECTORIES = ("circle", "rectangle", "rhomboid", "star", "figure-eight")


def trajectory(kind, center, size, spacing):
    """Closed paths in surface coordinates (m): the last point is the first. `size` is the
    circle's radius, the rectangle's and rhomboid's half-width (half-height 0.7 size), the
    star's outer radius, the figure-eight's half-width; `spacing` the largest distance
    between via points."""
    c0, c1 = center
    if kind == "circle":
        n = max(8, int(math.ceil(2 * math.pi * size / spacing)))
        out = []
        for k in range(n + 1):
            phi = 2 * math.pi * (k % n) / n
            out.append((c0 + size * math.cos(phi), c1 + size * math.sin(phi)))
        return out
    if kind == "figure-eight":
        n = max(16, int(math.ceil(2 * math.pi * math.sqrt(2.0) * size / spacing)))
        out = []
        for k in range(n + 1):
            t = 2 * math.pi * (k % n) / n
            out.append((c0 + size * math.sin(t), c1 + size * (math.sin(t) * math.cos(t))))
        return out
    a, b = size, 0.7 * size
    if kind == "rectangle":
        corners = [(c0 + -a, c1 + -b), (c0 + a, c1 + -b), (c0 + a, c1 + b), (c0 + -a, c1 + b)]
    elif kind == "rhomboid":
        corners = [(c0 + a, c1 + 0.0), (c0 + 0.0, c1 + b), (c0 + -a, c1 + 0.0), (c0 + 0.0, c1 + -b)]
    elif kind == "star":
        inner = size * math.sin(math.pi / 10) / math.sin(3 * math.pi / 10)
        corners = []
        for k in range(10):
            phi = math.pi / 2 + math.pi * k / 5
            r = size if k % 2 == 0 else inner
            corners.append((c0 + r * math.cos(phi), c1 + r * math.sin(phi)))
    else:
        raise ValueError("unknown trajectory '%s' (%s)" % (kind, ", ".join(TRAJECTORIES)))
    corners.append(corners[0])
    out = []
    for (x0, y0), (x1, y1) in zip(corners, corners[1:]):
        dx, dy = x1 - x0, y1 - y0
        pieces = max(1, int(math.ceil(math.sqrt(dx * dx + dy * dy) / spacing)))
        for k in range(pieces):
            t = float(k) / pieces
            out.append((x0 + dx * t, y0 + dy * t))
    out.append(corners[-1])
    return out


def read_via_csv(path):
    """One 'y1,y2' (m) a line; blank lines and lines starting with # are skipped."""
    via = []
    with open(path) as f:
        for line_no, line in enumerate(f, 1):
            if not line.strip(" \t\r\n") or line.startswith("#"):
                continue
            where = "%s:%d" % (path, line_no)
            parts = line.rstrip("\n").split(",")
            if len(parts) != 2:
                raise ValueError(where + ": expected 'y1,y2' (two numbers in metres)")
            try:
                y1, y2 = float(parts[0]), float(parts[1])
            except ValueError:
                raise ValueError("%s: expected 'y1,y2' (two numbers in metres), got '%s'" % (where, line.rstrip()))
            if not (math.isfinite(y1) and math.isfinite(y2)):
                raise ValueError(where + ": via points must be finite")
            via.append((y1, y2))
    if not via:
        raise ValueError("--via %s: no via points" % path)
    return via
