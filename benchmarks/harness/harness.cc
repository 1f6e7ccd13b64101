#include "benchmarks/harness/harness.h"

#include <malloc.h>  // mallopt (glibc): see FixMallocThresholds()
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
#include <map>
#include <memory>
#include <numeric>
#include <set>
#include <sstream>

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

constexpr char kSkipped[] = "SKIPPED";
constexpr char kError[] = "ERROR";
constexpr char kOk[] = "OK";
// The growth series' large-n fit starts here: below it fixed costs dominate.
constexpr uint32_t kLargeJoints = 100;

// NLopt's rule for the multiplier it does not return (solver/nlopt_solver.cc), used for
// scipy's theta too: within this distance of the plane (m) the least-squares lambda.
constexpr double kMultiplierFitGap = 1e-7;
// The Python model's energy at its theta against the library's: a relative tolerance well
// above the round-off of two summation orders, far below any modelling difference.
constexpr double kEnergyAgreement = 1e-9;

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

std::string Method(const std::string& backend, const Problem& p) {
  if (backend == "ipopt") return "interior point, exact Hessian";
  if (backend == "ipopt-lbfgs") return "interior point, L-BFGS Hessian";
  if (backend == "nlopt") return p.model.has_surface() ? "SLSQP" : "L-BFGS";
  if (backend == "newton") {
    return p.model.num_joints() < kStructuredKktMinJoints ? "Newton-KKT, dense"
                                                          : "Newton-KKT, structured O(n)";
  }
  return "SLSQP (scipy, numpy model)";
}

/// One timed solve: the wall time of the backend call alone (Newton's workspace is built
/// before the clock starts, as a caller that keeps one would).
EquilibriumResult SolveOnce(const std::string& backend, const Problem& p,
                            const EquilibriumOptions& options, double* seconds) {
  EquilibriumResult r;
  if (backend == "newton") {
    NewtonWorkspace ws(p.model);
    const auto t0 = Clock::now();
    r = SolveWithNewton(p.model, p.u, p.start, 0.0, options, ws);
    *seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return r;
  }
  EquilibriumOptions o = options;
  o.solver = backend == "ipopt-lbfgs" ? SolverKind::kIpoptLbfgs : SolverKind::kIpopt;
  const auto t0 = Clock::now();
  r = backend == "nlopt" ? SolveWithNlopt(p.model, p.u, p.start, o) : SolveWithIpopt(p.model, p.u, p.start, o);
  *seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return r;
}

void FillOutcome(const EquilibriumResult& r, BackendResult* b) {
  b->set_status(StatusName(r.status));
  b->set_message(r.message);
  b->set_iterations(static_cast<uint32_t>(std::max(0, r.iterations)));
  b->set_kkt_residual(r.kkt_residual);
  b->set_in_contact(r.in_contact);
  b->set_contact_force(r.contact_force);
  b->set_energy(r.energy);
  b->set_stable(r.stable);
  b->clear_theta();
  for (int i = 0; i < r.theta.size(); ++i) b->add_theta(r.theta[i]);
}

void FillTimes(const std::vector<double>& seconds, BackendResult* b) {
  b->set_runs(static_cast<uint32_t>(seconds.size()));
  b->set_median_ms(1e3 * Median(seconds));
  b->set_min_ms(1e3 * *std::min_element(seconds.begin(), seconds.end()));
  b->set_max_ms(1e3 * *std::max_element(seconds.begin(), seconds.end()));
}

/// glibc adapts its mmap and trim thresholds to what it has seen freed, so a backend's first
/// runs page-fault fresh memory that later runs reuse (NLopt's L-BFGS work array: 35 ms
/// against 0.3 ms at n = 100), and a row's times depend on the rows before it. Fixed
/// thresholds, as in equilibrium_bench.cc, leave only the first run cold;
/// CATHPLAN_BENCH_DEFAULT_MALLOC=1 keeps glibc's adaptive behaviour.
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

