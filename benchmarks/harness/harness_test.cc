// The harness on small suites written to a temporary folder and on the bundled one: the
// table's and the CSVs' columns; one rule for OK, checked against an independent
// computation of the residual, the feasibility and the reduced Hessian at every row's
// point; a backend that stops early labelled INACCURATE, its speed-up not counted;
// identical results (times apart) from run to run; and bad input named.
#include "benchmarks/harness/harness.h"

#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include "kkt/newton.h"
#include "model/kinematics.h"
#include "proto/json.h"
#include "solver/equilibrium.h"

namespace cathplan::bench {
namespace {

namespace fs = std::filesystem;

// Points that meet the tolerance of 1e-11 N m on these rods (k = EI / (L/n) >= 1e-3 N m/rad)
// lie within 1e-8 rad of the equilibrium; 1e-6 rad leaves room for the rest of the
// backends' points, which stop at residuals near 1e-9 (NLopt, SLSQP at their defaults).
constexpr double kSameSolution = 1e-6;
// The library's threshold on the reduced Hessian's smallest eigenvalue, relative to the
// smallest joint stiffness (solver/equilibrium.cc): a stable point clears it.
constexpr double kStableEigenvalue = 1e-10;

const std::vector<std::string> kTableColumns = {"problem", "n", "backend", "status", "said", "iters",
                                                "kkt_residual", "rel_res", "|theta-best|", "median_ms",
                                                "spread_ms", "at_tol_ms", "setting", "vs_scipy"};
const char kCsvHeader[] =
    "problem,joints,backend,method,status,backend_status,iterations,kkt_residual,relative_residual,"
    "contact_gap,distance_to_best,median_ms,min_ms,max_ms,runs,time_to_tolerance_ms,"
    "tolerance_setting,speedup_vs_scipy,stable,in_contact,contact_force,energy,message";
const char kSweepCsvHeader[] =
    "problem,backend,target,setting,status,backend_status,iterations,kkt_residual,median_ms,min_ms,"
    "max_ms,runs";

void SetVec(google::protobuf::RepeatedField<double>* f, std::initializer_list<double> v) {
  f->Clear();
  for (double x : v) f->Add(x);
}

/// tests/fixtures.h UniformRodProto with a dead tip force P L^2 / EI = 2 along +x.
v1::Model Rod(int n) {
  const double L = 0.1, EI = 2e-5, GJ = 1.5e-5, seg = L / n;
  v1::Model m;
  m.set_name("uniform-rod-" + std::to_string(n));
  SetVec(m.mutable_base()->mutable_position(), {0, 0, 0});
  SetVec(m.mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  for (int j = 0; j <= n; ++j) m.add_links()->set_length(j == 0 || j == n ? 0.5 * seg : seg);
  for (int i = 0; i < n; ++i) SetVec(m.add_joints()->mutable_stiffness(), {EI / seg, EI / seg, GJ / seg});
  auto* f = m.add_forces();
  f->set_link(n);
  f->set_distance(m.links(n).length());
  SetVec(f->mutable_force(), {2 * EI / (L * L), 0, 0});
  return m;
}

void Write(const fs::path& path, const std::string& text) { std::ofstream(path) << text; }

std::vector<std::string> SplitCsv(const std::string& line) {
  std::vector<std::string> out(1);
  bool quoted = false;
  for (size_t k = 0; k < line.size(); ++k) {
    const char c = line[k];
    if (quoted && c == '"' && k + 1 < line.size() && line[k + 1] == '"') {
      out.back() += '"';
      ++k;
    } else if (c == '"') {
      quoted = !quoted;
    } else if (c == ',' && !quoted) {
      out.emplace_back();
    } else {
      out.back() += c;
    }
  }
  return out;
}

std::vector<std::string> Words(const std::string& line) {
  std::istringstream is(line);
  std::vector<std::string> w;
  for (std::string s; is >> s;) w.push_back(s);
  return w;
}

/// Everything that depends on the clock: the times, what they decide (runs past the
/// budget), the ratios and the growth fits, and the machine's state.
void ClearTimes(BenchReport* report) {
  report->clear_growth();
  report->clear_load_start();
  report->clear_load_end();
  report->clear_wall_seconds();
  for (ProblemResult& pr : *report->mutable_problems()) {
    for (BackendResult& b : *pr.mutable_backends()) {
      b.clear_median_ms();
      b.clear_min_ms();
      b.clear_max_ms();
      b.clear_runs();
      b.clear_speedup_vs_scipy();
      b.clear_time_to_tolerance_ms();
      for (SweepPoint& s : *b.mutable_sweep()) {
        s.clear_median_ms();
        s.clear_min_ms();
        s.clear_max_ms();
        s.clear_runs();
      }
    }
  }
}

VectorXd Theta(const BackendResult& b) { return Eigen::Map<const VectorXd>(b.theta().data(), b.theta_size()); }

/// The contract's residual at (theta, lambda), computed here from the model's gradients:
/// ||grad U + lambda grad h|| / max(1, ||grad U||).
double Residual(const Problem& p, const VectorXd& theta, double lambda) {
  const int N = p.model.num_dofs();
  Data data(p.model);
  ForwardKinematics(p.model, theta, data);
  ComputeLoads(p.model, p.u, Vec3::Zero(), data);
  VectorXd g(N), a = VectorXd::Zero(N);
  Gradient(p.model, data, g);
  if (p.model.has_surface()) ContactGradient(p.model, data, a);
  return (g + lambda * a).norm() / std::max(1.0, g.norm());
}

double Gap(const Problem& p, const VectorXd& theta) {
  if (!p.model.has_surface()) return 0.0;
  Data data(p.model);
  ForwardKinematics(p.model, theta, data);
  return ContactFunction(p.model, data);
}

/// Stable: the Hessian of the Lagrangian (tip force lambda n) positive definite on the
/// tangent space of the contact (a basis from an SVD of grad h), or on the whole space.
bool Stable(const Problem& p, const VectorXd& theta, double lambda, bool in_contact) {
  const int N = p.model.num_dofs();
  Data data(p.model);
  ForwardKinematics(p.model, theta, data);
  const Vec3 f_tip = in_contact ? Vec3(lambda * p.model.chart->normal) : Vec3::Zero();
  ComputeLoads(p.model, p.u, f_tip, data);
  MatrixXd H(N, N);
  Hessian(p.model, data, H);
  MatrixXd Z = MatrixXd::Identity(N, N);
  if (in_contact) {
    VectorXd a(N);
    ContactGradient(p.model, data, a);
    Eigen::JacobiSVD<MatrixXd> svd(a.transpose(), Eigen::ComputeFullV);
    Z = svd.matrixV().rightCols(N - 1);
  }
  const MatrixXd Hz = Z.transpose() * H * Z;
  double k_min = std::numeric_limits<double>::infinity();
  for (const Vec3& k : p.model.stiffness) k_min = std::min(k_min, k.minCoeff());
  return Eigen::SelfAdjointEigenSolver<MatrixXd>(Hz, Eigen::EigenvaluesOnly).eigenvalues().minCoeff() >
         kStableEigenvalue * k_min;
}

/// Every row against the rule, recomputed here: an OK row's point meets the tolerance, is
/// feasible and stable; an INACCURATE one misses the tolerance or feasibility; and the
/// setting that gave the time to the tolerance is an OK point that meets it.
void ExpectRowsFollowTheRule(const BenchReport& report, const std::vector<Problem>& problems) {
  std::map<std::string, const Problem*> by_name;
  for (const Problem& p : problems) by_name[p.name] = &p;
  const double tol = report.tolerance();
  for (const ProblemResult& pr : report.problems()) {
    ASSERT_TRUE(by_name.count(pr.name())) << pr.name();
    const Problem& p = *by_name[pr.name()];
    for (const BackendResult& b : pr.backends()) {
      SCOPED_TRACE(pr.name() + " " + b.backend() + " " + b.status());
      if (b.status() == kSkipped || b.status() == kError) continue;
      ASSERT_EQ(b.theta_size(), p.model.num_dofs());
      const VectorXd theta = Theta(b);
      const double residual = Residual(p, theta, b.contact_force());
      const double gap = Gap(p, theta);
      EXPECT_NEAR(b.kkt_residual(), residual, 1e-12 * std::max(1.0, residual) + 1e-17);
      const bool accurate = residual <= tol && gap <= kContactTolerance && b.contact_force() >= 0.0;
      if (b.status() == kOk) {
        EXPECT_LE(residual, tol);
        EXPECT_LE(gap, kContactTolerance);
        EXPECT_GE(b.contact_force(), 0.0);
        EXPECT_TRUE(Stable(p, theta, b.contact_force(), b.in_contact()));
      } else if (b.status() == kInaccurate) {
        EXPECT_FALSE(accurate) << "residual " << residual << ", gap " << gap;
      } else {
        EXPECT_EQ(b.status(), kUnstable);
        EXPECT_TRUE(accurate);
        EXPECT_FALSE(Stable(p, theta, b.contact_force(), b.in_contact()));
      }
      if (b.has_time_to_tolerance_ms()) {
        bool found = false;
        for (const SweepPoint& s : b.sweep()) {
          if (s.setting() != b.tolerance_setting()) continue;
          found = true;
          EXPECT_EQ(s.status(), kOk);
          EXPECT_LE(s.kkt_residual(), tol);
          EXPECT_DOUBLE_EQ(s.median_ms(), b.time_to_tolerance_ms());
        }
        EXPECT_TRUE(found) << b.tolerance_setting();
      }
      // Speed-ups compare times at the tolerance, and only those.
      if (b.has_speedup_vs_scipy()) {
        const BackendResult* scipy = nullptr;
        for (const BackendResult& c : pr.backends()) {
          if (c.backend() == kScipyBackend) scipy = &c;
        }
        ASSERT_NE(scipy, nullptr);
        ASSERT_TRUE(b.has_time_to_tolerance_ms());
        ASSERT_TRUE(scipy->has_time_to_tolerance_ms());
        EXPECT_DOUBLE_EQ(b.speedup_vs_scipy(), scipy->time_to_tolerance_ms() / b.time_to_tolerance_ms());
      }
    }
  }
}

class HarnessTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(fs::temp_directory_path() / ("cathplan-harness-test-" + std::to_string(::getpid())));
    fs::create_directories(*dir_ / "suite");
    // A request with a start of its own: a rod pushed sideways onto the plane x = 5 mm
    // (its own model, not the bundled catheter, so that the test does not move with it).
    v1::EquilibriumRequest contact;
    v1::Model* m = contact.mutable_model();
    *m = Rod(6);
    m->set_name("rod-on-plane");
    SetVec(m->mutable_forces(0)->mutable_force(), {0.002, 0, 0});
    auto* plane = m->mutable_surface()->mutable_plane();
    SetVec(plane->mutable_point(), {0.005, 0, 0});
    SetVec(plane->mutable_normal(), {-1, 0, 0});
    SetVec(plane->mutable_axis(), {0, 0, 1});
    for (int i = 0; i < 18; ++i) contact.add_start_theta(i % 3 == 1 ? 0.01 : 0.0);
    Write(*dir_ / "suite" / "rod-on-plane.json", proto::PrintJson(contact));
    // A plain Model (currents zero) and a request: the growth series.
    Write(*dir_ / "suite" / "uniform-rod-n5.json", proto::PrintJson(Rod(5)));
    v1::EquilibriumRequest rod;
    *rod.mutable_model() = Rod(10);
    Write(*dir_ / "suite" / "uniform-rod-n10.json", proto::PrintJson(rod));
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(*dir_, ec);
    delete dir_;
  }

