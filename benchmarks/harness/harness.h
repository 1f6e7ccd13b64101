// `cathplan bench`: every equilibrium backend on a suite of problems, timed, compared with
// one another and with a scipy SLSQP baseline run in the same process tree.
//
// For every problem of the suite (eq. 3 at the request's currents, from its start) and
// every backend
//
//   ipopt        Ipopt, lifted sparse formulation  (solver/backends.h SolveWithIpopt)
//   ipopt-reduced  Ipopt in theta, dense exact Hessian (SolverKind::kIpoptReduced)
//   ipopt-lbfgs  Ipopt, limited-memory Hessian     (SolverKind::kIpoptLbfgs)
//   nlopt        NLopt SLSQP with a plane, L-BFGS in free space (SolveWithNlopt)
//   newton       Newton on the KKT conditions      (kkt/newton.h, a fresh workspace per run,
//                                                   built outside the timed region)
//   scipy-slsqp  benchmarks/scipy_baseline.py under /usr/bin/python3 (one call for the suite)
//
// the harness solves `repeat` times and reports status, iterations, the scaled KKT residual
// of eq. (8), ||theta - theta_best|| (theta_best: the OK result with the smallest residual,
// any backend) and the median, min and max of the wall time. Every row is measured by the
// library's FinishEquilibrium, scipy's too (its multiplier is the least-squares fit of eq. 8,
// as for NLopt). Rules that keep a run bounded and reproducible:
//
//  - every solve gets EquilibriumOptions::max_seconds = BenchOptions::max_seconds;
//  - repeats stop early once their total passes budget_seconds (`runs` says how many ran);
//  - above kTimedStabilityMaxJoints joints the timed runs skip the O(n^3) stability check
//    (check_stability = false) and it is done once afterwards (stability_outside_timing);
//  - SLSQP (NLopt's and scipy's) is skipped above kMaxSlsqpJoints: its dense quasi-Newton
//    subproblem is O(N^3) per iteration (18.7 s a solve at 600 variables); status SKIPPED;
//  - there is no warm-up run: the first run is cold (it shows in the spread, the median of
//    5 leaves it out); glibc's malloc thresholds are fixed for the process (RunSuite, as
//    in equilibrium_bench.cc; CATHPLAN_BENCH_DEFAULT_MALLOC=1 keeps them adaptive) so that
//    a row's times do not depend on the rows before it.
//
// The stability check after the timed runs is done once per distinct point of a problem:
// backends within 1e-6 rad of a point already checked share its verdict.
//
// Growth exponents: least squares of log t on log n over the problems whose model name
// starts with "uniform-rod" (the bundled scaling series), per backend, where it is OK; and
// the same over n >= 100 alone, where fixed costs no longer flatten the curve.
#pragma once

#include <iosfwd>
#include <string>
#include <vector>

#include "benchmarks/harness/bench.pb.h"
#include "cathplan/v1/cathplan.pb.h"
#include "model/model.h"

namespace cathplan::bench {

/// Joints above which the timed runs skip the stability check.
inline constexpr int kTimedStabilityMaxJoints = 60;
/// Joints above which SLSQP (NLopt with a plane, scipy) is skipped.
inline constexpr int kMaxSlsqpJoints = 200;
/// The model-name prefix of the growth series.
inline constexpr char kGrowthSeriesPrefix[] = "uniform-rod";

/// The C++ backends, in table order; "scipy-slsqp" follows them.
const std::vector<std::string>& AllBackends();
inline constexpr char kScipyBackend[] = "scipy-slsqp";

struct BenchOptions {
  std::string suite_dir;             // empty: the bundled suite, DefaultSuiteDir()
  std::vector<std::string> solvers;  // from AllBackends(); empty: all of them
  int repeat = 5;
  std::string out_json, out_csv, plot;  // empty: not written; plot .svg or .png
  bool progress = true;                 // a progress bar on stderr
  bool scipy = true;                    // run the scipy baseline (if /usr/bin/python3 has it)
  double max_seconds = 20.0;            // each solve's time limit (s)
  double budget_seconds = 10.0;         // one backend's repeats on one problem (s)
  std::string python = "/usr/bin/python3";

  /// Names the bad field in *why.
  bool IsValid(std::string* why) const;
};

/// benchmarks/suite of the source tree this was built from.
std::string DefaultSuiteDir();
/// benchmarks/scipy_baseline.py of the source tree this was built from.
std::string ScipyScriptPath();

/// One problem: an EquilibriumRequest JSON with its model inline, or a plain Model JSON
/// (currents zero); the start is the request's start_theta, or straight.
struct Problem {
  std::string name;  // the file name without .json
  std::string file;
  v1::Model proto;
  Model model;
  VectorXd u, start;
  bool growth_series = false;
};

/// Reads and validates one problem file; on failure *error names the file and the field.
bool LoadProblem(const std::string& path, Problem* problem, std::string* error);

/// Every *.json in `dir` (not recursive), in natural order of their names ("n9" < "n25",
/// "paper-contact" < "paper-contact-mixed").
bool LoadSuite(const std::string& dir, std::vector<Problem>* problems, std::string* error);

/// Runs the suite. `progress`, when not null, receives the progress bar. False with *error
/// only for bad options.
bool RunSuite(const BenchOptions& options, const std::vector<Problem>& problems,
              BenchReport* report, std::string* error, std::ostream* progress = nullptr);

/// The terminal table: one row per problem and backend, then the growth exponents and the
/// median speed ratios against scipy.
std::string FormatTable(const BenchReport& report);

/// problem,joints,backend,method,status,iterations,kkt_residual,distance_to_best,median_ms,
/// min_ms,max_ms,runs,speedup_vs_scipy,stable,in_contact,contact_force,energy,message
std::string FormatCsv(const BenchReport& report);

/// Time against n on log-log axes per backend with the fitted exponent in the legend, and
/// time against the KKT residual, with gnuplot into `path` (.svg or .png).
bool PlotReport(const BenchReport& report, const std::string& path, std::string* why);

/// The whole command: load, run, print the table to `out`, write the files; diagnostics
/// and the progress bar to `err`. 0 on success, 1 when a plot fails, 2 on bad input.
int RunBench(const BenchOptions& options, std::ostream& out, std::ostream& err);
int RunBench(const BenchOptions& options);

}  // namespace cathplan::bench
