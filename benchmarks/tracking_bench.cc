// Closed-loop tracking (issue #13): the receding-horizon QP of 10 steps at the bundled
// catheter's size (n = 9 joints, 6 currents), free and with the current limits binding,
// and a whole tracked circle (per control step: estimate, update, nominal re-solve and
// the plant's re-solve) against the nominal plan of the same run.
#include <algorithm>
#include <benchmark/benchmark.h>

#include "model/model_io.h"
#include "tracking/track.h"

namespace cathplan {
namespace {

Model Paper() {
  v1::Model proto;
  Model m;
  std::string error;
  ParseModelJson(BundledModelJson("paper-catheter"), &proto, &m, &error);
  return m;
}

HorizonProblem Problem(double max_current) {
  HorizonProblem p;
  const int M = 6, N = 10;
  std::srand(3);
  p.A = MatrixXd::Random(2, M) * 0.05;
  const MatrixXd G = MatrixXd::Random(M, M);
  p.W = MatrixXd::Identity(M, M) + 0.3 * G * G.transpose();
  p.force_row = VectorXd::Random(M) * 0.01;
  p.force_weight = 1.0;
  p.error = Eigen::Vector2d(0.01, -0.008);
  p.max_current = max_current;
  for (int j = 0; j < N; ++j) p.base.push_back(VectorXd::Random(M) * 0.199);
  return p;
}

void BM_HorizonSolve(benchmark::State& state) {
  const HorizonProblem p = Problem(state.range(0) ? 0.2 : 0.0);
  int iterations = 0;
  for (auto _ : state) benchmark::DoNotOptimize(SolveHorizon(p, &iterations));
  state.counters["pg_iterations"] = iterations;
}
BENCHMARK(BM_HorizonSolve)->Arg(0)->Arg(1)->Unit(benchmark::kMicrosecond);

// A tracked circle with a rigidly shifted plant: per control step and per plan step.
// Arg: the horizon (0: the one-step law); -1: the task-space law (no model re-solve).
void BM_TrackCircle(benchmark::State& state) {
  const Model nominal = Paper();
  Model truth = Paper();
  truth.p_base += Vec3(0.0012, -0.0007, 0.0);
  truth.surface = MakePlane(Vec3(0.0012, -0.0007, -0.09), Vec3::UnitZ());
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  TrackRunOptions o;
  o.controller.horizon = std::max<int>(0, static_cast<int>(state.range(0)));
  o.controller.task_space = state.range(0) < 0;
  double control = 0.0, plan_step = 0.0, plant = 0.0;
  for (auto _ : state) {
    const TrackResult r = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
    if (!r.is_success()) state.SkipWithError(r.message.c_str());
    control = r.control_seconds / r.control_steps;
    plant = r.plant_seconds / r.control_steps;
    plan_step = r.plan_step_seconds;
  }
  state.counters["control_step_us"] = 1e6 * control;
  state.counters["plant_step_us"] = 1e6 * plant;
  state.counters["plan_step_us"] = 1e6 * plan_step;
  state.counters["control_plus_plant_over_plan"] = (control + plant) / plan_step;
}
BENCHMARK(BM_TrackCircle)->Arg(-1)->Arg(0)->Arg(10)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