  static BenchOptions Options() {
    BenchOptions o;
    o.suite_dir = (*dir_ / "suite").string();
    o.repeat = 2;
    o.sweep_repeat = 1;
    o.sweep.clear();
    o.progress = false;
    return o;
  }

  static fs::path* dir_;
};

fs::path* HarnessTest::dir_ = nullptr;

TEST_F(HarnessTest, TableCsvAndJsonHaveTheirColumnsAndEveryBackendReachesTheTolerance) {
  BenchOptions o = Options();
  o.out_json = (*dir_ / "results.json").string();
  o.out_csv = (*dir_ / "results.csv").string();
  o.sweep_csv = (*dir_ / "sweep.csv").string();
  o.sweep = {1e-6, 1e-9};
  std::ostringstream out, err;
  ASSERT_EQ(RunBench(o, out, err), 0) << err.str();
  EXPECT_EQ(err.str().find('\r'), std::string::npos) << "no progress bar when progress = false";

  BenchReport report;
  {
    std::ifstream f(o.out_json);
    std::stringstream ss;
    ss << f.rdbuf();
    std::string why;
    ASSERT_TRUE(proto::ParseJson(ss.str(), &report, &why)) << why;
  }
  const bool scipy = report.scipy() == "ran";
  if (!scipy) std::cerr << "(the scipy baseline did not run: " << report.scipy() << ")\n";
  std::vector<std::string> backends = AllBackends();
  if (scipy) backends.push_back(kScipyBackend);

  // The table: its header, then one row per problem and backend; the notes name the rule's
  // tolerance and the machine.
  std::istringstream table(out.str());
  std::string line;
  ASSERT_TRUE(std::getline(table, line));
  EXPECT_EQ(Words(line), kTableColumns);
  int rows = 0;
  std::set<std::string> seen;
  while (std::getline(table, line) && line.rfind("status: ", 0) != 0) {
    if (line.empty()) continue;  // between problems
    const std::vector<std::string> w = Words(line);
    EXPECT_EQ(w.size(), kTableColumns.size()) << line;
    if (w.size() > 2) seen.insert(w[2]);
    ++rows;
  }
  EXPECT_EQ(rows, 3 * static_cast<int>(backends.size()));
  EXPECT_EQ(seen, std::set<std::string>(backends.begin(), backends.end()));
  EXPECT_NE(out.str().find("OK when kkt_residual <= 1e-11"), std::string::npos) << out.str();
  EXPECT_NE(out.str().find("machine: "), std::string::npos) << out.str();
  EXPECT_NE(out.str().find("load average"), std::string::npos) << out.str();
  EXPECT_NE(out.str().find("growth exponents"), std::string::npos) << out.str();
  EXPECT_FALSE(report.machine().empty());
  EXPECT_EQ(report.tolerance(), 1e-11);

  // The CSVs: their headers and one complete row per problem and backend (and setting).
  std::ifstream csv(o.out_csv);
  ASSERT_TRUE(std::getline(csv, line));
  EXPECT_EQ(line, kCsvHeader);
  const size_t columns = SplitCsv(kCsvHeader).size();
  int csv_rows = 0;
  while (std::getline(csv, line)) {
    EXPECT_EQ(SplitCsv(line).size(), columns) << line;
    ++csv_rows;
  }
  EXPECT_EQ(csv_rows, 3 * static_cast<int>(backends.size()));
  std::ifstream sweep_csv(o.sweep_csv);
  ASSERT_TRUE(std::getline(sweep_csv, line));
  EXPECT_EQ(line, kSweepCsvHeader);
  int sweep_rows = 0, points = 0;
  while (std::getline(sweep_csv, line)) {
    EXPECT_EQ(SplitCsv(line).size(), SplitCsv(kSweepCsvHeader).size()) << line;
    ++sweep_rows;
  }
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) points += b.sweep_size();
  }
  EXPECT_EQ(sweep_rows, points);

  // Every backend reaches the tolerance on these, tightened where its default stops early,
  // at the same equilibrium; the rows follow the rule.
  ASSERT_EQ(report.problems_size(), 3);
  EXPECT_EQ(report.problems(0).name(), "rod-on-plane");
  EXPECT_EQ(report.problems(1).name(), "uniform-rod-n5");  // natural order: 5 before 10
  EXPECT_EQ(report.problems(2).name(), "uniform-rod-n10");
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(o.suite_dir, &problems, &error)) << error;
  ExpectRowsFollowTheRule(report, problems);
  for (const ProblemResult& pr : report.problems()) {
    EXPECT_FALSE(pr.best_backend().empty()) << pr.name();
    ASSERT_EQ(pr.backends_size(), static_cast<int>(backends.size())) << pr.name();
    for (const BackendResult& b : pr.backends()) {
      SCOPED_TRACE(pr.name() + " " + b.backend());
      EXPECT_TRUE(b.status() == kOk || b.status() == kInaccurate) << b.status() << ": " << b.message();
      EXPECT_EQ(b.backend_status(), "OK") << b.message();
      EXPECT_TRUE(b.has_time_to_tolerance_ms()) << "best residual " << b.best_residual();
      EXPECT_EQ(b.status() == kOk, b.tolerance_setting() == "default");
      ASSERT_TRUE(b.has_distance_to_best());
      EXPECT_LT(b.distance_to_best(), kSameSolution);
      EXPECT_EQ(b.theta_size(), static_cast<int>(3 * pr.joints()));
      EXPECT_TRUE(b.runs_agree());
      EXPECT_GE(b.runs(), 1u);
      EXPECT_GT(b.median_ms(), 0.0);
      EXPECT_LE(b.min_ms(), b.median_ms());
      EXPECT_GE(b.max_ms(), b.median_ms());
      EXPECT_EQ(b.has_speedup_vs_scipy(), scipy && b.backend() != kScipyBackend);
      // The sweep: the default first, then every target asked for.
      ASSERT_GE(b.sweep_size(), 3);
      EXPECT_EQ(b.sweep(0).setting(), "default");
      std::set<double> targets;
      for (const SweepPoint& s : b.sweep()) targets.insert(s.target());
      EXPECT_TRUE(targets.count(1e-6) && targets.count(1e-9)) << b.sweep_size();
      EXPECT_FALSE(b.sweep_truncated());
    }
  }
  EXPECT_TRUE(report.problems(0).backends(0).in_contact());
  // The two rods make the growth series.
  EXPECT_TRUE(report.problems(1).growth_series());
  EXPECT_FALSE(report.problems(0).growth_series());
  ASSERT_EQ(report.growth_size(), static_cast<int>(backends.size()));
  EXPECT_EQ(report.growth(0).points(), 2u);
}

