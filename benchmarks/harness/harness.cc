#include "benchmarks/harness/harness.h"

#include <malloc.h>  // mallopt (glibc): see FixMallocThresholds()
#include <sys/utsname.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <numeric>
#include <set>
#include <sstream>
#include <thread>
#include <tuple>

#include <google/protobuf/struct.pb.h>

#include "kkt/kkt_system.h"
#include "kkt/newton.h"
#include "model/model_io.h"
#include "planner/gnuplot.h"
#include "proto/json.h"
#include "solver/backends.h"
#include "solver/equilibrium.h"

#ifndef CATHPLAN_BENCH_SUITE_DIR
#error "CATHPLAN_BENCH_SUITE_DIR must name the bundled suite (benchmarks/CMakeLists.txt)"
#endif
#ifndef CATHPLAN_BENCH_SCIPY_SCRIPT
#error "CATHPLAN_BENCH_SCIPY_SCRIPT must name benchmarks/scipy_baseline.py"
#endif

namespace cathplan::bench {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

// The harness judges the tip's contact (the suite's problems touch with the tip only): its
// multiplier as the model's vector of contact multipliers.
VectorXd TipLambdas(const Model& model, double lambda) {
  VectorXd l = VectorXd::Zero(model.num_contacts());
  if (l.size() > 0) l[0] = lambda;
  return l;
}

// The growth series' large-n fit starts here: below it fixed costs dominate.
constexpr uint32_t kLargeJoints = 100;

// NLopt's rule for the multiplier it does not return (solver/nlopt_solver.cc), used for
// scipy's theta too: within this distance of the plane (m) the least-squares lambda.
constexpr double kMultiplierFitGap = 1e-7;
// The Python model's energy at its theta against the library's: a relative tolerance well
// above the round-off of two summation orders, far below any modelling difference.
constexpr double kEnergyAgreement = 1e-9;
// NLopt's L-BFGS (Luksan's code) stops once max_i |dF/dtheta_i| <= this, always.
constexpr double kLuksanGradientTest = 1e-8;
// For a target t, NLopt's L-BFGS gets F = (kLuksanGradientTest / (kLuksanMargin t)) U, so
// that its own test would stop it only at |grad U|_inf <= kLuksanMargin t, and the KKT
// test at t (a 2-norm) decides.
constexpr double kLuksanMargin = 0.1;
// The stall guards of NLopt's KKT-test settings: they stop a solve that can no longer
// improve (a target below what round-off allows) long before its evaluation limit. SLSQP
// gets no ftol_rel test; L-BFGS a negligible one, as its Luksan code reads 0 as 1e-14.
constexpr double kNloptStallXtol = 1e-15;
constexpr double kLuksanStallFtol = 1e-20;

/// Natural order: digit runs compare as numbers, so "rod-n9" < "rod-n25".
bool NaturalLess(const std::string& a, const std::string& b) {
  size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      size_t ie = i, je = j;
      while (ie < a.size() && std::isdigit(static_cast<unsigned char>(a[ie]))) ++ie;
      while (je < b.size() && std::isdigit(static_cast<unsigned char>(b[je]))) ++je;
      std::string da = a.substr(i, ie - i), db = b.substr(j, je - j);
      da.erase(0, std::min(da.find_first_not_of('0'), da.size() - 1));
      db.erase(0, std::min(db.find_first_not_of('0'), db.size() - 1));
      if (da.size() != db.size()) return da.size() < db.size();
      if (da != db) return da < db;
      i = ie;
      j = je;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

std::string ShellQuote(const std::string& s) {
  std::string q = "'";
  for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
  return q + "'";
}

std::string Format(const char* fmt, double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, x);
  return buf;
}

/// Milliseconds with three significant digits or so, never in exponent form.
std::string Ms(double ms) {
  if (ms >= 100.0) return Format("%.0f", ms);
  if (ms >= 10.0) return Format("%.1f", ms);
  if (ms >= 1.0) return Format("%.2f", ms);
  return Format("%.3f", ms);
}

std::string Ratio(double r) { return r >= 100.0 ? Format("%.0fx", r) : r >= 10.0 ? Format("%.1fx", r) : Format("%.2fx", r); }

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t k = v.size();
  return k % 2 ? v[k / 2] : 0.5 * (v[k / 2 - 1] + v[k / 2]);
}

/// A target as a map key: three significant digits, so that 1e-11 * 0.1 is 1e-12.
double Canonical(double t) { return std::stod(Format("%.3g", t)); }

/// A list of targets as the command line writes it: "1e-05,1e-06".
std::string TargetList(const std::vector<double>& targets) {
  std::string s;
  for (double t : targets) s += (s.empty() ? "" : ",") + Format("%.3g", t);
  return s;
}

std::string Method(const std::string& backend, const Problem& p) {
  if (backend == "ipopt") return "interior point, exact Hessian";
  if (backend == "ipopt-lbfgs") return "interior point, L-BFGS Hessian";
  if (backend == "nlopt") return p.model.has_surface() ? "SLSQP" : "L-BFGS";
  if (backend == "nlopt+polish") return p.model.has_surface() ? "SLSQP, then Newton-KKT" : "L-BFGS, then Newton-KKT";
  if (backend == "newton") {
    return p.model.num_joints() < kStructuredKktMinJoints ? "Newton-KKT, dense"
                                                          : "Newton-KKT, structured O(n)";
  }
  return "SLSQP (scipy, numpy model)";
}

// ---------------------------------------------------------------------------------------
// Settings: a backend's default, or a target t for the residual (harness.h).

/// The target a backend's default stands for: the library's EquilibriumOptions::tolerance
/// where its knob is that tolerance; 0 (a setting of its own) for NLopt and scipy.
double DefaultTarget(const std::string& backend) {
  if (backend == "nlopt" || backend == kScipyBackend) return 0.0;
  return Canonical(EquilibriumOptions().tolerance);
}

/// The map key of a setting: 0 asks for the default.
double SettingKey(const std::string& backend, double target) {
  return target > 0.0 ? Canonical(target) : DefaultTarget(backend);
}

std::string SettingName(const std::string& backend, double key) {
  if (key == DefaultTarget(backend)) return "default";
  const std::string t = Format("%.2g", key);
  if (backend == "nlopt" || backend == kScipyBackend) return "kkt_stop=" + t;
  if (backend == "nlopt+polish") return "newton_tol=" + t;
  return "tol=" + t;
}

/// One timed solve at setting `key`: the wall time of the backend call alone (Newton's
/// workspace is built before the clock starts, as a caller that keeps one would).
EquilibriumResult SolveOnce(const std::string& backend, const Problem& p, EquilibriumOptions o,
                            double key, double* seconds) {
  EquilibriumResult r;
  if (backend != "nlopt" && key > 0.0) o.tolerance = key;
  if (backend == "newton" || backend == "nlopt+polish") {
    NewtonWorkspace ws(p.model);
    const auto t0 = Clock::now();
    if (backend == "newton") {
      r = SolveWithNewton(p.model, p.u, p.start, 0.0, o, ws);
    } else {
      EquilibriumOptions first = o;
      first.check_stability = false;  // Newton's point is the one that counts
      const EquilibriumResult n = SolveWithNlopt(p.model, p.u, p.start, first);
      r = SolveWithNewton(p.model, p.u, n.theta, n.contact_force, o, ws);
      r.message = "NLopt: " + std::to_string(n.iterations) + " evaluations (" + StatusName(n.status) +
                  "), then Newton: " + std::to_string(r.iterations) + " iterations" +
                  (r.message.empty() ? "" : "; " + r.message);
      r.iterations += n.iterations;
    }
    *seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return r;
  }
  o.solver = backend == "ipopt-lbfgs" ? SolverKind::kIpoptLbfgs : SolverKind::kIpopt;
  const NloptStopping stopping = NloptAtTarget(p.model, backend == "nlopt" ? key : 0.0);
  const auto t0 = Clock::now();
  r = backend == "nlopt" ? SolveWithNlopt(p.model, p.u, p.start, o, stopping)
                         : SolveWithIpopt(p.model, p.u, p.start, o);
  *seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return r;
}

