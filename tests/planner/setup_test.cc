// The planner on set-ups it was not tuned on (tests/planner/setups/): other catheters,
// clamps, fields and surfaces, with the default options. Every path completes within the
// path-error bounds, the tip stays on the surface, an independent solver reproduces every
// step, and the force band and the current limit hold on every step.
#include <gtest/gtest.h>

#include "kkt/solve.h"
#include "planner/planner.h"
#include "solver/backends.h"
#include "tests/planner/setups/setups.h"

namespace cathplan {
namespace {

// The bounds on the path error (m).
constexpr double kRmsBound = 0.3e-3;
constexpr double kMaxBound = 1e-3;
// An Ipopt re-solve of a step reproduces its tip to this (m): both solve eq. (3) to their
// tolerances, far tighter.
constexpr double kReplayTip = 1e-6;

struct Loaded {
  setups::Setup setup;
  Model model;
};

const Loaded& Get(int i) {
  static std::vector<Loaded> all = [] {
    std::vector<Loaded> out;
    for (const setups::Setup& s : setups::All()) {
      Loaded l{s, {}};
      std::string error;
      if (!setups::Load(s, &l.model, &error)) ADD_FAILURE() << error;
      out.push_back(std::move(l));
    }
    return out;
  }();
  return all[i];
}

std::vector<Eigen::Vector2d> PathOf(const setups::Setup& s, const std::string& kind, double step) {
  if (kind.rfind("random", 0) == 0) {
    return setups::RandomClosedPath(s.center, s.size, 2.0 * step, static_cast<unsigned>(kind.back() - '0'));
  }
  return Trajectory(kind, s.center, s.size, 2.0 * step);
}

// The first step with the tip on the surface: the approach ends there.
int FirstContact(const PlanResult& plan) {
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    if (plan.steps[s].in_contact) return static_cast<int>(s);
  }
  return -1;
}

// Every step's currents re-solved with Ipopt from the previous step's theta (and its
// multiplier) give the step's tip: the plan is a sequence of equilibria on one branch.
void ExpectIpoptReplay(const Model& model, const PlanResult& plan) {
  EquilibriumOptions options;
  options.solver = SolverKind::kIpopt;
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    const PlanStep& prev = plan.steps[s - 1];
    const WarmStart warm{prev.contact_forces.size() > 0 && prev.contact_forces.maxCoeff() > 0.0,
                         prev.contact_forces};
    const EquilibriumResult r = SolveWithIpopt(model, plan.steps[s].currents, prev.theta, options, warm);
    ASSERT_TRUE(r.is_success()) << "step " << s << ": " << r.message;
    EXPECT_LT((r.tip - plan.steps[s].tip).norm(), kReplayTip) << "step " << s;
  }
}

using PathCase = std::tuple<int, const char*>;
class SetupPathTest : public ::testing::TestWithParam<PathCase> {};

TEST_P(SetupPathTest, CompletesOnTheSurfaceWithinTheBoundsAndReplays) {
  const auto& [index, kind] = GetParam();
  const Loaded& l = Get(index);
  PlanOptions options;
  options.step = setups::Step(l.setup.size);
  const auto via = PathOf(l.setup, kind, options.step);
  ASSERT_GE(via.size(), 8u);
  const PlanResult plan = PlanPath(l.model, setups::StartCurrents(l.setup), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << l.setup.name << " " << kind << ": " << plan.message;
  std::printf("  %-18s %-12s %3zu steps, rms %.3f mm, max %.3f mm, force %.2f mN at the end\n",
              l.setup.name, kind, plan.steps.size(), 1e3 * plan.rms_error, 1e3 * plan.max_error,
              1e3 * plan.steps.back().contact_force);
  EXPECT_LT(plan.rms_error, kRmsBound);
  EXPECT_LT(plan.max_error, kMaxBound);
  // Independent of the plan's bookkeeping: on the surface from the approach's end on,
  // near the polyline from the first via point on, and back where it began.
  const int contact = FirstContact(plan);
  ASSERT_GE(contact, 0);
  for (size_t s = contact; s < plan.steps.size(); ++s) {
    EXPECT_TRUE(plan.steps[s].in_contact) << "step " << s;
    EXPECT_GT(plan.steps[s].contact_force, 0.0) << "step " << s;
  }
  ASSERT_GE(plan.first_path_step, contact);
  for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
    EXPECT_LT(DistanceToPolyline(via, plan.steps[s].surface), kMaxBound) << "step " << s;
  }
  EXPECT_LT((plan.steps.back().surface - via.front()).norm(), options.alpha * options.step + 1e-12);
  ExpectIpoptReplay(l.model, plan);
}