/// The stability of the points of one problem, checked once each: a backend whose theta
/// lies within kSamePoint of a point already checked (and on the same side of the
/// contact) shares its verdict. The check is a dense O(n^3) eigenvalue problem, ~7 s at
/// n = 1000, and the backends' solutions agree far more closely than this.
constexpr double kSamePoint = 1e-6;  // rad, ||theta - theta_checked||_2

class StabilityCache {
 public:
  /// `r` converged (status kOk from a run without the check): fills stable and status.
  void Check(const Problem& p, const EquilibriumOptions& timed, EquilibriumResult* r) {
    for (const EquilibriumResult& c : checked_) {
      if (c.in_contact == r->in_contact && (c.theta - r->theta).norm() <= kSamePoint) {
        r->stable = c.stable;
        r->status = c.status;
        if (!c.stable) r->message = c.message;
        return;
      }
    }
    EquilibriumOptions check = timed;
    check.check_stability = true;
    Data data(p.model);
    FinishEquilibrium(p.model, p.u, r->theta, r->lambda(), true, check, data, r);
    checked_.push_back(*r);
  }

 private:
  std::vector<EquilibriumResult> checked_;
};

bool Skipped(const BackendResult& b) { return b.status() == kSkipped || b.status() == kError; }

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
      << " --max-seconds " << options.max_seconds << " --budget-seconds " << options.budget_seconds;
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