/// The stability of the points of one problem, checked once each: a point within
/// kSamePoint of one already checked (and on the same side of the contact) shares its
/// verdict. The check is a dense O(n^3) eigenvalue problem, ~7 s at n = 1000, and the
/// backends' accurate points agree far more closely than this.
constexpr double kSamePoint = 1e-6;  // rad, ||theta - theta_checked||_2

class StabilityCache {
 public:
  explicit StabilityCache(const Problem& p) : p_(p) {}
  bool Stable(const VectorXd& theta, bool in_contact, double lambda) {
    for (const auto& [point, contact, stable] : checked_) {
      if (contact == in_contact && (point - theta).norm() <= kSamePoint) return stable;
    }
    EquilibriumOptions check;
    check.check_stability = true;
    Data data(p_.model);
    EquilibriumResult r;
    FinishEquilibrium(p_.model, p_.u, theta, TipLambdas(p_.model, lambda), true, check, data, &r);
    checked_.emplace_back(theta, in_contact, r.stable);
    return r.stable;
  }

 private:
  const Problem& p_;
  std::vector<std::tuple<VectorXd, bool, bool>> checked_;
};

bool Skipped(const BackendResult& b) { return b.status() == kSkipped || b.status() == kError; }

// ---------------------------------------------------------------------------------------
// Measured settings.

/// One setting of one backend on one problem: what it returned (its first run) and the
/// times of its runs, with the harness's verdict (status and residuals) in `judged`.
struct Measured {
  double key = 0.0;  // SettingKey
  std::string setting;
  std::string backend_status, message;
  uint32_t iterations = 0;
  VectorXd theta;
  double lambda = 0.0;
  uint32_t runs = 0;
  double median_ms = 0.0, min_ms = 0.0, max_ms = 0.0, total_seconds = 0.0;
  bool runs_agree = true;
  BackendResult judged;
};

/// The settings of one backend on one problem, each measured at most once: by `measure`
/// (the C++ backends, on demand) or as given (scipy's, from the baseline's output).
class Points {
 public:
  using MeasureFn = std::function<Measured(double key, int repeats)>;
  Points(std::string backend, MeasureFn measure) : backend_(std::move(backend)), measure_(std::move(measure)) {}

  void Add(Measured m) {
    total_ += m.total_seconds;
    const double key = m.key;
    points_[key] = std::move(m);
  }
  /// The setting `target` (0: the default); nullptr when it was not measured and cannot be.
  const Measured* At(double target, int repeats) {
    const double key = SettingKey(backend_, target);
    auto it = points_.find(key);
    if (it != points_.end()) return &it->second;
    if (!measure_) return nullptr;
    Add(measure_(key, repeats));
    return &points_.at(key);
  }
  bool Has(double target) const { return points_.count(SettingKey(backend_, target)) > 0; }
  double total_seconds() const { return total_; }
  /// The default first, then the targets from loose to tight.
  std::vector<const Measured*> InOrder() const {
    std::vector<const Measured*> out;
    const double def = DefaultTarget(backend_);
    if (points_.count(def)) out.push_back(&points_.at(def));
    for (auto it = points_.rbegin(); it != points_.rend(); ++it) {
      if (it->first != def) out.push_back(&it->second);
    }
    return out;
  }

 private:
  std::string backend_;
  MeasureFn measure_;
  std::map<double, Measured> points_;
  double total_ = 0.0;
};

void SetTimes(const std::vector<double>& seconds, Measured* m) {
  m->runs = static_cast<uint32_t>(seconds.size());
  m->median_ms = 1e3 * Median(seconds);
  m->min_ms = 1e3 * *std::min_element(seconds.begin(), seconds.end());
  m->max_ms = 1e3 * *std::max_element(seconds.begin(), seconds.end());
  m->total_seconds = std::accumulate(seconds.begin(), seconds.end(), 0.0);
}

/// A C++ backend at one setting: `repeats` timed solves (fewer past budget_seconds), the
/// first one judged.
Measured MeasureCpp(const std::string& backend, const Problem& p, const EquilibriumOptions& timed,
                    double key, int repeats, const BenchOptions& options, StabilityCache& stability) {
  Measured m;
  m.key = key;
  m.setting = SettingName(backend, key);
  std::vector<double> seconds;
  EquilibriumResult first;
  double total = 0.0;
  for (int k = 0; k < repeats; ++k) {
    double s = 0.0;
    EquilibriumResult r = SolveOnce(backend, p, timed, key, &s);
    seconds.push_back(s);
    total += s;
    if (k == 0) {
      first = std::move(r);
    } else {
      m.runs_agree = m.runs_agree && r.status == first.status && r.iterations == first.iterations &&
                     r.theta.size() == first.theta.size() && r.theta == first.theta;
    }
    if (total >= options.budget_seconds) break;
  }
  SetTimes(seconds, &m);
  m.backend_status = StatusName(first.status);
  m.message = first.message;
  m.iterations = static_cast<uint32_t>(std::max(0, first.iterations));
  m.theta = first.theta;
  m.lambda = first.contact_force;
  Judge(p, m.theta, m.lambda, options.tolerance,
        [&](const VectorXd& th, bool c, double l) { return stability.Stable(th, c, l); }, &m.judged);
  return m;
}

/// scipy's lambda, which it does not return: the least-squares fit of eq. (8) within
/// kMultiplierFitGap of the plane, as NLopt's.
double FitMultiplier(const Problem& p, const VectorXd& theta) {
  if (!p.model.has_surface() || theta.size() != p.model.num_dofs() || !theta.allFinite()) return 0.0;
  const int N = p.model.num_dofs();
  Data data(p.model);
  ForwardKinematics(p.model, theta, data);
  if (std::abs(ContactFunction(p.model, data)) > kMultiplierFitGap) return 0.0;
  VectorXd g(N), a(N);
  ComputeLoads(p.model, p.u, Vec3::Zero(), data);
  Gradient(p.model, data, g);
  ContactGradient(p.model, data, a);
  return a.squaredNorm() > 0.0 ? std::max(0.0, -a.dot(g) / a.squaredNorm()) : 0.0;
}

/// The baseline's point at one setting, judged like every other.
Measured MeasureScipy(const Problem& p, double key, const google::protobuf::RepeatedField<double>& theta,
                      double seconds, double min_seconds, double max_seconds, uint32_t repeats,
                      uint32_t iterations, const std::string& status, const std::string& message,
                      bool runs_agree, double tolerance, StabilityCache& stability) {
  Measured m;
  m.key = key;
  m.setting = SettingName(kScipyBackend, key);
  m.backend_status = status;
  m.message = message;
  m.iterations = iterations;
  m.theta = Eigen::Map<const VectorXd>(theta.data(), theta.size());
  m.lambda = FitMultiplier(p, m.theta);
  m.runs = repeats;
  m.median_ms = 1e3 * seconds;
  m.min_ms = 1e3 * min_seconds;
  m.max_ms = 1e3 * max_seconds;
  m.total_seconds = seconds * repeats;
  m.runs_agree = runs_agree;
  Judge(p, m.theta, m.lambda, tolerance,
        [&](const VectorXd& th, bool c, double l) { return stability.Stable(th, c, l); }, &m.judged);
  return m;
}

void AddSweepPoint(const Measured& m, BackendResult* b) {
  SweepPoint* s = b->add_sweep();
  s->set_target(m.key);
  s->set_setting(m.setting);
  s->set_status(m.judged.status());
  s->set_backend_status(m.backend_status);
  s->set_kkt_residual(m.judged.kkt_residual());
  s->set_iterations(m.iterations);
  s->set_runs(m.runs);
  s->set_median_ms(m.median_ms);
  s->set_min_ms(m.min_ms);
  s->set_max_ms(m.max_ms);
}

