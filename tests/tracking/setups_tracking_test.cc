// Closed-loop tracking on catheters and surfaces of our own: the planner's five set-ups
// (tests/planner/setups, through their shared fixture), each plant moved rigidly by an
// offset in proportion to its path, so that the truth is known (the chart offset is exact).
#include "tests/tracking/mismatch.h"
#include "tests/tracking/tracking_fixture.h"

namespace cathplan {
namespace {

using testing::LoadSetup;

class SetUpTrackingTest : public ::testing::TestWithParam<int> {};

TEST_P(SetUpTrackingTest, ClosedLoopRemovesARigidOffset) {
  const setups::Setup& s = setups::All()[GetParam()];
  const testing::LoadedSetup nominal = LoadSetup(s);
  // The offset, the noise and sigma scale with the path (the bundled catheter's 8 mm circle:
  // (1.2, -0.7) mm, 0.2 mm, 2 mm).
  const double scale = testing::SetupScale(s);
  v1::Model shifted = nominal.proto;
  const Eigen::Vector2d b_true = scale * Eigen::Vector2d(0.0012, -0.0007);
  testing::TranslateRigidly(&shifted, b_true[0] * nominal.model.chart->e1 + b_true[1] * nominal.model.chart->e2);
  const Model truth = testing::Validated(shifted);
  TrackRunOptions o = testing::SetupOptions(s);
  const auto via = testing::SetupCircle(s, o);
  const TrackResult closed = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.open_loop = true;
  const TrackResult open = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  ASSERT_TRUE(closed.is_success()) << s.name << ": " << closed.message;
  std::printf("%s: open %s rms %.3f mm max %.3f mm, closed rms %.3f mm max %.3f mm\n", s.name,
              StatusName(open.status), 1e3 * open.rms_error, 1e3 * open.max_error, 1e3 * closed.rms_error,
              1e3 * closed.max_error);
  // The open loop carries the offset across the path (when it stays on the surface).
  if (open.is_success()) {
    EXPECT_LT(2.0 * closed.rms_error, open.rms_error) << s.name;
  }
  // The bound (the paths are 8 to 16 mm across, the noise 0.1 to 0.2 mm).
  EXPECT_LT(closed.rms_error, 0.3e-3) << s.name;
  // The estimate converges to the offset: the last ten steps' mean within the noise.
  Eigen::Vector2d mean = Eigen::Vector2d::Zero();
  for (size_t k = closed.steps.size() - 10; k < closed.steps.size(); ++k) mean += closed.steps[k].bias / 10.0;
  EXPECT_LT((mean - b_true).norm(), 0.5 * o.noise + 0.1 * b_true.norm()) << s.name;
  // keep_model_contact keeps the working case working: the same bound with it on.
  o.controller.open_loop = false;
  o.controller.keep_model_contact = true;
  const TrackResult kept = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  ASSERT_TRUE(kept.is_success()) << s.name << ": " << kept.message;
  EXPECT_LT(kept.rms_error, 0.3e-3) << s.name;
  std::printf("%s: closed with keep_model_contact rms %.3f mm max %.3f mm\n", s.name, 1e3 * kept.rms_error,
              1e3 * kept.max_error);
}

// The surface tilted 3 degrees about the path's centre: the run with keep_model_contact
// completes, and replaying its currents reproduces its true tips.
TEST_P(SetUpTrackingTest, KeepModelContactOnATiltedSurface) {
  const setups::Setup& s = setups::All()[GetParam()];
  const testing::LoadedSetup nominal = LoadSetup(s);
  if (!nominal.proto.surface().has_plane()) GTEST_SKIP() << s.name << ": not a plane";
  v1::Model tilted = nominal.proto;
  const Vec3 pivot = nominal.model.chart->origin + s.center[0] * nominal.model.chart->e1 + s.center[1] * nominal.model.chart->e2;
  testing::MovePlane(&tilted, 0.0, 3.0 * M_PI / 180, pivot);
  const Model truth = testing::Validated(tilted);
  TrackRunOptions o = testing::SetupOptions(s);
  const auto via = testing::SetupCircle(s, o);
  const TrackResult by_default = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.keep_model_contact = true;
  const TrackResult kept = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.open_loop = true;
  const TrackResult open = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s tilted 3 deg: open %s rms %.3f mm, default %s rms %.3f mm, keep_model_contact %s rms %.3f mm max %.3f mm\n",
              s.name, StatusName(open.status), 1e3 * open.rms_error, StatusName(by_default.status),
              1e3 * by_default.rms_error, StatusName(kept.status), 1e3 * kept.rms_error, 1e3 * kept.max_error);
  ASSERT_TRUE(kept.is_success()) << s.name << ": " << kept.message;
  double worst = 0.0;
  std::string why;
  ASSERT_TRUE(testing::ReplayRun(truth, kept, &worst, &why)) << why;
  EXPECT_LT(worst, 1e-6) << s.name;
}

INSTANTIATE_TEST_SUITE_P(PlannerSetUps, SetUpTrackingTest, ::testing::Range(0, 5),
                         [](const ::testing::TestParamInfo<int>& i) {
                           std::string n = setups::All()[i.param].name;
                           for (char& c : n) c = std::isalnum(static_cast<unsigned char>(c)) ? c : '_';
                           return n;
                         });

}  // namespace
}  // namespace cathplan