// NLopt's L-BFGS at its defaults stops once max |dU/dtheta_i| <= 1e-8 (its Luksan code's
// fixed test), far above 1e-11 on a free rod: the harness calls that INACCURATE, keeps
// NLopt's own OK beside it, and compares its speed only at a setting that reaches 1e-11.
TEST_F(HarnessTest, ABackendThatStopsEarlyIsInaccurateAndItsSpeedUpIsNotCounted) {
  const fs::path suite = *dir_ / "early";
  fs::create_directories(suite);
  v1::EquilibriumRequest rod;
  *rod.mutable_model() = Rod(12);
  rod.mutable_model()->set_name("free-rod");
  Write(suite / "free-rod.json", proto::PrintJson(rod));
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(suite.string(), &problems, &error)) << error;

  BenchOptions o = Options();
  o.suite_dir = suite.string();
  o.solvers = {"nlopt", "newton"};
  o.sweep.clear();
  o.tighten = false;
  BenchReport plain;
  ASSERT_TRUE(RunSuite(o, problems, &plain, &error)) << error;
  ASSERT_EQ(plain.scipy(), "ran") << "this test compares speeds with the scipy baseline";
  ASSERT_EQ(plain.problems(0).backends_size(), 3);
  const BackendResult& nlopt = plain.problems(0).backends(0);
  const BackendResult& newton = plain.problems(0).backends(1);
  const BackendResult& scipy = plain.problems(0).backends(2);
  ASSERT_EQ(nlopt.backend(), "nlopt");

  // It stopped early: its gradient, computed here, is above the tolerance.
  const double residual = Residual(problems[0], Theta(nlopt), 0.0);
  EXPECT_GT(residual, plain.tolerance());
  EXPECT_EQ(nlopt.status(), kInaccurate);
  EXPECT_EQ(nlopt.backend_status(), "OK");
  // Without the ladder it has no time at the tolerance, so no speed-up, and the table's
  // summary leaves it out while it counts Newton, which is OK.
  EXPECT_FALSE(nlopt.has_time_to_tolerance_ms());
  EXPECT_FALSE(nlopt.has_speedup_vs_scipy());
  EXPECT_EQ(nlopt.tolerance_setting(), "-");
  ASSERT_EQ(newton.status(), kOk);
  const bool scipy_reaches = scipy.has_time_to_tolerance_ms();
  EXPECT_EQ(newton.has_speedup_vs_scipy(), scipy_reaches);
  const std::string table = FormatTable(plain);
  EXPECT_NE(table.find("no OK point at 1e-11 (where the ladder ended; rows that are UNSTABLE at their "
                       "defaults left out):\n  nlopt         free-rod: smallest "),
            std::string::npos)
      << table;
  const size_t summary = table.find("speed against scipy-slsqp");
  if (scipy_reaches) {
    ASSERT_NE(summary, std::string::npos) << table;
    EXPECT_EQ(table.find("  nlopt ", summary), std::string::npos) << table;
    EXPECT_NE(table.find("  newton ", summary), std::string::npos) << table;
  }

  // With the ladder it is timed where it reaches the tolerance, and only there.
  o.tighten = true;
  BenchReport tightened;
  ASSERT_TRUE(RunSuite(o, problems, &tightened, &error)) << error;
  ExpectRowsFollowTheRule(tightened, problems);
  const BackendResult& nlopt2 = tightened.problems(0).backends(0);
  const BackendResult& scipy2 = tightened.problems(0).backends(2);
  EXPECT_EQ(nlopt2.status(), kInaccurate);
  ASSERT_TRUE(nlopt2.has_time_to_tolerance_ms()) << nlopt2.best_residual();
  EXPECT_EQ(nlopt2.tolerance_setting().rfind("kkt_stop=", 0), 0u) << nlopt2.tolerance_setting();
  ASSERT_TRUE(scipy2.has_time_to_tolerance_ms());
  ASSERT_TRUE(nlopt2.has_speedup_vs_scipy());
  EXPECT_DOUBLE_EQ(nlopt2.speedup_vs_scipy(), scipy2.time_to_tolerance_ms() / nlopt2.time_to_tolerance_ms());
}