/// A backend's row: its default, the time to the tolerance (the ladder), then the sweep.
void FillRow(Points& points, const BenchOptions& options, BackendResult* b) {
  const Measured* d = points.At(0.0, options.repeat);
  if (d == nullptr) {
    b->set_status(kError);
    b->set_message("no result at the default settings");
    return;
  }
  const BackendResult& j = d->judged;
  b->set_status(j.status());
  b->set_backend_status(d->backend_status);
  b->set_message(d->message);
  b->set_iterations(d->iterations);
  b->set_kkt_residual(j.kkt_residual());
  b->set_relative_residual(j.relative_residual());
  b->set_contact_gap(j.contact_gap());
  b->set_in_contact(j.in_contact());
  b->set_contact_force(j.contact_force());
  b->set_energy(j.energy());
  b->set_stable(j.stable());
  b->clear_theta();
  for (int i = 0; i < d->theta.size(); ++i) b->add_theta(d->theta[i]);
  b->set_runs(d->runs);
  b->set_median_ms(d->median_ms);
  b->set_min_ms(d->min_ms);
  b->set_max_ms(d->max_ms);
  b->set_runs_agree(d->runs_agree);

  // The time to the tolerance: the default, else the ladder up to its first point that is
  // not INACCURATE.
  const Measured* at = j.status() == kOk ? d : nullptr;
  const Measured* last = d;  // the ladder's end
  const Measured* best = d;  // its smallest residual
  if (at == nullptr && options.tighten && j.status() == kInaccurate) {
    for (double f : kLadder) {
      const Measured* m = points.At(options.tolerance * f, options.sweep_repeat);
      if (m == nullptr) break;
      last = m;
      if (m->judged.kkt_residual() < best->judged.kkt_residual()) best = m;
      if (m->judged.status() == kInaccurate) continue;
      if (m->judged.status() == kOk) at = m;
      break;
    }
  }
  b->set_best_residual(best->judged.kkt_residual());
  if (at != nullptr) {
    b->set_time_to_tolerance_ms(at->median_ms);
    b->set_tolerance_setting(at->setting);
  } else {
    b->set_tolerance_setting("-");
    b->set_tolerance_note(last->judged.status() == kUnstable
                              ? std::string(kUnstable) + " at " + last->setting + " (" +
                                    Format("%.1e", last->judged.kkt_residual()) + ")"
                              : "smallest " + Format("%.1e", best->judged.kkt_residual()) + " (" +
                                    best->setting + ")");
  }

  // The rest of the sweep, within its budget.
  for (double t : options.sweep) {
    if (points.Has(t)) continue;
    if (points.total_seconds() >= options.sweep_budget_seconds) {
      b->set_sweep_truncated(true);
      break;
    }
    if (points.At(t, options.sweep_repeat) == nullptr) {  // scipy's: past its own budget
      b->set_sweep_truncated(true);
      break;
    }
  }
  for (const Measured* m : points.InOrder()) AddSweepPoint(*m, b);
}

class ProgressBar {
 public:
  ProgressBar(std::ostream* out, bool tty, int total) : out_(out), tty_(tty), total_(total) {}
  void Show(const std::string& what) {
    if (!out_) return;
    if (!tty_) {
      *out_ << "cathplan bench: [" << done_ + 1 << "/" << total_ << "] " << what << "\n";
      return;
    }
    constexpr int kWidth = 30;
    const int filled = total_ ? kWidth * done_ / total_ : kWidth;
    *out_ << "\r[" << std::string(filled, '#') << std::string(kWidth - filled, '.') << "] "
          << done_ << "/" << total_ << "  " << what << "\033[K" << std::flush;
  }
  void Step() { ++done_; }
  void Done() {
    if (out_ && tty_) *out_ << "\r\033[K" << std::flush;
  }

 private:
  std::ostream* out_;
  bool tty_;
  int total_;
  int done_ = 0;
};

/// The ladder's targets (when tightening): tolerance times kLadder.
std::vector<double> LadderTargets(const BenchOptions& options) {
  std::vector<double> out;
  if (options.tighten) {
    for (double f : kLadder) out.push_back(Canonical(options.tolerance * f));
  }
  return out;
}

/// The baseline's lines by problem file, or why there are none.
struct ScipyOutcome {
  std::string why;  // empty: it ran
  std::map<std::string, ScipyLine> by_file;
};

ScipyOutcome RunScipy(const BenchOptions& options, const std::vector<const Problem*>& problems,
                      ProgressBar& bar) {
  ScipyOutcome outcome;
  if (::access(options.python.c_str(), X_OK) != 0) {
    outcome.why = options.python + " not found";
    return outcome;
  }
  const std::string script = ScipyScriptPath();
  if (!fs::exists(script)) {
    outcome.why = script + " not found";
    return outcome;
  }
  if (problems.empty()) return outcome;
  const fs::path log = fs::temp_directory_path() / ("cathplan-bench-scipy-" + std::to_string(::getpid()) + ".log");
  std::ostringstream cmd;
  cmd << ShellQuote(options.python) << " " << ShellQuote(script) << " --repeat " << options.repeat
      << " --max-seconds " << options.max_seconds << " --budget-seconds " << options.budget_seconds
      << " --tolerance " << Format("%.17g", options.tolerance) << " --sweep-repeat " << options.sweep_repeat
      << " --sweep-budget-seconds " << options.sweep_budget_seconds;
  const std::vector<double> ladder = LadderTargets(options);
  if (!ladder.empty()) cmd << " --ladder " << TargetList(ladder);
  if (!options.sweep.empty()) cmd << " --sweep " << TargetList(options.sweep);
  for (const Problem* p : problems) cmd << " " << ShellQuote(p->file);
  cmd << " 2>" << ShellQuote(log.string());
  bar.Show(std::string(kScipyBackend) + ": " + problems.front()->name);
  FILE* pipe = ::popen(cmd.str().c_str(), "r");
  if (!pipe) {
    outcome.why = "cannot start " + options.python;
    return outcome;
  }
  std::string line;
  char buf[1 << 16];
  size_t next = 0;
  while (std::fgets(buf, sizeof buf, pipe)) {
    line += buf;
    if (line.empty() || line.back() != '\n') continue;
    ScipyLine l;
    std::string why;
    if (!proto::ParseJson(line, &l, &why)) {
      outcome.why = "unreadable output line (" + why + ")";
    } else if (!l.error().empty()) {
      outcome.why = l.error();
    } else {
      outcome.by_file[l.file()] = l;
      bar.Step();
      if (++next < problems.size()) bar.Show(std::string(kScipyBackend) + ": " + problems[next]->name);
    }
    line.clear();
  }
  const int rc = ::pclose(pipe);
  std::string err;
  {
    std::ifstream f(log);
    std::ostringstream ss;
    ss << f.rdbuf();
    err = ss.str();
  }
  std::error_code ec;
  fs::remove(log, ec);
  if (outcome.why.empty() && rc != 0) {
    outcome.why = "the baseline exited with status " +
                  std::to_string(WIFEXITED(rc) ? WEXITSTATUS(rc) : rc) +
                  (err.empty() ? "" : ": " + err.substr(err.size() > 2000 ? err.size() - 2000 : 0));
  }
  return outcome;
}

/// scipy's row: its points measured as every other row's (lambda fitted as for NLopt,
/// then the harness's rule), the Python model's energy checked against the library's.
void FillScipyRow(const Problem& p, const ScipyLine& line, const BenchOptions& options,
                  StabilityCache& stability, BackendResult* b) {
  const int N = p.model.num_dofs();
  b->set_iterations(line.iterations());
  if (line.theta_size() != N) {
    b->set_status(line.status() == "INVALID_REQUEST" ? line.status() : kError);
    b->set_message(line.message().empty() ? "the baseline returned " + std::to_string(line.theta_size()) +
                                                " numbers for theta, not " + std::to_string(N)
                                          : line.message());
    return;
  }
  Points points(kScipyBackend, nullptr);
  points.Add(MeasureScipy(p, 0.0, line.theta(), line.seconds(), line.min_seconds(), line.max_seconds(),
                          line.repeats(), line.iterations(), line.status(), line.message(), line.runs_agree(),
                          options.tolerance, stability));
  for (const ScipySweepPoint& s : line.sweep()) {
    if (s.theta_size() != N) continue;
    points.Add(MeasureScipy(p, Canonical(s.target()), s.theta(), s.seconds(), s.min_seconds(), s.max_seconds(),
                            s.repeats(), s.iterations(), s.status(), s.message(), s.runs_agree(),
                            options.tolerance, stability));
  }
  FillRow(points, options, b);
  if (std::abs(line.energy() - b->energy()) > kEnergyAgreement * std::max(1e-12, std::abs(b->energy()))) {
    b->set_message(b->message() + "; the Python model's energy " + Format("%.17g", line.energy()) +
                   " J differs from the library's " + Format("%.17g", b->energy()) + " J");
  }
}