/// scipy's theta measured as every other row: lambda fitted as for NLopt, then the
/// library's FinishEquilibrium (stability included; n <= kMaxSlsqpJoints keeps it cheap).
void FillScipyRow(const Problem& p, const ScipyLine& line, const EquilibriumOptions& options,
                  BackendResult* b) {
  const int N = p.model.num_dofs();
  b->set_iterations(line.iterations());
  if (line.theta_size() != N) {
    b->set_status(line.status() == "INVALID_REQUEST" ? line.status() : kError);
    b->set_message(line.message().empty() ? "the baseline returned " + std::to_string(line.theta_size()) +
                                                " numbers for theta, not " + std::to_string(N)
                                          : line.message());
    return;
  }
  const VectorXd theta = Eigen::Map<const VectorXd>(line.theta().data(), N);
  Data data(p.model);
  double lambda = 0.0;
  if (p.model.has_surface()) {
    ForwardKinematics(p.model, theta, data);
    if (std::abs(ContactFunction(p.model, data)) <= kMultiplierFitGap) {
      VectorXd g(N), a(N);
      ComputeLoads(p.model, p.u, Vec3::Zero(), data);
      Gradient(p.model, data, g);
      ContactGradient(p.model, data, a);
      if (a.squaredNorm() > 0.0) lambda = std::max(0.0, -a.dot(g) / a.squaredNorm());
    }
  }
  EquilibriumResult r;
  r.message = line.message();
  r.iterations = static_cast<int>(line.iterations());
  EquilibriumOptions o = options;
  o.check_stability = true;
  VectorXd lambdas = VectorXd::Zero(p.model.num_contacts());
  if (lambdas.size() > 0) lambdas[0] = lambda;  // the baseline models the tip's contact only
  FinishEquilibrium(p.model, p.u, theta, lambdas, line.status() == kOk, o, data, &r);
  FillOutcome(r, b);
  if (std::abs(line.energy() - r.energy) > kEnergyAgreement * std::max(1e-12, std::abs(r.energy))) {
    b->set_message(b->message() + "; the Python model's energy " + Format("%.17g", line.energy()) +
                   " J differs from the library's " + Format("%.17g", r.energy) + " J");
  }
  b->set_runs(line.repeats());
  b->set_median_ms(1e3 * line.seconds());
  b->set_min_ms(1e3 * line.min_seconds());
  b->set_max_ms(1e3 * line.max_seconds());
  b->set_runs_agree(line.runs_agree());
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
    if (b.backend() == kScipyBackend && b.status() == kOk) scipy = &b;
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
    if (scipy && b.backend() != kScipyBackend && b.status() == kOk && b.median_ms() > 0.0) {
      b.set_speedup_vs_scipy(scipy->median_ms() / b.median_ms());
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
        if (b.backend() != name || b.status() != kOk || !(b.median_ms() > 0.0)) continue;
        x.push_back(std::log(static_cast<double>(pr.joints())));
        y.push_back(std::log(b.median_ms()));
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

}  // namespace

const std::vector<std::string>& AllBackends() {
  static const std::vector<std::string> names = {"ipopt", "ipopt-lbfgs", "nlopt", "newton"};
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
  std::set<std::string> seen;
  for (const std::string& s : solvers) {
    const auto& all = AllBackends();
    if (std::find(all.begin(), all.end(), s) == all.end()) {
      *why = "--solvers: unknown backend '" + s + "' (expected ipopt, ipopt-lbfgs, nlopt, newton; " +
             "the scipy baseline is on unless --no-scipy)";
      return false;
    }
    if (!seen.insert(s).second) {
      *why = "--solvers: '" + s + "' is given twice";
      return false;
    }
  }
  if (!plot.empty()) {
    const std::string ext = fs::path(plot).extension().string();
    if (ext != ".svg" && ext != ".png") {
      *why = "--plot: the file must end in .svg or .png (got '" + plot + "')";
      return false;
    }
  }
  for (const auto& [flag, path] : {std::pair<const char*, const std::string*>{"--out", &out_json},
                                   {"--csv", &out_csv}, {"--plot", &plot}}) {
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
  const std::vector<std::string>& backends = options.solvers.empty() ? AllBackends() : options.solvers;
  report->Clear();
  report->set_suite(options.suite_dir.empty() ? DefaultSuiteDir() : options.suite_dir);
  report->set_repeat(static_cast<uint32_t>(options.repeat));
  report->set_max_seconds(options.max_seconds);
  report->set_budget_seconds(options.budget_seconds);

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
    StabilityCache stability;

    for (const std::string& backend : backends) {
      bar.Show(p.name + " " + backend);
      BackendResult* b = pr->add_backends();
      b->set_backend(backend);
      b->set_method(Method(backend, p));
      if (backend == "nlopt" && p.model.has_surface() && p.model.num_joints() > kMaxSlsqpJoints) {
        b->set_status(kSkipped);
        b->set_message("SLSQP is O(N^3) per iteration: skipped above " + std::to_string(kMaxSlsqpJoints) + " joints");
        bar.Step();
        continue;
      }
      std::vector<double> seconds;
      EquilibriumResult first;
      bool agree = true;
      double total = 0.0;
      for (int k = 0; k < options.repeat; ++k) {
        double s = 0.0;
        EquilibriumResult r = SolveOnce(backend, p, timed, &s);
        seconds.push_back(s);
        total += s;
        if (k == 0) {
          first = std::move(r);
        } else {
          agree = agree && r.status == first.status && r.iterations == first.iterations &&
                  r.theta.size() == first.theta.size() && r.theta == first.theta;
        }
        if (total >= options.budget_seconds) break;
      }
      if (large && first.status == Status::kOk) {
        // Converged (the timed runs skipped the check): the reduced Hessian, once.
        stability.Check(p, timed, &first);
        b->set_stability_outside_timing(true);
      }
      FillOutcome(first, b);
      FillTimes(seconds, b);
      b->set_runs_agree(agree);
      bar.Step();
    }

    if (with_scipy) {
      BackendResult* b = pr->add_backends();
      b->set_backend(kScipyBackend);
      b->set_method(Method(kScipyBackend, p));
      const auto it = scipy.by_file.find(p.file);
      if (p.model.num_joints() > kMaxSlsqpJoints) {
        b->set_status(kSkipped);
        b->set_message("SLSQP is O(N^3) per iteration: skipped above " + std::to_string(kMaxSlsqpJoints) + " joints");
      } else if (it == scipy.by_file.end()) {
        b->set_status(kError);
        b->set_message("no result from the baseline");
      } else {
        FillScipyRow(p, it->second, timed, b);
      }
    }
    Compare(pr);
  }
  bar.Done();
  std::vector<std::string> fitted = backends;
  if (with_scipy) fitted.push_back(kScipyBackend);
  FitGrowth(report, fitted);
  return true;
}

std::string FormatTable(const BenchReport& report) {
  const std::vector<std::string> header = {"problem", "n", "backend", "status", "iters", "kkt_residual",
                                           "|theta-best|", "median_ms", "spread_ms", "vs_scipy"};
  std::vector<std::vector<std::string>> rows;
  bool footnote = false;
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      std::vector<std::string> row = {pr.name(), std::to_string(pr.joints()), b.backend(),
                                      b.status() + (b.stability_outside_timing() ? "*" : "")};
      footnote = footnote || b.stability_outside_timing();
      if (Skipped(b)) {
        row.insert(row.end(), {"-", "-", "-", "-", "-", "-"});
      } else {
        row.push_back(std::to_string(b.iterations()));
        row.push_back(Format("%.1e", b.kkt_residual()));
        row.push_back(b.has_distance_to_best() ? Format("%.1e", b.distance_to_best()) : "-");
        row.push_back(Ms(b.median_ms()));
        row.push_back(Ms(b.min_ms()) + "-" + Ms(b.max_ms()) + (b.runs() < report.repeat() ? " (" + std::to_string(b.runs()) + ")" : ""));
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
      const bool left = c == 0 || c == 2 || c == 3;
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
  os << "\nmedian and spread (min-max) of " << report.repeat() << " runs, wall time in ms"
     << " (fewer runs, in parentheses, past " << report.budget_seconds() << " s); |theta-best|: "
     << "distance to the OK result with the smallest KKT residual; vs_scipy: scipy's median / "
     << "the backend's, both OK.\n";
  if (footnote) {
    os << "*: n > " << kTimedStabilityMaxJoints << ": the timed runs skip the stability check"
       << " (check_stability = false); it was done once after them.\n";
  }
  os << "scipy baseline: " << report.scipy() << "\n";
  if (report.growth_size() > 0) {
    os << "\ngrowth exponents, time ~ c n^p (least squares on log t vs log n, " << kGrowthSeriesPrefix
       << " problems where OK):\n";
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
  // The speed ratio against scipy per backend, over the problems where both are OK.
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
    os << "\nspeed against scipy-slsqp (scipy median / backend median, same run):\n";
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
  os << "problem,joints,backend,method,status,iterations,kkt_residual,distance_to_best,median_ms,"
        "min_ms,max_ms,runs,speedup_vs_scipy,stable,in_contact,contact_force,energy,message\n";
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      os << Csv(pr.name()) << "," << pr.joints() << "," << b.backend() << "," << Csv(b.method()) << ","
         << b.status() << ",";
      if (Skipped(b)) {
        os << ",,,,,,,,,,,,";
      } else {
        os << b.iterations() << "," << b.kkt_residual() << ",";
        if (b.has_distance_to_best()) os << b.distance_to_best();
        os << "," << b.median_ms() << "," << b.min_ms() << "," << b.max_ms() << "," << b.runs() << ",";
        if (b.has_speedup_vs_scipy()) os << b.speedup_vs_scipy();
        os << "," << (b.stable() ? 1 : 0) << "," << (b.in_contact() ? 1 : 0) << "," << b.contact_force()
           << "," << b.energy() << ",";
      }
      os << Csv(b.message()) << "\n";
    }
  }
  return os.str();
}

bool PlotReport(const BenchReport& report, const std::string& path, std::string* why) {
  const std::string ext = fs::path(path).extension().string();
  std::string terminal;
  if (ext == ".svg") {
    terminal = "svg size 1200,500 dynamic enhanced background rgb 'white' font 'Sans,12'";
  } else if (ext == ".png") {
    terminal = "pngcairo size 1200,500 enhanced font 'Sans,10'";
  } else {
    *why = "--plot: the file must end in .svg or .png (got '" + path + "')";
    return false;
  }
  const fs::path dir = MakePlotDirectory("bench-plot");

  std::vector<std::string> names = AllBackends();
  names.push_back(kScipyBackend);
  const std::map<std::string, std::string> color = {{"ipopt", "#1f77b4"}, {"ipopt-lbfgs", "#ff7f0e"},
                                                    {"nlopt", "#2ca02c"}, {"newton", "#d62728"},
                                                    {kScipyBackend, "#9467bd"}};
  std::ostringstream growth_plot, accuracy_plot;
  for (size_t k = 0; k < names.size(); ++k) {
    const std::string& name = names[k];
    const fs::path gfile = dir / ("growth" + std::to_string(k) + ".dat");
    const fs::path afile = dir / ("accuracy" + std::to_string(k) + ".dat");
    int gpoints = 0, apoints = 0;
    {
      std::ofstream g(gfile), a(afile);
      g.precision(10);
      a.precision(10);
      for (const ProblemResult& pr : report.problems()) {
        for (const BackendResult& b : pr.backends()) {
          if (b.backend() != name || Skipped(b)) continue;
          // A residual of exactly 0 has no place on a log axis: draw it at 1e-20.
          a << std::max(b.kkt_residual(), 1e-20) << " " << b.median_ms() << " " << (b.status() == kOk ? 1 : 0) << "\n";
          ++apoints;
          if (pr.growth_series() && b.status() == kOk) {
            g << pr.joints() << " " << b.median_ms() << "\n";
            ++gpoints;
          }
        }
      }
    }
    const std::string c = color.at(name);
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
    if (apoints > 0) {
      accuracy_plot << (accuracy_plot.tellp() > 0 ? ", " : "") << "'" << afile.string()
                    << "' using 1:($3==1?$2:1/0) with points pt 7 ps 0.8 lc rgb '" << c << "' title '"
                    << name << "', '" << afile.string()
                    << "' using 1:($3==0?$2:1/0) with points pt 6 ps 0.8 lc rgb '" << c << "' notitle";
    }
  }
  std::ostringstream gp;
  gp << "set encoding utf8\nset terminal " << terminal << "\nset output '" << path << "'\n"
     << "set multiplot layout 1,2 title 'cathplan bench: median of up to " << report.repeat()
     << " runs per problem and backend'\n"
     << "set grid\nset logscale xy\nset format y '10^{%L}'\nset ylabel 'median time (ms)'\n"
     << "set title 'time against n: uniform rod, tip force P L^2/EI = 2'\n"
     << "set xlabel 'joints n'\nset key top left\n";
  if (growth_plot.tellp() > 0) {
    gp << "plot " << growth_plot.str() << "\n";
  } else {
    gp << "set xrange [1:10]\nset yrange [1:10]\nset label 1 'no " << kGrowthSeriesPrefix
       << " problems' at graph 0.5,0.5 center\nplot 1/0 notitle\nunset label 1\nset autoscale\n";
  }
  gp << "set title 'time against accuracy: every problem (open: not OK)'\n"
     << "set xlabel 'KKT residual of eq. (8)'\nset format x '10^{%L}'\nset key top right\n";
  if (accuracy_plot.tellp() > 0) {
    gp << "plot " << accuracy_plot.str() << "\n";
  } else {
    gp << "set xrange [1:10]\nset yrange [1:10]\nplot 1/0 notitle\n";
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
  if (!options.out_json.empty()) {
    std::ofstream f(options.out_json);
    if (!(f << proto::PrintJson(report) << "\n")) {
      err << "cathplan bench: --out: cannot write '" << options.out_json << "'\n";
      return 2;
    }
  }
  if (!options.out_csv.empty()) {
    std::ofstream f(options.out_csv);
    if (!(f << FormatCsv(report))) {
      err << "cathplan bench: --csv: cannot write '" << options.out_csv << "'\n";
      return 2;
    }
  }
  if (!options.plot.empty()) {
    if (!PlotReport(report, options.plot, &why)) {
      err << "cathplan bench: " << why << "\n";
      return 1;
    }
    err << "cathplan bench: wrote " << options.plot << "\n";
  }
  return 0;
}

int RunBench(const BenchOptions& options) { return RunBench(options, std::cout, std::cerr); }

}  // namespace cathplan::bench