// The rule itself, on points made to miss one part of it each.
TEST_F(HarnessTest, TheRuleNamesWhatAPointMisses) {
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(Options().suite_dir, &problems, &error)) << error;
  const Problem& rod = problems[2];  // uniform-rod-n10, free space
  ASSERT_EQ(rod.name, "uniform-rod-n10");
  NewtonWorkspace ws(rod.model);
  const EquilibriumResult r = SolveWithNewton(rod.model, rod.u, rod.start, 0.0, EquilibriumOptions(), ws);
  ASSERT_EQ(r.status, Status::kOk);
  int stability_asked = 0;
  const StabilityCheck stable = [&](const VectorXd&, bool, double) {
    ++stability_asked;
    return true;
  };
  const StabilityCheck saddle = [&](const VectorXd&, bool, double) { return false; };

  BackendResult b;
  Judge(rod, r.theta, 0.0, 1e-11, stable, &b);
  EXPECT_EQ(b.status(), kOk);
  EXPECT_EQ(stability_asked, 1);
  // The relative residual, against the elastic moments computed here.
  double elastic = 0.0;
  for (int i = 0; i < rod.model.num_joints(); ++i) {
    elastic += rod.model.stiffness[i].cwiseProduct(r.theta.segment<3>(3 * i)).squaredNorm();
  }
  EXPECT_NEAR(b.relative_residual(), Residual(rod, r.theta, 0.0) / std::sqrt(elastic), 1e-12 * b.relative_residual());
  Judge(rod, r.theta, 0.0, 1e-11, saddle, &b);
  EXPECT_EQ(b.status(), kUnstable);

  // A point 1e-6 rad off: INACCURATE, whatever a backend said, and stability not asked.
  VectorXd off = r.theta;
  off[1] += 1e-6;
  Judge(rod, off, 0.0, 1e-11, stable, &b);
  EXPECT_EQ(b.status(), kInaccurate);
  EXPECT_GT(b.kkt_residual(), 1e-11);
  EXPECT_EQ(stability_asked, 1);
  // The same point against a looser tolerance.
  Judge(rod, off, 0.0, 10 * Residual(rod, off, 0.0), stable, &b);
  EXPECT_EQ(b.status(), kOk);

  // Infeasible: the free equilibrium behind a plane that it crosses (h > 0 at its tip).
  Problem behind = rod;
  // The free side below z = 50 mm; the tip is above.
  behind.model.surface = MakePlane(Vec3(0.0, 0.0, 0.05), Vec3(0.0, 0.0, -1.0));
  behind.model.chart = SurfaceChart{Vec3(0.0, 0.0, 0.05), Vec3(0.0, 0.0, -1.0), Vec3::UnitX(),
                                    Vec3(0.0, 0.0, -1.0).cross(Vec3::UnitX())};
  behind.model.contacts = {{behind.model.num_joints(), behind.model.link_length.back(), "tip"}};
  ASSERT_GT(Gap(behind, r.theta), kContactTolerance);
  ASSERT_LE(Residual(behind, r.theta, 0.0), 1e-11);
  Judge(behind, r.theta, 0.0, 1e-11, stable, &b);
  EXPECT_EQ(b.status(), kInaccurate);

  // A non-finite point.
  VectorXd nan = r.theta;
  nan[0] = std::nan("");
  Judge(rod, nan, 0.0, 1e-11, stable, &b);
  EXPECT_EQ(b.status(), kInaccurate);
}