/// theta_best, distances and ratios of one problem.
void Compare(ProblemResult* pr) {
  int best = -1;
  for (int k = 0; k < pr->backends_size(); ++k) {
    const BackendResult& b = pr->backends(k);
    if (b.status() == kOk && (best < 0 || b.kkt_residual() < pr->backends(best).kkt_residual())) best = k;
  }
  const BackendResult* scipy = nullptr;
  for (const BackendResult& b : pr->backends()) {
    if (b.backend() == kScipyBackend && b.has_time_to_tolerance_ms()) scipy = &b;
  }
  if (best >= 0) pr->set_best_backend(pr->backends(best).backend());
  const VectorXd theta_best =
      best >= 0 ? VectorXd(Eigen::Map<const VectorXd>(pr->backends(best).theta().data(), pr->backends(best).theta_size()))
                : VectorXd();
  for (BackendResult& b : *pr->mutable_backends()) {
    if (best >= 0 && b.theta_size() == theta_best.size() && !Skipped(b)) {
      const VectorXd theta = Eigen::Map<const VectorXd>(b.theta().data(), b.theta_size());
      b.set_distance_to_best((theta - theta_best).norm());
    }
    // Speed at equal accuracy only: both times are times to the tolerance.
    if (scipy && b.backend() != kScipyBackend && b.has_time_to_tolerance_ms() && b.time_to_tolerance_ms() > 0.0) {
      b.set_speedup_vs_scipy(scipy->time_to_tolerance_ms() / b.time_to_tolerance_ms());
    }
  }
}

/// Least squares slope and intercept of y on x.
std::pair<double, double> FitLine(const std::vector<double>& x, const std::vector<double>& y) {
  const double mx = std::accumulate(x.begin(), x.end(), 0.0) / x.size();
  const double my = std::accumulate(y.begin(), y.end(), 0.0) / y.size();
  double sxy = 0.0, sxx = 0.0;
  for (size_t k = 0; k < x.size(); ++k) {
    sxy += (x[k] - mx) * (y[k] - my);
    sxx += (x[k] - mx) * (x[k] - mx);
  }
  return {sxy / sxx, my - sxy / sxx * mx};
}

void FitGrowth(BenchReport* report, const std::vector<std::string>& backends) {
  for (const std::string& name : backends) {
    std::vector<double> x, y, x_large, y_large;
    std::set<uint32_t> joints;
    for (const ProblemResult& pr : report->problems()) {
      if (!pr.growth_series()) continue;
      for (const BackendResult& b : pr.backends()) {
        if (b.backend() != name || !b.has_time_to_tolerance_ms() || !(b.time_to_tolerance_ms() > 0.0)) continue;
        x.push_back(std::log(static_cast<double>(pr.joints())));
        y.push_back(std::log(b.time_to_tolerance_ms()));
        joints.insert(pr.joints());
        if (pr.joints() >= kLargeJoints) {
          x_large.push_back(x.back());
          y_large.push_back(y.back());
        }
      }
    }
    if (joints.size() < 2) continue;
    const auto [slope, intercept] = FitLine(x, y);
    GrowthFit* fit = report->add_growth();
    fit->set_backend(name);
    fit->set_exponent(slope);
    fit->set_coefficient_ms(std::exp(intercept));
    fit->set_points(static_cast<uint32_t>(x.size()));
    fit->set_min_joints(*joints.begin());
    fit->set_max_joints(*joints.rbegin());
    if (x_large.size() >= 2 && *std::max_element(x_large.begin(), x_large.end()) >
                                   *std::min_element(x_large.begin(), x_large.end())) {
      fit->set_large_n_exponent(FitLine(x_large, y_large).first);
      fit->set_large_n_points(static_cast<uint32_t>(x_large.size()));
    }
  }
}

std::string Csv(const std::string& s) {
  if (s.find_first_of(",\"\n") == std::string::npos) return s;
  std::string q = "\"";
  for (char c : s) q += c == '"' ? std::string("\"\"") : std::string(1, c);
  return q + "\"";
}

bool ParentExists(const std::string& path) {
  const fs::path parent = fs::path(path).parent_path();
  std::error_code ec;
  return parent.empty() || fs::is_directory(parent, ec);
}

/// The first line of a file, or "".
std::string FirstLine(const std::string& path) {
  std::ifstream f(path);
  std::string line;
  std::getline(f, line);
  return line;
}

/// The load averages (1, 5, 15 min) of /proc/loadavg.
std::string LoadAverage() {
  std::istringstream is(FirstLine("/proc/loadavg"));
  std::string a, b, c;
  is >> a >> b >> c;
  return a.empty() ? "unknown" : a + " " + b + " " + c;
}

/// CPU model, logical CPUs and kernel.
std::string Machine() {
  std::string model = "unknown CPU";
  std::ifstream f("/proc/cpuinfo");
  for (std::string line; std::getline(f, line);) {
    if (line.rfind("model name", 0) == 0 && line.find(':') != std::string::npos) {
      model = line.substr(line.find(':') + 2);
      break;
    }
  }
  struct utsname u;
  const std::string kernel = ::uname(&u) == 0 ? std::string(u.sysname) + " " + u.release : "unknown kernel";
  return model + ", " + std::to_string(std::thread::hardware_concurrency()) + " logical CPUs, " + kernel;
}

bool CheckPlotPath(const char* flag, const std::string& path, std::string* why) {
  if (path.empty()) return true;
  const std::string ext = fs::path(path).extension().string();
  if (ext != ".svg" && ext != ".png") {
    *why = std::string(flag) + ": the file must end in .svg or .png (got '" + path + "')";
    return false;
  }
  return true;
}

std::string Terminal(const std::string& path, int width, int height) {
  const std::string ext = fs::path(path).extension().string();
  if (ext == ".svg") {
    return "svg size " + std::to_string(width) + "," + std::to_string(height) +
           " dynamic enhanced background rgb 'white' font 'Sans,12'";
  }
  return "pngcairo size " + std::to_string(width) + "," + std::to_string(height) + " enhanced font 'Sans,10'";
}

const std::map<std::string, std::string>& Colors() {
  static const std::map<std::string, std::string> color = {
      {"ipopt", "#1f77b4"}, {"ipopt-lbfgs", "#ff7f0e"}, {"nlopt", "#2ca02c"},
      {"nlopt+polish", "#8c564b"}, {"newton", "#d62728"}, {kScipyBackend, "#9467bd"}};
  return color;
}

}  // namespace

void FixMallocThresholds() {
  static const bool done = [] {
    const char* keep = std::getenv("CATHPLAN_BENCH_DEFAULT_MALLOC");
    if (keep == nullptr || std::string(keep) != "1") {
      mallopt(M_MMAP_THRESHOLD, 64 << 20);
      mallopt(M_TRIM_THRESHOLD, 256 << 20);
    }
    return true;
  }();
  (void)done;
}

NloptStopping NloptAtTarget(const Model& model, double target) {
  NloptStopping s;
  if (!(target > 0.0)) return s;
  s.kkt_stop = target;
  s.xtol_rel = kNloptStallXtol;
  s.ftol_rel = model.has_surface() ? 0.0 : kLuksanStallFtol;
  if (model.has_surface()) {
    double k = 0.0;
    for (const Vec3& k_i : model.stiffness) k += 0.5 * (k_i[0] + k_i[1]);
    s.objective_scale = model.num_joints() / k;  // 1 / the mean bending stiffness
  } else {
    s.objective_scale = kLuksanGradientTest / (kLuksanMargin * target);
  }
  return s;
}

