// The settle on measurements (TrackingController::BeginSettle / SettleStep): the tip
// brought onto the surface at via point 0 with the nominal model and the measured tip only,
// on plants the controller is not told about (the planner's set-ups of our own, each made
// softer, its surface moved and tilted, with and without friction).
#include <cmath>

#include "tests/tracking/mismatch.h"
#include "tests/tracking/tracking_fixture.h"

namespace cathplan {
namespace {

using testing::LoadSetup;

// A replay reproduces the run's true tips to this (m; the honesty bound).
constexpr double kReplayTolerance = 1e-6;

// The plants: 15 % softer, the plane 0.1 x the path's size nearer and 3 deg tilted about the
// path's centre; friction mu_s 0.3, mu_k 0.2 or none.
Model Mismatched(const setups::Setup& s, const testing::LoadedSetup& nominal, bool friction) {
  v1::Model p = nominal.proto;
  const SurfaceChart& c = *nominal.model.chart;
  testing::ScaleStiffness(&p, 0.85);
  if (p.surface().has_plane()) {
    testing::MovePlane(&p, 0.1 * s.size, 3.0 * M_PI / 180, c.origin + s.center[0] * c.e1 + s.center[1] * c.e2);
  }
  if (friction) {
    p.mutable_surface()->mutable_friction()->set_static_(0.3);
    p.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  }
  return testing::Validated(p);
}

// The friction loop's plant (below).
Model FrictionPlant(const setups::Setup& s, const testing::LoadedSetup& nominal) {
  v1::Model p = nominal.proto;
  const SurfaceChart& c = *nominal.model.chart;
  testing::TranslateRigidly(&p, s.size * (0.15 * c.e1 - 0.09 * c.e2));
  testing::ScaleStiffness(&p, 0.85);
  p.mutable_surface()->mutable_friction()->set_static_(0.3);
  p.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  return testing::Validated(p);
}

TrackRunOptions Settled(const setups::Setup& s) {
  TrackRunOptions o = testing::SetupOptions(s);
  o.controller.task_space = true;
  o.controller.along_share = 1.0;
  o.settle = true;
  return o;
}

class NominalSettleTest : public ::testing::TestWithParam<std::tuple<int, bool>> {};

TEST_P(NominalSettleTest, ReachesViaPointZeroInContact) {
  const setups::Setup& s = setups::All()[std::get<0>(GetParam())];
  const bool friction = std::get<1>(GetParam());
  const testing::LoadedSetup nominal = LoadSetup(s);
  const Model truth = Mismatched(s, nominal, friction);
  const TrackRunOptions o = Settled(s);
  const auto via = testing::SetupCircle(s, o);
  const TrackResult run = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s%s: %s, settle %d steps, rms %.3f mm, max %.3f mm %s\n", s.name, friction ? " (friction)" : "",
              StatusName(run.status), run.first_path_step, 1e3 * run.rms_error, 1e3 * run.max_error, run.message.c_str());
  ASSERT_GE(run.first_path_step, 1) << run.message;
  const TrackStepRecord& at = run.steps[run.first_path_step];
  EXPECT_TRUE(at.in_contact) << s.name;
  EXPECT_LT((at.true_surface - via[0]).norm(), 0.25 * s.size) << s.name;
}

// wall-precurved (set-up 1) is left out: there the descent's measured tip stops 3.5 mm short
// of the wall while the free model goes on down, and the settle reads that as contact (README
// § Closed-loop tracking, "what does not hold").
INSTANTIATE_TEST_SUITE_P(PlannerSetUps, NominalSettleTest,
                         ::testing::Combine(::testing::Values(0, 2, 3, 4), ::testing::Bool()));

// Friction (mu_s 0.3, mu_k 0.2) on the set-ups moved rigidly by (0.15, -0.09) x the path's
// size, 15 % softer: both loops start from the settle on measurements; the closed loop with
// the Jacobian correction G and the stick test must beat the open loop, and its currents
// replayed on a fresh plant give its true tips and its stick/slip flags.
class FrictionLoopTest : public ::testing::TestWithParam<int> {};

TEST_P(FrictionLoopTest, ClosedBeatsOpenAfterTheSettle) {
  const setups::Setup& s = setups::All()[GetParam()];
  const testing::LoadedSetup nominal = LoadSetup(s);
  const Model truth = FrictionPlant(s, nominal);
  TrackRunOptions o = Settled(s);
  const auto via = testing::SetupCircle(s, o);
  const TrackResult closed = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.open_loop = true;
  const TrackResult open = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  // With G estimated and the stick test (a stuck step corrects the tip, not G).
  o.controller.open_loop = false;
  o.controller.estimate_jacobian = true;
  o.controller.stick_share = 0.3;
  const TrackResult adapted = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s friction: open %s rms %.3f max %.3f mm, closed %s rms %.3f max %.3f mm, with G and the stick test %s rms %.3f max %.3f mm %s\n",
              s.name, StatusName(open.status), 1e3 * open.rms_error, 1e3 * open.max_error, StatusName(closed.status),
              1e3 * closed.rms_error, 1e3 * closed.max_error, StatusName(adapted.status), 1e3 * adapted.rms_error,
              1e3 * adapted.max_error, (open.message + closed.message + adapted.message).c_str());
  ASSERT_TRUE(open.is_success()) << open.message;
  ASSERT_TRUE(adapted.is_success()) << adapted.message;
  EXPECT_LT(adapted.rms_error, open.rms_error) << s.name;
  // Honesty: the commanded currents, the settle's included, replayed on a fresh plant.
  double worst = 0.0;
  std::string why;
  int mismatches = 0;
  ASSERT_TRUE(testing::ReplayRun(truth, adapted, &worst, &why, &mismatches)) << why;
  EXPECT_LT(worst, kReplayTolerance) << s.name;
  EXPECT_EQ(mismatches, 0) << s.name;
  ASSERT_TRUE(closed.is_success()) << closed.message;
}

