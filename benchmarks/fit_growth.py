#!/usr/bin/python3
"""Growth exponents and ratios from a Google Benchmark JSON file of cathplan_bench_equilibrium.

    build/benchmarks/cathplan_bench_equilibrium --benchmark_filter='BM_IpoptGrowth|BM_Contact/' \
        --benchmark_repetitions=5 --benchmark_report_aggregates_only=true \
        --benchmark_out=ipopt.json
    /usr/bin/python3 benchmarks/fit_growth.py ipopt.json [--from 100]

For every BM_IpoptGrowth/<formulation> series: the median wall and CPU time per n and the
least-squares slope of log(time) against log(n) over n >= --from (the exponent p of
time ~ n^p). For the BM_Contact rows: the ratios the issue asks for, sphere_tip / plane_tip
and wall_body / wall_tip, per solver and n, from the same run.
"""
import argparse
import json
import math
import re
import sys


def slope(points):
    xs = [math.log(n) for n, _ in points]
    ys = [math.log(t) for _, t in points]
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx > 0 else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("json")
    ap.add_argument("--from", dest="n_from", type=int, default=100)
    a = ap.parse_args()
    with open(a.json) as f:
        doc = json.load(f)
    medians = {}
    for b in doc["benchmarks"]:
        if b.get("aggregate_name", "median") != "median" or b.get("error_occurred"):
            continue
        name = b.get("run_name", b["name"])
        medians[name] = (b["real_time"], b["cpu_time"], b.get("time_unit", "ns"))
    series = {}
    for name, (wall, cpu, unit) in medians.items():
        m = re.match(r"BM_IpoptGrowth/([^/]+)/(\d+)$", name)
        if m:
            series.setdefault(m.group(1), []).append((int(m.group(2)), wall, cpu, unit))
    for formulation, rows in sorted(series.items()):
        rows.sort()
        print("BM_IpoptGrowth/%s" % formulation)
        for n, wall, cpu, unit in rows:
            print("  n = %5d  wall %10.2f %s  cpu %10.2f %s" % (n, wall, unit, cpu, unit))
        big = [r for r in rows if r[0] >= a.n_from]
        if len(big) >= 2:
            print("  exponent over n >= %d: wall %.2f, cpu %.2f" %
                  (a.n_from, slope([(r[0], r[1]) for r in big]), slope([(r[0], r[2]) for r in big])))
    for solver in ("newton", "ipopt"):
        for top, bottom in (("sphere_tip", "plane_tip"), ("wall_body", "wall_tip")):
            for n in (25, 100):
                t = medians.get("BM_Contact/%s/%s/%d" % (solver, top, n))
                b = medians.get("BM_Contact/%s/%s/%d" % (solver, bottom, n))
                if t and b:
                    print("BM_Contact/%s n = %d: %s / %s = %.2f (wall), %.2f (cpu)" %
                          (solver, n, top, bottom, t[0] / b[0], t[1] / b[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