void Judge(const Problem& p, const VectorXd& theta, double lambda, double tolerance,
           const StabilityCheck& stable, BackendResult* out) {
  const Model& m = p.model;
  out->set_stable(false);
  if (theta.size() != m.num_dofs() || !theta.allFinite() || !std::isfinite(lambda)) {
    out->set_status(kInaccurate);
    out->set_kkt_residual(std::numeric_limits<double>::infinity());
    out->set_relative_residual(std::numeric_limits<double>::infinity());
    return;
  }
  // The residual as the contract defines it, by the library's one implementation of it.
  EquilibriumOptions measure;
  measure.check_stability = false;
  Data data(m);
  EquilibriumResult r;
  FinishEquilibrium(m, p.u, theta, TipLambdas(m, lambda), true, measure, data, &r);
  out->set_kkt_residual(r.kkt_residual);
  out->set_contact_gap(r.contact_gap);
  out->set_in_contact(r.in_contact);
  out->set_contact_force(r.contact_force);
  out->set_energy(r.energy);

  // Beside it, for information: relative to the elastic moments K (theta - rest).
  const int n = m.num_joints();
  double elastic = 0.0;
  for (int i = 0; i < n; ++i) {
    elastic += m.stiffness[i].cwiseProduct(theta.segment<3>(3 * i) - m.rest[i]).squaredNorm();
  }
  elastic = std::sqrt(elastic);
  VectorXd g(m.num_dofs());
  ComputeLoads(m, p.u, Vec3::Zero(), data);
  Gradient(m, data, g);
  const double imbalance = r.kkt_residual * std::max(1.0, g.norm());
  out->set_relative_residual(elastic > 0.0 ? imbalance / elastic
                                           : imbalance > 0.0 ? std::numeric_limits<double>::infinity() : 0.0);

  const bool feasible = (!m.has_surface() || r.contact_gap <= kContactTolerance) && r.contact_force >= 0.0;
  if (!(r.kkt_residual <= tolerance) || !feasible) {
    out->set_status(kInaccurate);
    return;
  }
  out->set_stable(stable(theta, r.in_contact, r.contact_force));
  out->set_status(out->stable() ? kOk : kUnstable);
}

const std::vector<std::string>& AllBackends() {
  static const std::vector<std::string> names = {"ipopt", "ipopt-lbfgs", "nlopt", "nlopt+polish", "newton"};
  return names;
}

std::string DefaultSuiteDir() { return CATHPLAN_BENCH_SUITE_DIR; }
std::string ScipyScriptPath() { return CATHPLAN_BENCH_SCIPY_SCRIPT; }

bool BenchOptions::IsValid(std::string* why) const {
  if (repeat < 1) {
    *why = "--repeat must be >= 1";
    return false;
  }
  if (!(max_seconds > 0.0) || !std::isfinite(max_seconds)) {
    *why = "--max-seconds must be a finite number > 0";
    return false;
  }
  if (!(budget_seconds >= 0.0) || !std::isfinite(budget_seconds)) {
    *why = "--budget-seconds must be a finite number >= 0";
    return false;
  }
  if (!(tolerance > 0.0) || !std::isfinite(tolerance)) {
    *why = "--tolerance must be a finite number > 0";
    return false;
  }
  for (double t : sweep) {
    if (!(t > 0.0) || !std::isfinite(t)) {
      *why = "--sweep: every target must be a finite number > 0 (got " + Format("%g", t) + ")";
      return false;
    }
  }
  if (sweep_repeat < 1) {
    *why = "--sweep-repeat must be >= 1";
    return false;
  }
  if (!(sweep_budget_seconds >= 0.0) || !std::isfinite(sweep_budget_seconds)) {
    *why = "--sweep-budget-seconds must be a finite number >= 0";
    return false;
  }
  std::set<std::string> seen;
  for (const std::string& s : solvers) {
    const auto& all = AllBackends();
    if (std::find(all.begin(), all.end(), s) == all.end()) {
      std::string list;
      for (const std::string& n : all) list += (list.empty() ? "" : ", ") + n;
      *why = "--solvers: unknown backend '" + s + "' (expected " + list +
             "; the scipy baseline is on unless --no-scipy)";
      return false;
    }
    if (!seen.insert(s).second) {
      *why = "--solvers: '" + s + "' is given twice";
      return false;
    }
  }
  if (!CheckPlotPath("--plot", plot, why) || !CheckPlotPath("--accuracy-plot", accuracy_plot, why)) {
    return false;
  }
  for (const auto& [flag, path] : {std::pair<const char*, const std::string*>{"--out", &out_json},
                                   {"--csv", &out_csv}, {"--sweep-csv", &sweep_csv}, {"--plot", &plot},
                                   {"--accuracy-plot", &accuracy_plot}}) {
    if (!path->empty() && !ParentExists(*path)) {
      *why = std::string(flag) + ": the folder of '" + *path + "' does not exist";
      return false;
    }
  }
  return true;
}

bool LoadProblem(const std::string& path, Problem* p, std::string* error) {
  std::ifstream f(path, std::ios::binary);
  if (!f) {
    *error = path + ": cannot read the file";
    return false;
  }
  std::ostringstream ss;
  ss << f.rdbuf();
  const std::string text = ss.str();
  std::string why;
  google::protobuf::Struct doc;
  if (!proto::ParseJson(text, &doc, &why)) {
    *error = path + ": not a JSON object (" + why + ")";
    return false;
  }
  bool is_request = false;
  for (const char* key : {"model", "model_id", "modelId", "currents", "start_theta", "startTheta", "solver"}) {
    is_request = is_request || doc.fields().count(key) > 0;
  }
  *p = Problem();
  p->file = path;
  p->name = fs::path(path).stem().string();
  v1::EquilibriumRequest request;
  if (is_request) {
    if (!proto::ParseJson(text, &request, &why)) {
      *error = path + ": not an EquilibriumRequest (" + why + ")";
      return false;
    }
    if (!request.model_id().empty()) {
      *error = path + ": model_id: a suite's requests carry their model inline (field model)";
      return false;
    }
    if (!request.has_model()) {
      *error = path + ": model: missing (a suite's requests carry their model inline)";
      return false;
    }
    p->proto = request.model();
  } else if (!proto::ParseJson(text, &p->proto, &why)) {
    *error = path + ": neither an EquilibriumRequest nor a Model (" + why + ")";
    return false;
  }
  if (!ModelFromProto(p->proto, &p->model, &why)) {
    *error = path + ": " + (is_request ? "model." : "") + why;
    return false;
  }
  const Model& m = p->model;
  p->u = VectorXd::Zero(m.num_currents());
  p->start = VectorXd::Zero(m.num_dofs());
  if (request.currents_size() > 0) {
    if (!CheckVector(request.currents(), m.num_currents(), "currents", &why)) {
      *error = path + ": " + why;
      return false;
    }
    p->u = Eigen::Map<const VectorXd>(request.currents().data(), m.num_currents());
  }
  if (request.start_theta_size() > 0) {
    if (!CheckVector(request.start_theta(), m.num_dofs(), "start_theta", &why)) {
      *error = path + ": " + why;
      return false;
    }
    p->start = Eigen::Map<const VectorXd>(request.start_theta().data(), m.num_dofs());
  }
  p->growth_series = m.name.rfind(kGrowthSeriesPrefix, 0) == 0;
  return true;
}

bool LoadSuite(const std::string& dir, std::vector<Problem>* problems, std::string* error) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    *error = "--suite " + dir + ": not a folder";
    return false;
  }
  std::vector<std::string> files;
  for (const fs::directory_entry& e : fs::directory_iterator(dir, ec)) {
    if (e.path().extension() == ".json" && e.is_regular_file(ec)) files.push_back(e.path().string());
  }
  if (ec) {
    *error = "--suite " + dir + ": " + ec.message();
    return false;
  }
  if (files.empty()) {
    *error = "--suite " + dir + ": no problem files (*.json)";
    return false;
  }
  std::sort(files.begin(), files.end(), [](const std::string& a, const std::string& b) {
    return NaturalLess(fs::path(a).stem().string(), fs::path(b).stem().string());
  });
  problems->clear();
  for (const std::string& file : files) {
    Problem p;
    if (!LoadProblem(file, &p, error)) return false;
    problems->push_back(std::move(p));
  }
  return true;
}