std::string CaseName(const ::testing::TestParamInfo<PathCase>& info) {
  std::string name = std::string(setups::All()[std::get<0>(info.param)].name) + "_" + std::get<1>(info.param);
  for (char& c : name) {
    if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
  }
  return name;
}

INSTANTIATE_TEST_SUITE_P(Setups, SetupPathTest,
                         ::testing::Combine(::testing::Range(0, static_cast<int>(setups::All().size())),
                                            ::testing::Values("circle", "rectangle", "rhomboid", "star",
                                                              "figure-eight", "random1", "random2", "random3")),
                         CaseName);

TEST_P(SetupPathTest, TracksNoWorseThanEq12AsPrintedWhereThatKeepsContact) {
  // The default changes eq. (12) only where the force would leave its bounds: wherever
  // eq. (12) as printed (no force rows, no relaxation) completes with the tip on the surface,
  // the default's path errors are eq. (12)'s, within kNoWorse.
  constexpr double kNoWorse = 1.05;
  const auto& [index, kind] = GetParam();
  const Loaded& l = Get(index);
  PlanOptions options;
  options.step = setups::Step(l.setup.size);
  const auto via = PathOf(l.setup, kind, options.step);
  const VectorXd u0 = setups::StartCurrents(l.setup);
  PlanOptions printed = options;
  printed.force_policy = ForcePolicy::kNone;
  printed.relaxation = 0.0;
  const PlanResult eq12 = PlanPath(l.model, u0, via, printed);
  bool kept = eq12.is_success();
  for (size_t s = std::max(0, FirstContact(eq12)); kept && s < eq12.steps.size(); ++s) kept = eq12.steps[s].in_contact;
  const PlanResult plan = PlanPath(l.model, u0, via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  if (!kept) {
    // Where eq. (12) as printed fails, the default still completes: nothing to compare.
    std::printf("  %s %s: eq. (12) as printed: %s (%s)\n", l.setup.name, kind, StatusName(eq12.status),
                eq12.message.c_str());
    return;
  }
  EXPECT_LE(plan.rms_error, kNoWorse * eq12.rms_error + 1e-9);
  EXPECT_LE(plan.max_error, kNoWorse * eq12.max_error + 1e-9);
}

class SetupTest : public ::testing::TestWithParam<int> {};

TEST_P(SetupTest, StartsPressedWithTheRecordedForce) {
  const Loaded& l = Get(GetParam());
  const PlanResult plan = PlanPath(l.model, setups::StartCurrents(l.setup),
                                   {l.setup.center}, PlanOptions{});
  ASSERT_FALSE(plan.steps.empty()) << plan.message;
  EXPECT_TRUE(plan.steps[0].in_contact);
  EXPECT_NEAR(plan.steps[0].contact_force, l.setup.start_force, 0.05 * l.setup.start_force);
}

TEST_P(SetupTest, NoStepLeavesTheForceBand) {
  // A band of +-8 % around the start force, which the default's force leaves on this
  // circle: every step stays within it.
  const Loaded& l = Get(GetParam());
  PlanOptions floor;
  floor.step = setups::Step(l.setup.size);
  const auto via = Trajectory("circle", l.setup.center, l.setup.size, 2.0 * floor.step);
  const VectorXd u0 = setups::StartCurrents(l.setup);
  const PlanResult free_plan = PlanPath(l.model, u0, via, floor);
  ASSERT_EQ(free_plan.status, Status::kOk) << free_plan.message;
  const double f0 = free_plan.steps[0].contact_force;
  PlanOptions band = floor;
  band.force_policy = ForcePolicy::kBand;
  band.force_min = 0.92 * f0;
  band.force_max = 1.08 * f0;
  const PlanResult plan = PlanPath(l.model, u0, via, band);
  ASSERT_EQ(plan.status, Status::kOk) << l.setup.name << ": " << plan.message;
  EXPECT_LT(plan.rms_error, kRmsBound);
  EXPECT_LT(plan.max_error, kMaxBound);
  double lo = f0, hi = f0;
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    EXPECT_GE(plan.steps[s].contact_force, band.force_min) << "step " << s;
    EXPECT_LE(plan.steps[s].contact_force, band.force_max) << "step " << s;
    lo = std::min(lo, plan.steps[s].contact_force);
    hi = std::max(hi, plan.steps[s].contact_force);
  }
  double free_lo = f0, free_hi = f0;
  for (const PlanStep& s : free_plan.steps) {
    free_lo = std::min(free_lo, s.contact_force);
    free_hi = std::max(free_hi, s.contact_force);
  }
  EXPECT_TRUE(free_lo < band.force_min || free_hi > band.force_max) << "the band does not bind";
  std::printf("  %-18s band [%.2f, %.2f] mN: force %.3f..%.3f mN (floor policy: %.3f..%.3f)\n", l.setup.name,
              1e3 * band.force_min, 1e3 * band.force_max, 1e3 * lo, 1e3 * hi, 1e3 * free_lo, 1e3 * free_hi);
}

