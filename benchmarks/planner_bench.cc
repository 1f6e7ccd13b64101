// The planner's costs against the paper's MATLAB (0.133 s per actuation update, 1.045 s
// per simulation step, 2.8 GHz i7): one actuation update (Jacobians and eq. 12), one
// simulate step (the warm re-solve from the first-order prediction), and whole paths.
#include <benchmark/benchmark.h>

#include "kkt/solve.h"
#include "model/model_io.h"
#include "planner/planner.h"
#include "tests/planner/setups/setups.h"

namespace cathplan {
namespace {

Model Paper() {
  v1::Model proto;
  Model model;
  std::string error;
  if (!ParseModelJson(BundledModelJson("paper-catheter"), &proto, &model, &error)) std::abort();
  return model;
}

// A contact equilibrium on the circle's path, and its Jacobians.
struct ContactState {
  Model model = Paper();
  VectorXd u = (VectorXd(6) << -0.036, 0.133, 0.017, 0.036, -0.149, -0.050).finished();
  EquilibriumResult eq;
  Jacobians J;
  ContactState() {
    eq = SolveEquilibrium(model, u, VectorXd::Zero(model.num_dofs()), {});
    Data data(model);
    KktSystem kkt(model);
    std::string why;
    if (!eq.in_contact || !ComputeJacobians(model, u, eq, data, kkt, &J, &why)) std::abort();
  }
};

void BM_ActuationUpdate(benchmark::State& state) {
  ContactState c;
  Data data(c.model);
  KktSystem kkt(c.model);
  PlanOptions options;
  Jacobians J;
  VectorXd du;
  double dv;
  std::string why;
  const Eigen::Vector2d dy(0.0015, -0.001);
  for (auto _ : state) {
    ComputeJacobians(c.model, c.u, c.eq, data, kkt, &J, &why);
    if (!ActuationUpdate(J.J_surface_u, J, dy, c.u, options, &du, &dv, &why)) {
      state.SkipWithError(why.c_str());
      return;
    }
    benchmark::DoNotOptimize(du.data());
  }
}
BENCHMARK(BM_ActuationUpdate)->Unit(benchmark::kMicrosecond);

void BM_SimulateStep(benchmark::State& state) {
  ContactState c;
  PlanOptions options;
  VectorXd du;
  double dv;
  std::string why;
  ActuationUpdate(c.J.J_surface_u, c.J, Eigen::Vector2d(0.0015, -0.001), c.u, options, &du, &dv, &why);
  NewtonWorkspace ws(c.model);
  const VectorXd predicted = c.eq.theta + c.J.dtheta_du * du;
  const double lambda = c.eq.contact_force + c.J.dlambda_du.dot(du);
  for (auto _ : state) {
    const EquilibriumResult r = SolveWithNewton(c.model, c.u + du, predicted, lambda, {}, ws);
    if (!r.is_success() || !r.in_contact) {
      state.SkipWithError("the simulate step failed");
      return;
    }
    benchmark::DoNotOptimize(r.theta.data());
  }
}
BENCHMARK(BM_SimulateStep)->Unit(benchmark::kMicrosecond);

void BM_Plan(benchmark::State& state, const char* trajectory) {
  const Model model = Paper();
  const auto via = Trajectory(trajectory, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanResult plan;
  for (auto _ : state) {
    plan = PlanPath(model, VectorXd::Zero(6), via, {});
    if (!plan.is_success()) {
      state.SkipWithError(plan.message.c_str());
      return;
    }
  }
  state.counters["steps"] = static_cast<double>(plan.steps.size());
  state.counters["rms_mm"] = 1e3 * plan.rms_error;
  state.counters["max_mm"] = 1e3 * plan.max_error;
}
BENCHMARK_CAPTURE(BM_Plan, circle, "circle")->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_Plan, rectangle, "rectangle")->Unit(benchmark::kMillisecond);
BENCHMARK_CAPTURE(BM_Plan, rhomboid, "rhomboid")->Unit(benchmark::kMillisecond);

// The time per plan step (the whole plan's CPU time over its steps, the start and the
// approach included) on every set-up of tests/planner/setups (a circle of the set-up's
// size at its sigma) and on the bundled circle (index -1), to compare within one run; with
// the Newton iterations per re-solve.
void BM_PlanStep(benchmark::State& state) {
  const int index = static_cast<int>(state.range(0));
  Model model;
  VectorXd u0 = VectorXd::Zero(6);
  std::vector<Eigen::Vector2d> via;
  PlanOptions options;
  if (index < 0) {
    model = Paper();
    via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    state.SetLabel("bundled");
  } else {
    const setups::Setup& s = setups::All()[index];
    std::string error;
    if (!setups::Load(s, &model, &error)) {
      state.SkipWithError(error.c_str());
      return;
    }
    u0 = setups::StartCurrents(s);
    options.step = setups::Step(s.size);
    via = Trajectory("circle", s.center, s.size, 2.0 * options.step);
    state.SetLabel(s.name);
  }
  PlanResult plan;
  for (auto _ : state) {
    plan = PlanPath(model, u0, via, options);
    if (!plan.is_success()) {
      state.SkipWithError(plan.message.c_str());
      return;
    }
  }
  const double steps = static_cast<double>(plan.steps.size());
  state.counters["steps"] = steps;
  state.counters["per_step"] = benchmark::Counter(
      steps, benchmark::Counter::kIsIterationInvariantRate | benchmark::Counter::kInvert);
  state.counters["newton_per_solve"] = plan.simulates > 0 ? double(plan.newton_iterations) / plan.simulates : 0.0;
}
BENCHMARK(BM_PlanStep)->DenseRange(-1, static_cast<int>(setups::All().size()) - 1)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