bool RunSuite(const BenchOptions& options, const std::vector<Problem>& problems,
              BenchReport* report, std::string* error, std::ostream* progress) {
  if (!options.IsValid(error)) return false;
  FixMallocThresholds();
  const auto t_start = Clock::now();
  const std::vector<std::string>& backends = options.solvers.empty() ? AllBackends() : options.solvers;
  report->Clear();
  report->set_suite(options.suite_dir.empty() ? DefaultSuiteDir() : options.suite_dir);
  report->set_repeat(static_cast<uint32_t>(options.repeat));
  report->set_max_seconds(options.max_seconds);
  report->set_budget_seconds(options.budget_seconds);
  report->set_tolerance(options.tolerance);
  report->set_max_gap(kContactTolerance);
  report->set_tighten(options.tighten);
  for (double t : options.sweep) report->add_sweep(t);
  report->set_sweep_repeat(static_cast<uint32_t>(options.sweep_repeat));
  report->set_sweep_budget_seconds(options.sweep_budget_seconds);
  report->set_machine(Machine());
  report->set_load_start(LoadAverage());

  std::vector<const Problem*> for_scipy;
  for (const Problem& p : problems) {
    if (p.model.num_joints() <= kMaxSlsqpJoints) for_scipy.push_back(&p);
  }
  const bool tty = progress == &std::cerr && ::isatty(2);
  ProgressBar bar(progress, tty, static_cast<int>(problems.size() * backends.size() +
                                                  (options.scipy ? for_scipy.size() : 0)));
  ScipyOutcome scipy;
  if (options.scipy) {
    scipy = RunScipy(options, for_scipy, bar);
    report->set_scipy(scipy.why.empty() ? "ran" : scipy.why);
  } else {
    report->set_scipy("not run (--no-scipy)");
  }
  const bool with_scipy = options.scipy && scipy.why.empty();
  const std::string slsqp_skipped =
      "SLSQP is O(N^3) per iteration: skipped above " + std::to_string(kMaxSlsqpJoints) + " joints";

  for (const Problem& p : problems) {
    ProblemResult* pr = report->add_problems();
    pr->set_name(p.name);
    pr->set_file(p.file);
    pr->set_joints(static_cast<uint32_t>(p.model.num_joints()));
    pr->set_has_surface(p.model.has_surface());
    pr->set_growth_series(p.growth_series);
    const bool large = p.model.num_joints() > kTimedStabilityMaxJoints;
    EquilibriumOptions timed;
    timed.max_seconds = options.max_seconds;
    timed.check_stability = !large;
    StabilityCache stability(p);

    for (const std::string& backend : backends) {
      bar.Show(p.name + " " + backend);
      BackendResult* b = pr->add_backends();
      b->set_backend(backend);
      b->set_method(Method(backend, p));
      if ((backend == "nlopt" || backend == "nlopt+polish") && p.model.has_surface() &&
          p.model.num_joints() > kMaxSlsqpJoints) {
        b->set_status(kSkipped);
        b->set_message(slsqp_skipped);
        bar.Step();
        continue;
      }
      Points points(backend, [&](double key, int repeats) {
        return MeasureCpp(backend, p, timed, key, repeats, options, stability);
      });
      FillRow(points, options, b);
      b->set_stability_outside_timing(large);
      bar.Step();
    }

    if (with_scipy) {
      BackendResult* b = pr->add_backends();
      b->set_backend(kScipyBackend);
      b->set_method(Method(kScipyBackend, p));
      const auto it = scipy.by_file.find(p.file);
      if (p.model.num_joints() > kMaxSlsqpJoints) {
        b->set_status(kSkipped);
        b->set_message(slsqp_skipped);
      } else if (it == scipy.by_file.end()) {
        b->set_status(kError);
        b->set_message("no result from the baseline");
      } else {
        FillScipyRow(p, it->second, options, stability, b);
      }
    }
    Compare(pr);
  }
  bar.Done();
  std::vector<std::string> fitted = backends;
  if (with_scipy) fitted.push_back(kScipyBackend);
  FitGrowth(report, fitted);
  report->set_load_end(LoadAverage());
  report->set_wall_seconds(std::chrono::duration<double>(Clock::now() - t_start).count());
  return true;
}

std::string FormatTable(const BenchReport& report) {
  const std::vector<std::string> header = {"problem", "n", "backend", "status", "said", "iters",
                                           "kkt_residual", "rel_res", "|theta-best|", "median_ms",
                                           "spread_ms", "at_tol_ms", "setting", "vs_scipy"};
  std::vector<std::vector<std::string>> rows;
  bool footnote = false;
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      std::vector<std::string> row = {pr.name(), std::to_string(pr.joints()), b.backend(),
                                      b.status() + (b.stability_outside_timing() ? "*" : "")};
      footnote = footnote || b.stability_outside_timing();
      if (Skipped(b)) {
        row.resize(header.size(), "-");
      } else {
        row.push_back(b.backend_status().empty() ? "-" : b.backend_status());
        row.push_back(std::to_string(b.iterations()));
        row.push_back(Format("%.1e", b.kkt_residual()));
        row.push_back(Format("%.1e", b.relative_residual()));
        row.push_back(b.has_distance_to_best() ? Format("%.1e", b.distance_to_best()) : "-");
        row.push_back(Ms(b.median_ms()));
        row.push_back(Ms(b.min_ms()) + "-" + Ms(b.max_ms()) + (b.runs() < report.repeat() ? " (" + std::to_string(b.runs()) + ")" : ""));
        row.push_back(b.has_time_to_tolerance_ms() ? Ms(b.time_to_tolerance_ms()) : "cannot");
        row.push_back(b.tolerance_setting().empty() ? "-" : b.tolerance_setting());
        row.push_back(b.has_speedup_vs_scipy() ? Ratio(b.speedup_vs_scipy()) : "-");
      }
      rows.push_back(row);
    }
  }
  std::vector<size_t> width(header.size());
  for (size_t c = 0; c < header.size(); ++c) {
    width[c] = header[c].size();
    for (const auto& r : rows) width[c] = std::max(width[c], r[c].size());
  }
  std::ostringstream os;
  auto print = [&](const std::vector<std::string>& r) {
    for (size_t c = 0; c < r.size(); ++c) {
      const bool left = c == 0 || c == 2 || c == 3 || c == 4 || c == 12;
      const std::string pad(width[c] - r[c].size(), ' ');
      os << (c ? "  " : "") << (left ? r[c] + (c + 1 < r.size() ? pad : "") : pad + r[c]);
    }
    os << "\n";
  };
  print(header);
  std::string prev;
  for (size_t k = 0; k < rows.size(); ++k) {
    if (k && rows[k][0] != prev) os << "\n";
    prev = rows[k][0];
    print(rows[k]);
  }
  const std::string tol = Format("%.2g", report.tolerance());
  os << "\nstatus: the harness's rule, the same for every backend, on the point it returned at its"
     << " default settings:\n  OK when kkt_residual <= " << tol
     << " (the contract's ||grad U + lambda grad h|| / max(1, ||grad U||); the scale is 1 here, so"
     << " N m),\n  h <= " << Format("%.2g", report.max_gap()) << " m with lambda >= 0, and stable"
     << " (reduced Hessian positive definite, checked by the harness); INACCURATE when it misses\n"
     << "  the tolerance or feasibility, UNSTABLE at a saddle. said: the backend's own verdict."
     << " rel_res: ||grad U + lambda grad h||\n  / ||K (theta - rest)||, for information.\n"
     << "median and spread (min-max) of " << report.repeat() << " runs at the default settings, wall"
     << " time in ms (fewer runs, in parentheses, past " << report.budget_seconds() << " s).\n";
  if (report.tighten()) {
    os << "at_tol_ms: the median time of the first OK setting (" << report.repeat() << " runs of the default, "
       << report.sweep_repeat() << " of the others) of default, then the backend's target t = " << tol;
    for (size_t k = 1; k < std::size(kLadder); ++k) os << ", " << Format("%.2g", report.tolerance() * kLadder[k]);
    os << " (setting: which);\n  cannot: none was OK. vs_scipy: scipy's at_tol_ms / the backend's"
       << " (the same accuracy, the same run).\n";
  } else {
    os << "at_tol_ms: the median time at the default settings where they are OK (--no-tighten);"
       << " vs_scipy: scipy's at_tol_ms / the backend's.\n";
  }
  if (footnote) {
    os << "*: n > " << kTimedStabilityMaxJoints << ": the timed runs skip the library's stability check"
       << " (check_stability = false).\n";
  }
  os << "machine: " << report.machine() << "; load average " << report.load_start() << " at the start, "
     << report.load_end() << " at the end; " << Format("%.0f", report.wall_seconds()) << " s in all.\n";
  os << "scipy baseline: " << report.scipy() << "\n";

  // Where a backend cannot reach the tolerance, even tightened.
  std::map<std::string, std::vector<std::string>> cannot;
  std::vector<std::string> cannot_order;
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      if (Skipped(b) || b.has_time_to_tolerance_ms() || b.status() == kUnstable) continue;
      if (!cannot.count(b.backend())) cannot_order.push_back(b.backend());
      cannot[b.backend()].push_back(pr.name() + ": " + b.tolerance_note());
    }
  }
  if (!cannot_order.empty()) {
    os << "\nno OK point at " << tol << (report.tighten() ? ", tightened" : "")
       << " (where the ladder ended; rows that are UNSTABLE at their defaults left out):\n";
    for (const std::string& name : cannot_order) {
      os << "  " << name << std::string(14 - std::min<size_t>(13, name.size()), ' ');
      for (size_t k = 0; k < cannot[name].size(); ++k) os << (k ? ", " : "") << cannot[name][k];
      os << "\n";
    }
  }
  if (report.growth_size() > 0) {
    os << "\ngrowth exponents of the time to " << tol << ", time ~ c n^p (least squares on log t vs"
       << " log n, " << kGrowthSeriesPrefix << " problems where it reaches it):\n";
    for (const GrowthFit& g : report.growth()) {
      os << "  " << g.backend() << std::string(14 - std::min<size_t>(13, g.backend().size()), ' ')
         << "p = " << Format("%.2f", g.exponent()) << "  (" << g.points() << " points, n = "
         << g.min_joints() << ".." << g.max_joints() << ")";
      if (g.has_large_n_exponent()) {
        os << "   n >= " << kLargeJoints << ": p = " << Format("%.2f", g.large_n_exponent()) << "  ("
           << g.large_n_points() << " points)";
      }
      os << "\n";
    }
  }
  // The speed ratio against scipy per backend, over the problems where both reach the tolerance.
  std::map<std::string, std::vector<double>> ratios;
  std::vector<std::string> order;
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      if (!b.has_speedup_vs_scipy()) continue;
      if (!ratios.count(b.backend())) order.push_back(b.backend());
      ratios[b.backend()].push_back(b.speedup_vs_scipy());
    }
  }
  if (!order.empty()) {
    os << "\nspeed against scipy-slsqp at " << tol << " (scipy's at_tol_ms / the backend's, same run):\n";
    for (const std::string& name : order) {
      const std::vector<double>& r = ratios[name];
      os << "  " << name << std::string(14 - std::min<size_t>(13, name.size()), ' ') << "median "
         << Ratio(Median(r)) << "  (min " << Ratio(*std::min_element(r.begin(), r.end())) << ", max "
         << Ratio(*std::max_element(r.begin(), r.end())) << ", " << r.size() << " problems)\n";
    }
  }
  return os.str();
}