INSTANTIATE_TEST_SUITE_P(PlannerSetUps, FrictionLoopTest, ::testing::Values(0, 2, 3, 4));  // not the wall (above)

// The robustness grid on the frictional plant (oblique60-soft, the set-up above): noise 0 to
// 0.5 mm x the path's scale, delay 0 to 3 steps, the settle included: every run completes and
// no oscillation grows (the last third's largest error at most 1.5 x the middle third's plus
// twice the noise).
TEST(FrictionLoopTest, RobustnessGrid) {
  const setups::Setup& s = setups::All()[2];
  const testing::LoadedSetup nominal = LoadSetup(s);
  const Model truth = FrictionPlant(s, nominal);
  const double scale = testing::SetupScale(s);
  for (double noise : {0.0, 2e-4, 5e-4}) {
    std::printf("%s friction, noise %.2f mm:", s.name, 1e3 * noise * scale);
    for (int delay = 0; delay <= 3; ++delay) {
      TrackRunOptions o = Settled(s);
      o.noise = noise * scale;
      o.controller.measurement_noise = std::max(1e-5, o.noise);
      o.controller.delay = delay;
      o.controller.estimate_jacobian = true;
      o.controller.stick_share = 0.3;
      const TrackResult r = RunTrack(nominal.model, truth, setups::StartCurrents(s), testing::SetupCircle(s, o), o);
      ASSERT_TRUE(r.is_success()) << "noise " << noise << " delay " << delay << ": " << r.message;
      const int n = static_cast<int>(r.steps.size()) - r.first_path_step, a = r.first_path_step + n / 3,
                b = r.first_path_step + 2 * n / 3;
      double middle = 0.0, last = 0.0;
      for (int k = a; k < b; ++k) middle = std::max(middle, r.steps[k].error);
      for (int k = b; k < static_cast<int>(r.steps.size()); ++k) last = std::max(last, r.steps[k].error);
      EXPECT_LE(last, 1.5 * middle + 2.0 * o.noise) << "noise " << noise << " delay " << delay;
      std::printf(" d%d %.3f/%.3f", delay, 1e3 * r.rms_error, 1e3 * r.max_error);
    }
    std::printf(" (rms/max mm)\n");
  }
}

}  // namespace
}  // namespace cathplan
