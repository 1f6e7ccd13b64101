// `cathplan bench`: every equilibrium backend on a suite of problems, judged by one rule,
// timed, and compared with one another and with a scipy SLSQP baseline at equal accuracy.
//
// For every problem of the suite (eq. 3 at the request's currents, from its start) and
// every backend
//
//   ipopt         Ipopt, exact Hessian              (solver/backends.h SolveWithIpopt)
//   ipopt-lbfgs   Ipopt, limited-memory Hessian     (SolverKind::kIpoptLbfgs)
//   nlopt         NLopt SLSQP with a plane, L-BFGS in free space (SolveWithNlopt)
//   nlopt+polish  nlopt at its defaults, then Newton-KKT from its point (a variant of its
//                 own, so that the nlopt rows show NLopt alone)
//   newton        Newton on the KKT conditions      (kkt/newton.h, a fresh workspace per run,
//                                                    built outside the timed region)
//   scipy-slsqp   benchmarks/scipy_baseline.py under /usr/bin/python3 (one call for the suite)
//
// the harness solves `repeat` times at the backend's default settings and reports what it
// returned (its first run): iterations, the scaled KKT residual of eq. (8), ||theta -
// theta_best|| (theta_best: the OK result with the smallest residual, any backend) and the
// median, min and max of the wall time.
//
// One rule says OK (Judge()), applied by the harness to the point every backend returns,
// whatever the backend said of it: the residual, measured by the library's
// FinishEquilibrium on (theta, lambda), at most `tolerance`; the point feasible (h <=
// kContactTolerance, lambda >= 0); and stable (the reduced Hessian, the harness's own dense
// check). A point that misses the tolerance or feasibility is INACCURATE; one that meets
// them at a saddle is UNSTABLE. The backend's own verdict is kept beside (`backend_status`).
// The tolerance is the contract's kkt_residual as it stands, ||grad U + lambda grad h|| /
// max(1, ||grad U||): the scale is 1 for these catheters (||grad U|| ~ 1e-4 N m), so it is
// an absolute tolerance in N m. A relative residual is reported beside it, for information:
// ||grad U + lambda grad h|| / ||K (theta - rest)||, the imbalance of the joint moments as a
// fraction of the elastic moments that carry the load.
//
// Speed at equal accuracy: each backend has one knob, a target t for the residual, passed
// the way it can take one (TargetSetting()):
//
//   ipopt, ipopt-lbfgs  Ipopt's tol = t (default 1e-11, EquilibriumOptions::tolerance)
//   newton              its tolerance = t (default 1e-11)
//   nlopt+polish        Newton's tolerance = t after NLopt at its defaults (default 1e-11)
//   nlopt               NloptAtTarget(): kkt_stop = t (a test on the KKT residual that
//                       NLopt lacks), xtol_rel = 1e-15 as a stall guard, ftol_rel off (for
//                       L-BFGS 1e-20: its Luksan code reads 0 as 1e-14), and the objective
//                       scaled: by 1/mean bending stiffness for SLSQP (its quasi-Newton
//                       matrix starts as the identity), by 1e-7/t for L-BFGS (whose fixed
//                       test max|dF/dtheta| <= 1e-8 would stop it first).
//                       Default: the library's own settings (xtol_rel 1e-12, ftol_rel 1e-15).
//   scipy-slsqp         the same KKT test in a wrapper, ftol = 1e-20 (default: ftol = 1e-14)
//
// The time to the tolerance is the median time of the first of (default, t = tolerance,
// tolerance/10, tolerance/100, tolerance/1000) whose point is OK; the ladder stops at the
// first point that is not INACCURATE, and a backend that gets no OK point "cannot" reach
// the tolerance on that problem. The speed-up columns (vs_scipy) and the growth exponents
// use these times only. A sweep of t (`sweep`, 1e-5 ... 1e-14) gives each problem a curve
// of the residual reached against time per backend (PlotAccuracy()).
//
// Rules that keep a run bounded and reproducible:
//
//  - every solve gets EquilibriumOptions::max_seconds = BenchOptions::max_seconds;
//  - the repeats of one setting stop early once their total passes budget_seconds (`runs`
//    says how many ran); the default gets `repeat` runs, every other setting sweep_repeat;
//  - the sweep's settings beyond the ladder stop once the backend's total time on the
//    problem passes sweep_budget_seconds (`sweep_truncated`);
//  - above kTimedStabilityMaxJoints joints the timed runs skip the O(n^3) stability check
//    (check_stability = false); the harness's own check is always outside the timing;
//  - SLSQP (NLopt's and scipy's) is skipped above kMaxSlsqpJoints: its dense quasi-Newton
//    subproblem is O(N^3) per iteration (18.7 s a solve at 600 variables); status SKIPPED;
//  - there is no warm-up run: the first run is cold (it shows in the spread, the median of
//    5 leaves it out); glibc's malloc thresholds are fixed for the process (RunSuite, as
//    in equilibrium_bench.cc; CATHPLAN_BENCH_DEFAULT_MALLOC=1 keeps them adaptive) so that
//    a row's times do not depend on the rows before it.
//
// The stability check is done once per distinct point of a problem: points within 1e-6
// rad of one already checked (and on the same side of the contact) share its verdict.
//
// Growth exponents: least squares of log t on log n, t the time to the tolerance, over the
// problems whose model name starts with "uniform-rod" (the bundled scaling series), per
// backend, where it reaches the tolerance; and the same over n >= 100 alone, where fixed
// costs no longer flatten the curve.
#pragma once