// The bundled suite up to 100 joints (the larger ones take minutes with Ipopt's exact
// Hessian): every row follows the rule, checked here row by row.
TEST(HarnessSuiteTest, OnTheBundledSuiteEveryOkRowMeetsTheTolerance) {
  std::vector<Problem> all, problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(DefaultSuiteDir(), &all, &error)) << error;
  for (Problem& p : all) {
    if (p.model.num_joints() <= 100) problems.push_back(std::move(p));
  }
  ASSERT_GE(problems.size(), 15u);
  BenchOptions o;
  o.repeat = 1;
  o.sweep_repeat = 1;
  o.sweep.clear();
  o.progress = false;
  BenchReport report;
  ASSERT_TRUE(RunSuite(o, problems, &report, &error)) << error;
  ExpectRowsFollowTheRule(report, problems);
  int ok = 0, inaccurate = 0;
  for (const ProblemResult& pr : report.problems()) {
    for (const BackendResult& b : pr.backends()) {
      ok += b.status() == kOk;
      inaccurate += b.status() == kInaccurate;
    }
  }
  EXPECT_GT(ok, 0);
  EXPECT_GT(inaccurate, 0) << "NLopt's defaults stop early on the free-space problems";
}

// benchmarks/results/results.csv, the run that benchmarks/RESULTS.md shows: every OK row
// meets the tolerance of that run (1e-11) and is feasible and stable; every INACCURATE one
// misses the tolerance or feasibility.
TEST(HarnessSuiteTest, TheCommittedResultsFollowTheRule) {
  const fs::path path = fs::path(DefaultSuiteDir()).parent_path() / "results" / "results.csv";
  std::ifstream f(path);
  ASSERT_TRUE(f) << path;
  std::string line;
  ASSERT_TRUE(std::getline(f, line));
  ASSERT_EQ(line, kCsvHeader);
  const std::vector<std::string> names = SplitCsv(kCsvHeader);
  auto column = [&](const char* name) {
    return static_cast<size_t>(std::find(names.begin(), names.end(), name) - names.begin());
  };
  const double tolerance = BenchOptions().tolerance;
  int ok = 0;
  while (std::getline(f, line)) {
    const std::vector<std::string> c = SplitCsv(line);
    ASSERT_EQ(c.size(), names.size()) << line;
    const std::string status = c[column("status")];
    SCOPED_TRACE(c[column("problem")] + " " + c[column("backend")] + " " + status);
    if (status == kSkipped || status == kError) continue;
    const double residual = std::stod(c[column("kkt_residual")]);
    const double gap = std::stod(c[column("contact_gap")]);
    if (status == kOk) {
      ++ok;
      EXPECT_LE(residual, tolerance);
      EXPECT_LE(gap, kContactTolerance);
      EXPECT_EQ(c[column("stable")], "1");
      EXPECT_EQ(c[column("tolerance_setting")], "default");
    } else if (status == kInaccurate) {
      EXPECT_TRUE(residual > tolerance || gap > kContactTolerance) << residual;
    } else {
      EXPECT_EQ(status, kUnstable);
      EXPECT_LE(residual, tolerance);
    }
    if (!c[column("speedup_vs_scipy")].empty()) {
      EXPECT_FALSE(c[column("time_to_tolerance_ms")].empty());
    }
  }
  EXPECT_GT(ok, 50);
}