std::string FormatCsv(const BenchReport& report) {
  std::ostringstream os;
  os.precision(17);
  os << "problem,joints,backend,method,status,backend_status,iterations,kkt_residual,relative_residual,"
        "contact_gap,distance_to_best,median_ms,min_ms,max_ms,runs,time_to_tolerance_ms,"
        "tolerance_setting,speedup_vs_scipy,stable,in_contact,contact_force,energy,message\n";
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      os << Csv(pr.name()) << "," << pr.joints() << "," << b.backend() << "," << Csv(b.method()) << ","
         << b.status() << ",";
      if (Skipped(b)) {
        os << ",,,,,,,,,,,,,,,,,";
      } else {
        os << b.backend_status() << "," << b.iterations() << "," << b.kkt_residual() << ","
           << b.relative_residual() << "," << b.contact_gap() << ",";
        if (b.has_distance_to_best()) os << b.distance_to_best();
        os << "," << b.median_ms() << "," << b.min_ms() << "," << b.max_ms() << "," << b.runs() << ",";
        if (b.has_time_to_tolerance_ms()) os << b.time_to_tolerance_ms();
        os << "," << b.tolerance_setting() << ",";
        if (b.has_speedup_vs_scipy()) os << b.speedup_vs_scipy();
        os << "," << (b.stable() ? 1 : 0) << "," << (b.in_contact() ? 1 : 0) << "," << b.contact_force()
           << "," << b.energy() << ",";
      }
      os << Csv(b.message()) << "\n";
    }
  }
  return os.str();
}

std::string FormatSweepCsv(const BenchReport& report) {
  std::ostringstream os;
  os.precision(17);
  os << "problem,backend,target,setting,status,backend_status,iterations,kkt_residual,median_ms,min_ms,"
        "max_ms,runs\n";
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      for (const SweepPoint& s : b.sweep()) {
        os << Csv(pr.name()) << "," << b.backend() << "," << s.target() << "," << s.setting() << ","
           << s.status() << "," << s.backend_status() << "," << s.iterations() << "," << s.kkt_residual()
           << "," << s.median_ms() << "," << s.min_ms() << "," << s.max_ms() << "," << s.runs() << "\n";
      }
    }
  }
  return os.str();
}

