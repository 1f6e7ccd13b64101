// Calibration speed (issue #12): a fit of rest(-curvature),surface,stiffness from 50
// observations at n = 9 (the paper catheter), and the cost of the exact parameter
// derivatives against the simulation alone.
//   build/benchmarks/cathplan_bench_calibration --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <cmath>
#include <random>

#include <benchmark/benchmark.h>

#include "calibration/calibrate.h"
#include "kkt/solve.h"
#include "model/model_io.h"

namespace cathplan {
namespace {

struct Setup {
  v1::Model proto;
  Model model;
  CalibrationParameters params;
  std::vector<TipObservation> obs;
  std::vector<std::string> groups;
};

// The paper catheter, a truth with the plane 2 mm off and 3 deg tilted, stiffness 15 % low
// and an initial deflection (`per_joint`: a smooth rest shape per joint, the rest group;
// else the pre-bend, rest-curvature), observed at 50 designed currents with 0.1 mm noise.
const Setup& GetSetup(bool per_joint) {
  static const Setup* setups[2] = {nullptr, nullptr};
  if (setups[per_joint]) return *setups[per_joint];
  auto* s = new Setup;
  s->groups = {per_joint ? "rest" : "rest-curvature", "surface", "stiffness"};
  std::string why;
  if (!LoadModel("paper-catheter", &s->proto, &s->model, &why)) std::abort();
  if (!CalibrationParameters::Create(s->proto, s->model, s->groups, &s->params, &why)) std::abort();
  VectorXd p = s->params.initial();
  const int n = s->model.num_joints(), r = per_joint ? 3 * n : 2;
  if (per_joint) {
    for (int i = 0; i < n; ++i) {
      const double t = (i + 0.5) / n;
      p.segment<3>(3 * i) << 0.03 * std::sin(M_PI * t), 0.03 * (t - 0.7), 0.01 * t;
    }
  } else {
    p.head(2) << 0.5, -0.3;
  }
  p.segment(r, 5) << 0.002, 0.0524, 0.0, 0.85, 1.0;
  Model truth;
  s->params.Apply(p, &truth);
  DesignOptions design;
  design.groups = s->groups;
  design.count = 50;
  const ExperimentDesign d = DesignExperiment(s->proto, s->model, design);
  if (d.status != Status::kOk) std::abort();
  std::mt19937 rng(1);
  std::normal_distribution<double> g(0.0, 1e-4);
  VectorXd theta = VectorXd::Zero(truth.num_dofs()), lambda;
  for (const VectorXd& u : d.currents) {
    const EquilibriumResult e = SolveEquilibrium(truth, u, theta, EquilibriumOptions(), lambda);
    if (!e.is_success()) continue;
    theta = e.theta;
    lambda = e.lambda();
    TipObservation o;
    o.u = u;
    o.tip = e.tip + Vec3(g(rng), g(rng), g(rng));
    s->obs.push_back(o);
  }
  setups[per_joint] = s;
  return *s;
}

// Arg 0: rest-curvature,surface,stiffness (7 parameters); 1: rest,surface,stiffness (the
// rest group per joint: 27 + 5 parameters).
void BM_Calibrate50ObservationsN9(benchmark::State& state) {
  const Setup& s = GetSetup(state.range(0) != 0);
  CalibrationOptions options;
  options.groups = s.groups;
  int iterations = 0;
  for (auto _ : state) {
    const CalibrationResult r = Calibrate(s.proto, s.model, s.obs, options);
    if (r.status != Status::kOk) state.SkipWithError(r.message.c_str());
    iterations = r.iterations;
    benchmark::DoNotOptimize(r.value.data());
  }
  state.counters["observations"] = s.obs.size();
  state.counters["ceres_iterations"] = iterations;
  state.counters["parameters"] = s.params.size();
  state.SetLabel(s.groups[0] + ",surface,stiffness");
}
BENCHMARK(BM_Calibrate50ObservationsN9)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond);

void BM_SimulateSequence(benchmark::State& state) {
  const Setup& s = GetSetup(false);
  const bool derivatives = state.range(0) != 0;
  Simulation sim;
  std::string why;
  for (auto _ : state) {
    if (!Simulate(s.params, s.params.initial(), s.obs, derivatives, EquilibriumOptions(), &sim, &why)) {
      state.SkipWithError(why.c_str());
    }
    benchmark::DoNotOptimize(sim.tips.data());
  }
  state.SetLabel(derivatives ? "with dx/dp of every tip (IFT)" : "equilibria only");
}
BENCHMARK(BM_SimulateSequence)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
