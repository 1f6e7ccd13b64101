// `cathplan_nlopt_study`: which of NLopt's stopping settings reach the harness's tolerance
// on the KKT residual (harness.h), on every problem of a suite up to kMaxSlsqpJoints
// joints. Prints three markdown tables (the residual reached, NLopt's evaluations, the
// median time of --repeat solves) with one column per setting:
//
//   defaults       xtol_rel 1e-12, ftol_rel 1e-15 (the library's)
//   no x/f tests   xtol_rel = ftol_rel = 0: only the evaluation limit and NLopt's own
//                  internal tests stop it (L-BFGS's Luksan code reads them as 1e-16, 1e-14)
//   KKT test       the harness's setting at target = tolerance (NloptAtTarget), unscaled:
//                  kkt_stop, xtol_rel 1e-15 as a stall guard, ftol_rel off (L-BFGS: 1e-20)
//   scaled         the objective scaled as the harness scales it (SLSQP: 1/mean bending
//                  stiffness; L-BFGS: 1e-7 / tolerance), NLopt's tests at their defaults
//   scaled + KKT   both: the harness's setting at target = tolerance
//   + polish       the defaults, then Newton-KKT from NLopt's point (nlopt+polish)
//
//   build/benchmarks/harness/cathplan_nlopt_study [--suite DIR] [--tolerance 1e-11] [--repeat 3]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "benchmarks/harness/harness.h"
#include "kkt/newton.h"
#include "solver/backends.h"

namespace cathplan::bench {
namespace {

struct Setting {
  const char* name;
  bool polish;
  std::function<NloptStopping(const Model&, double tolerance)> stopping;
};

const std::vector<Setting>& Settings() {
  static const std::vector<Setting> settings = {
      {"defaults", false, [](const Model&, double) { return NloptStopping(); }},
      {"no x/f tests", false,
       [](const Model&, double) {
         NloptStopping s;
         s.xtol_rel = s.ftol_rel = 0.0;
         return s;
       }},
      {"KKT test", false,
       [](const Model& m, double t) {
         NloptStopping s = NloptAtTarget(m, t);
         s.objective_scale = 1.0;
         return s;
       }},
      {"scaled", false,
       [](const Model& m, double t) {
         NloptStopping s;
         s.objective_scale = NloptAtTarget(m, t).objective_scale;
         return s;
       }},
      {"scaled + KKT", false, [](const Model& m, double t) { return NloptAtTarget(m, t); }},
      {"+ polish", true, [](const Model&, double) { return NloptStopping(); }},
  };
  return settings;
}

struct Cell {
  double residual = 0.0, ms = 0.0;
  int evaluations = 0;
};

Cell Run(const Problem& p, const Setting& s, double tolerance, int repeat) {
  EquilibriumOptions o;
  o.check_stability = false;
  std::vector<double> ms;
  EquilibriumResult r;
  for (int k = 0; k < repeat; ++k) {
    NewtonWorkspace ws(p.model);
    const auto t0 = std::chrono::steady_clock::now();
    r = SolveWithNlopt(p.model, p.u, p.start, o, s.stopping(p.model, tolerance));
    if (s.polish) {
      const int evaluations = r.iterations;
      r = SolveWithNewton(p.model, p.u, r.theta, r.contact_force, o, ws);
      r.iterations += evaluations;
    }
    ms.push_back(1e3 * std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return {r.kkt_residual, ms[ms.size() / 2], r.iterations};
}

}  // namespace
}  // namespace cathplan::bench

int main(int argc, char** argv) {
  using namespace cathplan::bench;
  CLI::App app{"NLopt's stopping settings against the harness's tolerance"};
  std::string suite;
  double tolerance = BenchOptions().tolerance;
  int repeat = 3;
  app.add_option("--suite", suite, "folder of problem files (default: the bundled suite)");
  app.add_option("--tolerance", tolerance, "the tolerance on the KKT residual")->check(CLI::PositiveNumber);
  app.add_option("--repeat", repeat, "solves per cell (the median time)")->check(CLI::Range(1, 100));
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan_nlopt_study: " << e.what() << "\n";
    return 2;
  }
  FixMallocThresholds();
  std::vector<Problem> problems;
  std::string why;
  if (!LoadSuite(suite.empty() ? DefaultSuiteDir() : suite, &problems, &why)) {
    std::cerr << "cathplan_nlopt_study: " << why << "\n";
    return 2;
  }
  std::vector<std::vector<Cell>> cells;
  std::vector<const Problem*> rows;
  for (const Problem& p : problems) {
    if (p.model.num_joints() > kMaxSlsqpJoints) continue;
    rows.push_back(&p);
    cells.emplace_back();
    for (const Setting& s : Settings()) cells.back().push_back(Run(p, s, tolerance, repeat));
  }
  const char* titles[] = {"KKT residual reached (bold: at most the tolerance)", "NLopt's evaluations (+ Newton's iterations)",
                          "median ms"};
  for (int table = 0; table < 3; ++table) {
    std::cout << "\n" << titles[table] << ", tolerance " << tolerance << ":\n\n| problem | algorithm |";
    for (const Setting& s : Settings()) std::cout << " " << s.name << " |";
    std::cout << "\n|---|---|";
    for (size_t k = 0; k < Settings().size(); ++k) std::cout << "---|";
    std::cout << "\n";
    for (size_t i = 0; i < rows.size(); ++i) {
      std::cout << "| " << rows[i]->name << " | " << (rows[i]->model.has_surface() ? "SLSQP" : "L-BFGS") << " |";
      for (const Cell& c : cells[i]) {
        char buf[64];
        if (table == 0) {
          std::snprintf(buf, sizeof buf, c.residual <= tolerance ? "**%.1e**" : "%.1e", c.residual);
        } else if (table == 1) {
          std::snprintf(buf, sizeof buf, "%d", c.evaluations);
        } else {
          std::snprintf(buf, sizeof buf, c.ms >= 10 ? "%.1f" : "%.2f", c.ms);
        }
        std::cout << " " << buf << " |";
      }
      std::cout << "\n";
    }
  }
  return 0;
}