#include <functional>
#include <iosfwd>
#include <string>
#include <vector>

#include "benchmarks/harness/bench.pb.h"
#include "cathplan/v1/cathplan.pb.h"
#include "model/model.h"
#include "solver/backends.h"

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

/// The harness's statuses: OK, and what the rule says of the rest (Judge()); SKIPPED and
/// ERROR for rows without a point.
inline constexpr char kOk[] = "OK";
inline constexpr char kInaccurate[] = "INACCURATE";
inline constexpr char kUnstable[] = "UNSTABLE";
inline constexpr char kSkipped[] = "SKIPPED";
inline constexpr char kError[] = "ERROR";

/// The ladder of targets after a backend's default: tolerance times these.
inline constexpr double kLadder[] = {1.0, 1e-1, 1e-2, 1e-3};

struct BenchOptions {
  std::string suite_dir;             // empty: the bundled suite, DefaultSuiteDir()
  std::vector<std::string> solvers;  // from AllBackends(); empty: all of them
  int repeat = 5;
  std::string out_json, out_csv, plot;  // empty: not written; plot .svg or .png
  std::string accuracy_plot;            // the time-against-accuracy curves (.svg or .png)
  std::string sweep_csv;                // every measured setting as CSV
  bool progress = true;                 // a progress bar on stderr
  bool scipy = true;                    // run the scipy baseline (if /usr/bin/python3 has it)
  double max_seconds = 20.0;            // each solve's time limit (s)
  double budget_seconds = 10.0;         // the repeats of one setting (s)
  std::string python = "/usr/bin/python3";

  /// The rule's tolerance on the contract's kkt_residual (N m for these catheters).
  double tolerance = 1e-11;
  /// Tighten a backend that misses the tolerance (the ladder); false: defaults only.
  bool tighten = true;
  /// The targets of the time-against-accuracy sweep (empty: no sweep beyond the ladder).
  std::vector<double> sweep = {1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13, 1e-14};
  int sweep_repeat = 3;                 // timed solves per setting other than the default
  double sweep_budget_seconds = 10.0;   // one backend's settings on one problem (s)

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

/// glibc adapts its mmap and trim thresholds to what it has seen freed, so a backend's first
/// runs page-fault fresh memory that later runs reuse (NLopt's L-BFGS work array: 35 ms
/// against 0.3 ms at n = 100), and a row's times depend on the rows before it. Fixed
/// thresholds, as in equilibrium_bench.cc, leave only the first run cold;
/// CATHPLAN_BENCH_DEFAULT_MALLOC=1 keeps glibc's adaptive behaviour. Once per process.
void FixMallocThresholds();

/// NLopt's settings at target t (harness.h, the nlopt row); t = 0: the library's defaults.
NloptStopping NloptAtTarget(const Model& model, double target);

/// The rule: the verdict on one point (theta, lambda) of problem p, measured by the
/// library's FinishEquilibrium. `stable` is asked only of a point that meets the tolerance
/// and is feasible. Fills status (kOk, kInaccurate, kUnstable), kkt_residual,
/// relative_residual, contact_gap, in_contact, contact_force, energy and stable of *out.
using StabilityCheck = std::function<bool(const VectorXd& theta, bool in_contact, double lambda)>;
void Judge(const Problem& p, const VectorXd& theta, double lambda, double tolerance,
           const StabilityCheck& stable, BackendResult* out);

/// The terminal table: one row per problem and backend, then the notes (the rule, the
/// tolerance, the machine), the growth exponents and the speed ratios against scipy.
std::string FormatTable(const BenchReport& report);

/// problem,joints,backend,method,status,backend_status,iterations,kkt_residual,
/// relative_residual,contact_gap,distance_to_best,median_ms,min_ms,max_ms,runs,
/// time_to_tolerance_ms,tolerance_setting,speedup_vs_scipy,stable,in_contact,contact_force,
/// energy,message
std::string FormatCsv(const BenchReport& report);

/// problem,backend,target,setting,status,backend_status,iterations,kkt_residual,median_ms,
/// min_ms,max_ms,runs: every setting measured (the default has target 0).
std::string FormatSweepCsv(const BenchReport& report);

/// Time to the tolerance against n on log-log axes per backend with the fitted exponent in
/// the legend, and the time to the tolerance per problem, with gnuplot into `path`.
bool PlotReport(const BenchReport& report, const std::string& path, std::string* why);

/// One panel per problem: the residual reached against the median time for every setting
/// of each backend (the sweep, in order of its target), the tolerance as a line.
bool PlotAccuracy(const BenchReport& report, const std::string& path, std::string* why);

/// The whole command: load, run, print the table to `out`, write the files; diagnostics
/// and the progress bar to `err`. 0 on success, 1 when a plot fails, 2 on bad input.
int RunBench(const BenchOptions& options, std::ostream& out, std::ostream& err);
int RunBench(const BenchOptions& options);

}  // namespace cathplan::bench
