// The sequence solver's steps against one warm re-solve, in the same run (README §
// Friction): on the bundled catheter, the rectangle plan's currents replayed with
// mu_s = 0.3, mu_k = 0.2; a stuck step and a sliding step of that replay, each re-run from
// the state before it, with Newton and with Ipopt as the inner backend.
#include <benchmark/benchmark.h>

#include "kkt/newton.h"
#include "model/bundled_models.h"
#include "model/model_io.h"
#include "planner/replay.h"

namespace cathplan {
namespace {

struct Setup {
  Model model;
  PlanResult plan, replay;
  int stick_step = -1, slip_step = -1;
  Setup() {
    v1::Model proto;
    std::string error;
    ParseModelJson(BundledModelJson("paper-catheter"), &proto, &model, &error);
    const auto via = Trajectory("rectangle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    plan = PlanPath(model, VectorXd::Zero(6), via, {});
    model.friction = Friction{0.3, 0.2};
    replay = ReplayPlan(model, plan.steps, SequenceOptions());
    for (size_t s = 2; s < replay.steps.size(); ++s) {
      const ContactState& c = replay.steps[s].contacts[0];
      if (!c.in_contact || !replay.steps[s - 1].contacts[0].in_contact) continue;
      if (c.sticking && stick_step < 0) stick_step = static_cast<int>(s);
      if (!c.sticking && slip_step < 0) slip_step = static_cast<int>(s);
    }
  }
};

const Setup& Get() {
  static const Setup setup;
  return setup;
}

EquilibriumResult PreviousOf(const Setup& s, int step) {
  EquilibriumResult r;
  const PlanStep& p = s.replay.steps[step - 1];
  r.theta = p.theta;
  r.contacts = p.contacts;
  return r;
}

// One warm frictionless re-solve: Newton from the previous equilibrium (the planner's).
void BM_WarmResolve(benchmark::State& state) {
  const Setup& s = Get();
  const int step = s.slip_step;
  Model frictionless = s.model;
  frictionless.friction = Friction();
  NewtonWorkspace ws(frictionless);
  const EquilibriumResult prev = PreviousOf(s, step);
  for (auto _ : state) {
    const EquilibriumResult r = SolveWithNewton(frictionless, s.replay.steps[step].currents, prev.theta,
                                                prev.lambda(), EquilibriumOptions(), ws);
    benchmark::DoNotOptimize(r.tip);
  }
}
BENCHMARK(BM_WarmResolve)->Unit(benchmark::kMicrosecond);

void Step(benchmark::State& state, int step, SequenceBackend backend) {
  const Setup& s = Get();
  if (step < 0) {
    state.SkipWithError("no such step in the replay");
    return;
  }
  SequenceOptions options;
  options.backend = backend;
  SequenceSolver seq(s.model, options);
  const SequenceState before = SequenceSolver::StateFromResult(PreviousOf(s, step));
  int friction_iterations = 0, pinned = 0, inner = 0;
  for (auto _ : state) {
    seq.set_state(before);
    const EquilibriumResult r = seq.Step(s.replay.steps[step].currents);
    benchmark::DoNotOptimize(r.tip);
    friction_iterations = seq.last_stats().friction_iterations;
    pinned = seq.last_stats().pinned_iterations;
    inner = seq.last_stats().inner_iterations;
  }
  state.counters["friction_iterations"] = friction_iterations;
  state.counters["pinned_iterations"] = pinned;
  state.counters["inner_iterations"] = inner;
}

void BM_StickStep(benchmark::State& state) { Step(state, Get().stick_step, SequenceBackend::kNewton); }
void BM_SlipStep(benchmark::State& state) { Step(state, Get().slip_step, SequenceBackend::kNewton); }
void BM_StickStepIpopt(benchmark::State& state) { Step(state, Get().stick_step, SequenceBackend::kIpopt); }
void BM_SlipStepIpopt(benchmark::State& state) { Step(state, Get().slip_step, SequenceBackend::kIpopt); }
BENCHMARK(BM_StickStep)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_SlipStep)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_StickStepIpopt)->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_SlipStepIpopt)->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