TEST_F(HarnessTest, ApartFromTimesTwoRunsGiveIdenticalResults) {
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(Options().suite_dir, &problems, &error)) << error;
  BenchOptions o = Options();
  o.sweep = {1e-8};
  BenchReport first, second;
  ASSERT_TRUE(RunSuite(o, problems, &first, &error)) << error;
  ASSERT_TRUE(RunSuite(o, problems, &second, &error)) << error;
  ClearTimes(&first);
  ClearTimes(&second);
  std::string diff;
  google::protobuf::util::MessageDifferencer differ;
  differ.ReportDifferencesToString(&diff);
  EXPECT_TRUE(differ.Compare(first, second)) << diff;
}

TEST_F(HarnessTest, WithoutPythonTheBaselineIsLeftOutAndTheRunGoesOn) {
  BenchOptions o = Options();
  o.python = "/nonexistent/python3";
  o.solvers = {"newton"};
  std::ostringstream out, err;
  ASSERT_EQ(RunBench(o, out, err), 0) << err.str();
  EXPECT_NE(err.str().find("/nonexistent/python3 not found"), std::string::npos) << err.str();
  EXPECT_EQ(out.str().find(kScipyBackend + std::string("  ")), std::string::npos) << out.str();
  EXPECT_NE(out.str().find("newton"), std::string::npos);

  // A Python without scipy: the script's error line is the reason given.
  const fs::path fake = *dir_ / "python-without-scipy";
  Write(fake, "#!/bin/sh\necho '{\"error\": \"No module named scipy\"}'\nexit 3\n");
  fs::permissions(fake, fs::perms::owner_all);
  o.python = fake.string();
  std::ostringstream out2, err2;
  ASSERT_EQ(RunBench(o, out2, err2), 0) << err2.str();
  EXPECT_NE(err2.str().find("No module named scipy"), std::string::npos) << err2.str();
  EXPECT_NE(out2.str().find("scipy baseline: No module named scipy"), std::string::npos) << out2.str();
}

