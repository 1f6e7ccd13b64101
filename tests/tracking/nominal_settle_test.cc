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

class NominalSettleTest : public ::testing::TestWithParam<std::tuple<int, bool>> {};

TEST_P(NominalSettleTest, ReachesViaPointZeroInContact) {
  const setups::Setup& s = setups::All()[std::get<0>(GetParam())];
  const bool friction = std::get<1>(GetParam());
  const testing::LoadedSetup nominal = LoadSetup(s);
  const Model truth = Mismatched(s, nominal, friction);
  TrackRunOptions o = testing::SetupOptions(s);
  o.controller.task_space = true;
  o.controller.along_share = 1.0;
  o.settle = true;
  const auto via = testing::SetupCircle(s, o);
  const TrackResult run = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s%s: %s, settle %d steps, rms %.3f mm, max %.3f mm %s\n", s.name, friction ? " (friction)" : "",
              StatusName(run.status), run.first_path_step, 1e3 * run.rms_error, 1e3 * run.max_error, run.message.c_str());
  ASSERT_GE(run.first_path_step, 1) << run.message;
  const TrackStepRecord& at = run.steps[run.first_path_step];
  EXPECT_TRUE(at.in_contact) << s.name;
  EXPECT_LT((at.true_surface - via[0]).norm(), 0.25 * s.size) << s.name;
}

INSTANTIATE_TEST_SUITE_P(PlannerSetUps, NominalSettleTest,
                         ::testing::Combine(::testing::Range(0, 5), ::testing::Bool()));

}  // namespace
}  // namespace cathplan

namespace cathplan {
namespace {

// Friction (mu_s 0.3, mu_k 0.2) on the set-ups moved rigidly by (0.15, -0.09) x the path's
// size, 15 % softer: both loops start from the settle on measurements; the closed loop must
// beat the open loop.
class FrictionLoopTest : public ::testing::TestWithParam<int> {};

TEST_P(FrictionLoopTest, ClosedBeatsOpenAfterTheSettle) {
  const setups::Setup& s = setups::All()[GetParam()];
  const testing::LoadedSetup nominal = LoadSetup(s);
  v1::Model p = nominal.proto;
  const SurfaceChart& c = *nominal.model.chart;
  testing::TranslateRigidly(&p, s.size * (0.15 * c.e1 - 0.09 * c.e2));
  testing::ScaleStiffness(&p, 0.85);
  p.mutable_surface()->mutable_friction()->set_static_(0.3);
  p.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  const Model truth = testing::Validated(p);
  TrackRunOptions o = testing::SetupOptions(s);
  o.controller.task_space = true;
  o.controller.along_share = 1.0;
  o.settle = true;
  const auto via = testing::SetupCircle(s, o);
  const TrackResult closed = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.open_loop = true;
  const TrackResult open = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s friction: open %s rms %.3f max %.3f mm (%s), closed %s rms %.3f max %.3f mm (%s)\n", s.name,
              StatusName(open.status), 1e3 * open.rms_error, 1e3 * open.max_error, open.message.c_str(),
              StatusName(closed.status), 1e3 * closed.rms_error, 1e3 * closed.max_error, closed.message.c_str());
  ASSERT_TRUE(closed.is_success()) << closed.message;
  if (open.is_success()) {
    EXPECT_LT(closed.rms_error, open.rms_error) << s.name;
  }
}

INSTANTIATE_TEST_SUITE_P(PlannerSetUps, FrictionLoopTest, ::testing::Range(0, 5));

}  // namespace
}  // namespace cathplan
