// The sequence solver's steps against one warm re-solve, in the same run (README §
// Friction): on the bundled catheter, the rectangle plan's currents replayed with
// mu_s = 0.3, mu_k = 0.2; a stuck step and a sliding step of that replay, each re-run from
// the state before it, with Newton and with Ipopt as the inner backend.
#include <benchmark/benchmark.h>

#include "kkt/newton.h"
#include "model/bundled_models.h"
#include "model/model_io.h"
#include "planner/replay.h"
#ifdef CATHPLAN_BENCH_FIXTURES
#include "tests/contact_fixtures.h"
#include "tests/friction_fixtures.h"
#endif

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

// The warm re-solve of the stuck step (BM_StickStep's comparison: the same step).
void BM_WarmResolveStick(benchmark::State& state) {
  const Setup& s = Get();
  Model frictionless = s.model;
  frictionless.friction = Friction();
  NewtonWorkspace ws(frictionless);
  const EquilibriumResult prev = PreviousOf(s, s.stick_step);
  for (auto _ : state) {
    const EquilibriumResult r = SolveWithNewton(frictionless, s.replay.steps[s.stick_step].currents, prev.theta,
                                                prev.lambda(), EquilibriumOptions(), ws);
    benchmark::DoNotOptimize(r.tip);
  }
}
BENCHMARK(BM_WarmResolveStick)->Unit(benchmark::kMicrosecond);

#ifdef CATHPLAN_BENCH_FIXTURES
// The contact layer's surfaces (tests/contact_fixtures.h): a rod along +z pressed sideways
// (+x) by a dead tip load onto a plane, a sphere or a cylinder 5 mm beside its tip, a
// lateral (y) tip load growing by 2 % of the press a step (as tests/kkt/sequence_test.cc).
// Per set-up: its first stuck step after the first one and its first sliding step, each
// against the frictionless warm re-solve of that same step (Newton from the previous
// equilibrium).
struct Pressed {
  Model model;
  std::vector<EquilibriumResult> results;  // results[s]: after step s (0: the start)
  int stick_step = -1, slip_step = -1;
  std::string name;
  explicit Pressed(int index) {
    const double EI[] = {2e-5, 3e-5, 1.5e-5};
    const int n_joints[] = {10, 8, 12};
    const int n = n_joints[index];
    const testing::PressShape shapes[] = {testing::PressShape::kPlane, testing::PressShape::kSphere,
                                          testing::PressShape::kCylinder};
    const v1::Model m = testing::PressedRod(shapes[index], n, EI[index], 0.3, 0.2);
    name = testing::ShapeName(shapes[index]);
    std::string error;
    if (!ModelFromProto(m, &model, &error)) std::abort();
    SequenceSolver seq(model);
    results.push_back(seq.Start(VectorXd()));
    const double press = model.forces[0].force.x();
    for (int step = 1; step <= 40 && slip_step < 0; ++step) {
      model.forces[1].force = Vec3(0, 0.02 * step * press, 0);
      results.push_back(seq.Step(VectorXd()));
      if (!results.back().is_success()) break;
      if (step >= 2 && results.back().contacts[0].sticking && stick_step < 0) stick_step = step;
      if (step >= 2 && !results.back().contacts[0].sticking) slip_step = step;
    }
  }
  void LoadAt(int step) { model.forces[1].force = Vec3(0, 0.02 * step * model.forces[0].force.x(), 0); }
};

Pressed& GetPressed(int index) {
  static Pressed* setups[3] = {nullptr, nullptr, nullptr};
  if (!setups[index]) setups[index] = new Pressed(index);
  return *setups[index];
}

// range(0): the set-up; range(1): 0 warm re-solve of the stuck step, 1 the stick test,
// 2 warm re-solve of the sliding step, 3 the slip step.
void BM_Pressed(benchmark::State& state) {
  Pressed& p = GetPressed(static_cast<int>(state.range(0)));
  const int what = static_cast<int>(state.range(1));
  const int step = what < 2 ? p.stick_step : p.slip_step;
  state.SetLabel(p.name + (what == 0 ? " warm (stick step)" : what == 1 ? " stick" : what == 2 ? " warm (slip step)" : " slip"));
  if (step < 0) {
    state.SkipWithError("no such step");
    return;
  }
  p.LoadAt(step);
  const EquilibriumResult& prev = p.results[step - 1];
  if (what % 2 == 0) {
    Model frictionless = p.model;
    frictionless.friction = Friction();
    NewtonWorkspace ws(frictionless);
    for (auto _ : state) {
      const EquilibriumResult r = SolveWithNewton(frictionless, VectorXd(), prev.theta, prev.lambda(),
                                                  EquilibriumOptions(), ws);
      benchmark::DoNotOptimize(r.tip);
    }
    return;
  }
  SequenceSolver seq(p.model);
  const SequenceState before = SequenceSolver::StateFromResult(prev);
  for (auto _ : state) {
    seq.set_state(before);
    const EquilibriumResult r = seq.Step(VectorXd());
    benchmark::DoNotOptimize(r.tip);
  }
  state.counters["pinned_iterations"] = seq.last_stats().pinned_iterations;
  state.counters["friction_iterations"] = seq.last_stats().friction_iterations;
}
BENCHMARK(BM_Pressed)->ArgsProduct({{0, 1, 2}, {0, 1, 2, 3}})->Unit(benchmark::kMicrosecond);
#endif

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