bool PlotReport(const BenchReport& report, const std::string& path, std::string* why) {
  if (!CheckPlotPath("--plot", path, why)) return false;
  const fs::path dir = MakePlotDirectory("bench-plot");
  const std::string tol = Format("%.2g", report.tolerance());

  std::vector<std::string> names = AllBackends();
  names.push_back(kScipyBackend);
  std::ostringstream growth_plot, problem_plot, xtics;
  for (int i = 0; i < report.problems_size(); ++i) {
    xtics << (i ? ", " : "") << "'" << report.problems(i).name() << "' " << i + 1;
  }
  for (size_t k = 0; k < names.size(); ++k) {
    const std::string& name = names[k];
    const fs::path gfile = dir / ("growth" + std::to_string(k) + ".dat");
    const fs::path pfile = dir / ("problem" + std::to_string(k) + ".dat");
    int gpoints = 0, ppoints = 0;
    {
      std::ofstream g(gfile), q(pfile);
      g.precision(10);
      q.precision(10);
      for (int i = 0; i < report.problems_size(); ++i) {
        const ProblemResult& pr = report.problems(i);
        for (const BackendResult& b : pr.backends()) {
          if (b.backend() != name || !b.has_time_to_tolerance_ms()) continue;
          q << i + 1 << " " << b.time_to_tolerance_ms() << "\n";
          ++ppoints;
          if (pr.growth_series()) {
            g << pr.joints() << " " << b.time_to_tolerance_ms() << "\n";
            ++gpoints;
          }
        }
      }
    }
    const std::string c = Colors().at(name);
    if (gpoints > 0) {
      std::string title = name;
      for (const GrowthFit& fit : report.growth()) {
        if (fit.backend() != name) continue;
        title += " (n^{" + Format("%.2f", fit.exponent()) + "}";
        if (fit.has_large_n_exponent()) {
          title += "; n^{" + Format("%.2f", fit.large_n_exponent()) + "} for n ≥ " +
                   std::to_string(kLargeJoints);
        }
        title += ")";
        growth_plot << (growth_plot.tellp() > 0 ? ", " : "") << Format("%.10g", fit.coefficient_ms())
                    << "*x**" << Format("%.10g", fit.exponent()) << " with lines dt 2 lw 1.5 lc rgb '" << c
                    << "' notitle";
      }
      growth_plot << (growth_plot.tellp() > 0 ? ", " : "") << "'" << gfile.string()
                  << "' using 1:2 with points pt 7 ps 0.8 lc rgb '" << c << "' title '" << title << "'";
    }
    if (ppoints > 0) {
      problem_plot << (problem_plot.tellp() > 0 ? ", " : "") << "'" << pfile.string()
                   << "' using 1:2 with points pt " << 5 + 2 * k << " ps 0.9 lc rgb '" << c
                   << "' title '" << name << "'";
    }
  }
  std::ostringstream gp;
  gp << "set encoding utf8\nset terminal " << Terminal(path, 1400, 560) << "\nset output '" << path << "'\n"
     << "set multiplot layout 1,2 title 'cathplan bench: time to the KKT residual " << tol
     << " (the harness''s rule), median per problem and backend'\n"
     << "set grid\nset logscale y\nset format y '10^{%L}'\nset ylabel 'time to " << tol << " (ms)'\n"
     << "set logscale x\nset title 'against n: uniform rod, tip force P L^2/EI = 2'\n"
     << "set xlabel 'joints n'\nset key top left\n";
  if (growth_plot.tellp() > 0) {
    gp << "plot " << growth_plot.str() << "\n";
  } else {
    gp << "set xrange [1:10]\nset yrange [1:10]\nset label 1 'no " << kGrowthSeriesPrefix
       << " problems' at graph 0.5,0.5 center\nplot 1/0 notitle\nunset label 1\nset autoscale\n";
  }
  gp << "unset logscale x\nset title 'every problem (no point: it cannot reach " << tol << ")'\n"
     << "set xlabel ''\nset xtics rotate by -50 left font ',9' (" << xtics.str() << ")\n"
     << "set xrange [0.5:" << report.problems_size() + 0.5 << "]\nset key top left font ',10'\n"
     << "set bmargin 9\n";
  if (problem_plot.tellp() > 0) {
    gp << "plot " << problem_plot.str() << "\n";
  } else {
    gp << "set yrange [1:10]\nplot 1/0 notitle\n";
  }
  gp << "unset multiplot\n";
  return RunGnuplot(dir, gp.str(), why);
}

bool PlotAccuracy(const BenchReport& report, const std::string& path, std::string* why) {
  if (!CheckPlotPath("--accuracy-plot", path, why)) return false;
  const int count = std::max(1, report.problems_size());
  const int cols = std::min(4, count), rows = (count + cols - 1) / cols;
  const fs::path dir = MakePlotDirectory("bench-accuracy");
  const std::string tol = Format("%.2g", report.tolerance());
  std::vector<std::string> names = AllBackends();
  names.push_back(kScipyBackend);

  std::ostringstream gp;
  gp << "set encoding utf8\nset terminal " << Terminal(path, 430 * cols, 330 * rows + 60) << "\nset output '"
     << path << "'\nset multiplot layout " << rows << "," << cols << " title 'cathplan bench: the KKT"
     << " residual reached against the median time, a sweep of each backend''s target (open square:"
     << " its default; dashed: " << tol << ")'\n"
     << "set grid\nset logscale xy\nset format y '10^{%L}'\nset format x '10^{%L}'\n"
     << "unset mxtics\nunset mytics\nset ytics 100\n"  // 20 panels: a lighter file
     << "set xlabel 'ms' offset 0,0.5\nset ylabel 'KKT residual' offset 1,0\n";
  for (int i = 0; i < report.problems_size(); ++i) {
    const ProblemResult& pr = report.problems(i);
    std::ostringstream plot;
    for (size_t k = 0; k < names.size(); ++k) {
      const BackendResult* b = nullptr;
      for (const BackendResult& r : pr.backends()) {
        if (r.backend() == names[k] && r.sweep_size() > 0) b = &r;
      }
      if (b == nullptr) continue;
      std::vector<const SweepPoint*> curve;
      const SweepPoint* def = nullptr;
      for (const SweepPoint& s : b->sweep()) {
        if (s.target() > 0.0) curve.push_back(&s);
        if (s.setting() == "default") def = &s;
      }
      std::sort(curve.begin(), curve.end(), [](const SweepPoint* a, const SweepPoint* c) { return a->target() > c->target(); });
      const fs::path file = dir / ("p" + std::to_string(i) + "_" + std::to_string(k) + ".dat");
      {
        std::ofstream f(file);
        f.precision(10);
        // A residual of exactly 0 has no place on a log axis: drawn at 1e-20.
        for (const SweepPoint* s : curve) f << s->median_ms() << " " << std::max(s->kkt_residual(), 1e-20) << "\n";
        f << "\n\n";
        if (def) f << def->median_ms() << " " << std::max(def->kkt_residual(), 1e-20) << "\n";
      }
      const std::string c = Colors().at(names[k]);
      plot << (plot.tellp() > 0 ? ", " : "") << "'" << file.string() << "' index 0 using 1:2 with linespoints pt 7"
           << " ps 0.6 lw 1.2 lc rgb '" << c << "' " << (i == 0 ? "title '" + names[k] + "'" : "notitle");
      if (def) {
        plot << ", '" << file.string() << "' index 1 using 1:2 with points pt 4 ps 1.4 lw 1.5 lc rgb '" << c
             << "' notitle";
      }
    }
    gp << "set title '" << pr.name() << " (n = " << pr.joints() << ")' font ',11'\n";
    gp << (i == 0 ? "set key top right font ',8' samplen 1.5\n" : "unset key\n");
    if (plot.tellp() > 0) {
      gp << "plot " << plot.str() << ", " << Format("%.17g", report.tolerance())
         << " with lines dt 2 lc rgb 'black' notitle\n";
    } else {
      gp << "plot 1/0 notitle\n";
    }
  }
  gp << "unset multiplot\n";
  return RunGnuplot(dir, gp.str(), why);
}

int RunBench(const BenchOptions& options, std::ostream& out, std::ostream& err) {
  std::string why;
  if (!options.IsValid(&why)) {
    err << "cathplan bench: " << why << "\n";
    return 2;
  }
  const std::string dir = options.suite_dir.empty() ? DefaultSuiteDir() : options.suite_dir;
  std::vector<Problem> problems;
  if (!LoadSuite(dir, &problems, &why)) {
    err << "cathplan bench: " << why << "\n";
    return 2;
  }
  BenchReport report;
  if (!RunSuite(options, problems, &report, &why, options.progress ? &err : nullptr)) {
    err << "cathplan bench: " << why << "\n";
    return 2;
  }
  if (options.scipy && report.scipy() != "ran") {
    err << "cathplan bench: the scipy baseline did not run (" << report.scipy() << "); continuing without it\n";
  }
  out << FormatTable(report) << std::flush;
  const std::vector<std::tuple<const char*, const std::string*, std::function<std::string()>>> files = {
      {"--out", &options.out_json, [&] { return proto::PrintJson(report) + "\n"; }},
      {"--csv", &options.out_csv, [&] { return FormatCsv(report); }},
      {"--sweep-csv", &options.sweep_csv, [&] { return FormatSweepCsv(report); }}};
  for (const auto& [flag, path, body] : files) {
    if (path->empty()) continue;
    std::ofstream f(*path);
    if (!(f << body())) {
      err << "cathplan bench: " << flag << ": cannot write '" << *path << "'\n";
      return 2;
    }
  }
  int rc = 0;
  for (const auto& [path, plot] :
       {std::pair<const std::string*, bool (*)(const BenchReport&, const std::string&, std::string*)>{
            &options.plot, &PlotReport},
        {&options.accuracy_plot, &PlotAccuracy}}) {
    if (path->empty()) continue;
    if (!plot(report, *path, &why)) {
      err << "cathplan bench: " << why << "\n";
      rc = 1;
    } else {
      err << "cathplan bench: wrote " << *path << "\n";
    }
  }
  return rc;
}

int RunBench(const BenchOptions& options) { return RunBench(options, std::cout, std::cerr); }

}  // namespace cathplan::bench
