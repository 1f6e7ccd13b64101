// Calibration speed (issue #12): a fit of rest-curvature,surface,stiffness from 50
// observations at n = 9 (the paper catheter), and the cost of the exact parameter
// derivatives against the simulation alone.
//   build/benchmarks/cathplan_bench_calibration --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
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
  std::vector<std::string> groups = {"rest-curvature", "surface", "stiffness"};
};

// The paper catheter, a truth with the plane 2 mm off and 3 deg tilted, stiffness 15 % low
// and a pre-bend, observed at 50 designed currents with 0.1 mm noise.
const Setup& GetSetup() {
  static const Setup* setup = [] {
    auto* s = new Setup;
    std::string why;
    if (!LoadModel("paper-catheter", &s->proto, &s->model, &why)) std::abort();
    if (!CalibrationParameters::Create(s->proto, s->model, s->groups, &s->params, &why)) std::abort();
    VectorXd p = s->params.initial();
    p << 0.5, -0.3, 0.002, 0.0524, 0.0, 0.85, 1.0;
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
      const EquilibriumResult r = SolveEquilibrium(truth, u, theta, EquilibriumOptions(), lambda);
      if (!r.is_success()) continue;
      theta = r.theta;
      lambda = r.lambda();
      TipObservation o;
      o.u = u;
      o.tip = r.tip + Vec3(g(rng), g(rng), g(rng));
      s->obs.push_back(o);
    }
    return s;
  }();
  return *setup;
}

void BM_Calibrate50ObservationsN9(benchmark::State& state) {
  const Setup& s = GetSetup();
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
}
BENCHMARK(BM_Calibrate50ObservationsN9)->Unit(benchmark::kMillisecond);

void BM_SimulateSequence(benchmark::State& state) {
  const Setup& s = GetSetup();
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
