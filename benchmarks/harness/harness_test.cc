// The harness on a small suite written to a temporary folder: the table's and the CSV's
// columns, every backend at the same solution, identical results (times apart) from run
// to run, and bad input named.
#include "benchmarks/harness/harness.h"

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>

#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include "proto/json.h"

namespace cathplan::bench {
namespace {

namespace fs = std::filesystem;

// The agreement of tests/solver/contact_test.cc: every backend reaches the equilibrium to
// 1e-6 rad (NLopt and SLSQP stop near a KKT residual of 1e-9, Newton and Ipopt far below).
constexpr double kSameSolution = 1e-6;

const std::vector<std::string> kTableColumns = {"problem", "n", "backend", "status", "iters",
                                                "kkt_residual", "|theta-best|", "median_ms",
                                                "spread_ms", "vs_scipy"};
const char kCsvHeader[] =
    "problem,joints,backend,method,status,iterations,kkt_residual,distance_to_best,median_ms,"
    "min_ms,max_ms,runs,speedup_vs_scipy,stable,in_contact,contact_force,energy,message";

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
/// budget), the ratios and the growth fits.
void ClearTimes(BenchReport* report) {
  report->clear_growth();
  for (ProblemResult& pr : *report->mutable_problems()) {
    for (BackendResult& b : *pr.mutable_backends()) {
      b.clear_median_ms();
      b.clear_min_ms();
      b.clear_max_ms();
      b.clear_runs();
      b.clear_speedup_vs_scipy();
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
    o.progress = false;
    return o;
  }

  static fs::path* dir_;
};

fs::path* HarnessTest::dir_ = nullptr;

TEST_F(HarnessTest, TableCsvAndJsonHaveTheirColumnsAndEveryBackendAgrees) {
  BenchOptions o = Options();
  o.out_json = (*dir_ / "results.json").string();
  o.out_csv = (*dir_ / "results.csv").string();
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

  // The table: its header, then one row per problem and backend.
  std::istringstream table(out.str());
  std::string line;
  ASSERT_TRUE(std::getline(table, line));
  EXPECT_EQ(Words(line), kTableColumns);
  int rows = 0;
  std::set<std::string> seen;
  while (std::getline(table, line) && line.rfind("median and spread", 0) != 0) {
    if (line.empty()) continue;  // between problems
    const std::vector<std::string> w = Words(line);
    EXPECT_EQ(w.size(), kTableColumns.size()) << line;
    if (w.size() > 2) seen.insert(w[2]);
    ++rows;
  }
  EXPECT_EQ(rows, 3 * static_cast<int>(backends.size()));
  EXPECT_EQ(seen, std::set<std::string>(backends.begin(), backends.end()));
  EXPECT_NE(out.str().find("growth exponents"), std::string::npos) << out.str();

  // The CSV: the header and one complete row per problem and backend.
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

  // Every backend solves these and reaches the same equilibrium.
  ASSERT_EQ(report.problems_size(), 3);
  EXPECT_EQ(report.problems(0).name(), "rod-on-plane");
  EXPECT_EQ(report.problems(1).name(), "uniform-rod-n5");  // natural order: 5 before 10
  EXPECT_EQ(report.problems(2).name(), "uniform-rod-n10");
  for (const ProblemResult& pr : report.problems()) {
    EXPECT_FALSE(pr.best_backend().empty()) << pr.name();
    ASSERT_EQ(pr.backends_size(), static_cast<int>(backends.size())) << pr.name();
    for (const BackendResult& b : pr.backends()) {
      SCOPED_TRACE(pr.name() + " " + b.backend());
      EXPECT_EQ(b.status(), "OK") << b.message();
      ASSERT_TRUE(b.has_distance_to_best());
      EXPECT_LT(b.distance_to_best(), kSameSolution);
      EXPECT_EQ(b.theta_size(), static_cast<int>(3 * pr.joints()));
      EXPECT_TRUE(b.runs_agree());
      EXPECT_GE(b.runs(), 1u);
      EXPECT_GT(b.median_ms(), 0.0);
      EXPECT_LE(b.min_ms(), b.median_ms());
      EXPECT_GE(b.max_ms(), b.median_ms());
      EXPECT_EQ(b.has_speedup_vs_scipy(), scipy && b.backend() != kScipyBackend);
    }
  }
  EXPECT_TRUE(report.problems(0).backends(0).in_contact());
  // The two rods make the growth series.
  EXPECT_TRUE(report.problems(1).growth_series());
  EXPECT_FALSE(report.problems(0).growth_series());
  ASSERT_EQ(report.growth_size(), static_cast<int>(backends.size()));
  EXPECT_EQ(report.growth(0).points(), 2u);
}

TEST_F(HarnessTest, ApartFromTimesTwoRunsGiveIdenticalResults) {
  std::vector<Problem> problems;
  std::string error;
  ASSERT_TRUE(LoadSuite(Options().suite_dir, &problems, &error)) << error;
  BenchReport first, second;
  ASSERT_TRUE(RunSuite(Options(), problems, &first, &error)) << error;
  ASSERT_TRUE(RunSuite(Options(), problems, &second, &error)) << error;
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