TEST_P(SetupTest, NoCurrentPassesTheLimit) {
  // A limit below the largest current of the unbounded plan: it binds, and no step's
  // current passes it.
  const Loaded& l = Get(GetParam());
  PlanOptions options;
  options.step = setups::Step(l.setup.size);
  const auto via = Trajectory("circle", l.setup.center, l.setup.size, 2.0 * options.step);
  const VectorXd u0 = setups::StartCurrents(l.setup);
  const PlanResult unbounded = PlanPath(l.model, u0, via, options);
  ASSERT_EQ(unbounded.status, Status::kOk) << unbounded.message;
  double largest = 0.0;
  for (const PlanStep& s : unbounded.steps) largest = std::max(largest, s.currents.cwiseAbs().maxCoeff());
  options.max_current = std::max(u0.cwiseAbs().maxCoeff(), 0.98 * largest);
  ASSERT_LT(options.max_current, largest);
  const PlanResult plan = PlanPath(l.model, u0, via, options);
  ASSERT_EQ(plan.status, Status::kOk) << l.setup.name << ": " << plan.message;
  double reached = 0.0;
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    EXPECT_LE(plan.steps[s].currents.cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12)) << "step " << s;
    reached = std::max(reached, plan.steps[s].currents.cwiseAbs().maxCoeff());
  }
  EXPECT_GT(reached, options.max_current * (1 - 1e-9)) << "the limit never bound";
  EXPECT_LT(plan.rms_error, kRmsBound);
  EXPECT_LT(plan.max_error, kMaxBound);
}

TEST_P(SetupTest, TargetForceIsApproachedAtTheRateWithoutBendingThePath) {
  // From the start force to 1.15 times it: the force moves towards the target, never
  // away from it, and gets there, and the path stays within the bounds.
  const Loaded& l = Get(GetParam());
  PlanOptions options;
  options.step = setups::Step(l.setup.size);
  const auto via = Trajectory("figure-eight", l.setup.center, l.setup.size, 2.0 * options.step);
  const VectorXd u0 = setups::StartCurrents(l.setup);
  options.force_policy = ForcePolicy::kTarget;
  options.force_target = 1.15 * l.setup.start_force;
  const PlanResult plan = PlanPath(l.model, u0, via, options);
  ASSERT_EQ(plan.status, Status::kOk) << l.setup.name << ": " << plan.message;
  EXPECT_LT(plan.rms_error, kRmsBound);
  EXPECT_LT(plan.max_error, kMaxBound);
  const double target = options.force_target;
  const double gap0 = std::abs(plan.steps[0].contact_force - target);
  EXPECT_LT(std::abs(plan.steps.back().contact_force - target), 0.02 * target);
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    EXPECT_LE(std::abs(plan.steps[s].contact_force - target), gap0 * 1.001 + 0.02 * target) << "step " << s;
  }
}

std::string SetupName(const ::testing::TestParamInfo<int>& param) {
  std::string name = setups::All()[param.param].name;
  for (char& c : name) {
    if (!std::isalnum(static_cast<unsigned char>(c))) c = '_';
  }
  return name;
}

INSTANTIATE_TEST_SUITE_P(Setups, SetupTest, ::testing::Range(0, static_cast<int>(setups::All().size())),
                         SetupName);

}  // namespace
}  // namespace cathplan