TEST_F(HarnessTest, BadInputIsExitStatus2NamingTheFileOrFlag) {
  const fs::path bad = *dir_ / "bad";
  fs::create_directories(bad);
  auto run = [&](const BenchOptions& o) {
    std::ostringstream out, err;
    const int rc = RunBench(o, out, err);
    EXPECT_EQ(rc, 2);
    EXPECT_TRUE(out.str().empty());
    return err.str();
  };
  BenchOptions o = Options();
  o.suite_dir = bad.string();
  EXPECT_NE(run(o).find("no problem files"), std::string::npos);

  Write(bad / "broken.json", "{\"model\": {\"links\": [{\"length\": 0.01}], \"joints\": []}}");
  std::string msg = run(o);
  EXPECT_NE(msg.find("broken.json"), std::string::npos) << msg;
  EXPECT_NE(msg.find("model."), std::string::npos) << msg;

  Write(bad / "broken.json", "not json");
  msg = run(o);
  EXPECT_NE(msg.find("broken.json: not a JSON object"), std::string::npos) << msg;

  v1::EquilibriumRequest r;
  *r.mutable_model() = Rod(3);
  SetVec(r.mutable_currents(), {1.0});
  Write(bad / "broken.json", proto::PrintJson(r));
  msg = run(o);
  EXPECT_NE(msg.find("broken.json: currents"), std::string::npos) << msg;

  o = Options();
  o.suite_dir = (*dir_ / "missing").string();
  EXPECT_NE(run(o).find("not a folder"), std::string::npos);
  o = Options();
  o.solvers = {"snopt"};
  EXPECT_NE(run(o).find("--solvers: unknown backend 'snopt'"), std::string::npos);
  o = Options();
  o.plot = (*dir_ / "plot.pdf").string();
  EXPECT_NE(run(o).find("--plot"), std::string::npos);
  o = Options();
  o.accuracy_plot = (*dir_ / "accuracy.eps").string();
  EXPECT_NE(run(o).find("--accuracy-plot: the file must end in .svg or .png"), std::string::npos);
  o = Options();
  o.tolerance = 0.0;
  EXPECT_NE(run(o).find("--tolerance must be a finite number > 0"), std::string::npos);
  o = Options();
  o.sweep = {1e-6, -1.0};
  EXPECT_NE(run(o).find("--sweep: every target must be a finite number > 0"), std::string::npos);
  o = Options();
  o.sweep_csv = (*dir_ / "missing" / "sweep.csv").string();
  EXPECT_NE(run(o).find("--sweep-csv: the folder of"), std::string::npos);
}

TEST(HarnessSuiteTest, TheBundledSuiteLoadsInNaturalOrderWithItsGrowthSeries) {
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(DefaultSuiteDir(), &problems, &error)) << error;
  std::vector<int> series;
  for (const Problem& p : problems) {
    if (p.growth_series) series.push_back(p.model.num_joints());
  }
  EXPECT_EQ(series, (std::vector<int>{9, 25, 50, 100, 200, 500, 1000}));
  EXPECT_GE(problems.size(), 16u);
}

}  // namespace
}  // namespace cathplan::bench
