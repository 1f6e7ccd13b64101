// The oracle's settle at via point 0 (TrackRunOptions::settle_oracle: the plant's own plan)
// and the task-space law (README § Closed-loop tracking): the
// plant's chart read exactly, an exact plant reproduces the plan (no feedback where none is
// due), the closed loop against plants whose stiffness or surface slope are not the model's
// on the bundled catheter's three paths and the planner's set-ups, the robustness grid, and
// the replay of a settled run with friction.
#include <cmath>

#include "model/model_io.h"
#include "tests/tracking/mismatch.h"
#include "tests/tracking/tracking_fixture.h"
#include "tracking/settle.h"

namespace cathplan {
namespace {

using testing::Validated;

using testing::PaperCatheterProto;

Vec3 ChartToSpace(const Model& m, const Eigen::Vector2d& y) {
  return m.chart->origin + y[0] * m.chart->e1 + y[1] * m.chart->e2;
}

// The task-space law as the README's experiment runs it.
TrackRunOptions TaskSpace(double noise, int delay, double step = PlanOptions().step) {
  TrackRunOptions o;
  o.noise = o.controller.measurement_noise = noise;
  o.controller.delay = delay;
  o.controller.plan.step = step;
  o.controller.task_space = true;
  o.controller.estimate_jacobian = true;
  o.controller.along_share = 1.0;
  o.controller.bias_walk_per_motion = 0.1;
  o.settle = o.settle_oracle = true;  // the oracle: these tests are of the task-space law
  o.settle_iterations = 5;
  return o;
}

// The largest distance from the plan's point on the path: a tip that stays on the path
// without moving along it has a small path error but not this.
double EndGap(const TrackResult& r) {
  double gap = 0.0;
  for (size_t k = std::max(0, r.first_path_step); k < r.steps.size(); ++k) {
    gap = std::max(gap, (r.steps[k].true_surface - r.steps[k].desired).norm());
  }
  return gap;
}

TEST(SettleTest, ViaPointsOnAPlaneMovedInItselfShiftByTheMoveExactly) {
  // The plant's chart origin is its plane's point: a plane (and base) translated by t within
  // the plane reads the nominal chart's y at y - [e1 e2]^T t, whatever t.
  const v1::Model paper = PaperCatheterProto();
  const Model nominal = Validated(paper);
  const std::vector<Eigen::Vector2d> via = Trajectory("rhomboid", DefaultTrajectoryCenter(), 0.008, 0.004);
  for (const Eigen::Vector2d& t : {Eigen::Vector2d(0.0012, -0.0007), Eigen::Vector2d(-0.02, 0.013)}) {
    v1::Model moved = paper;
    testing::TranslateRigidly(&moved, t[0] * nominal.chart->e1 + t[1] * nominal.chart->e2);
    const Model truth = Validated(moved);
    std::vector<Eigen::Vector2d> out;
    std::string why;
    ASSERT_TRUE(ViaInPlantChart(nominal, truth, via, &out, &why)) << why;
    ASSERT_EQ(out.size(), via.size());
    for (size_t i = 0; i < via.size(); ++i) EXPECT_LT((out[i] - (via[i] - t)).norm(), 1e-12) << i;
  }
  // Tilted: every point lands on the plant's surface, below its nominal point.
  v1::Model tilted = paper;
  testing::MovePlane(&tilted, 0.002, 3.0 * M_PI / 180, ChartToSpace(nominal, DefaultTrajectoryCenter()));
  const Model truth = Validated(tilted);
  std::vector<Eigen::Vector2d> out;
  std::string why;
  ASSERT_TRUE(ViaInPlantChart(nominal, truth, via, &out, &why)) << why;
  for (size_t i = 0; i < via.size(); ++i) {
    const Vec3 x = truth.chart->origin + out[i][0] * truth.chart->e1 + out[i][1] * truth.chart->e2;
    EXPECT_LT(std::abs(truth.surface->Value(x)), 1e-9) << i;
    const Vec3 d = x - ChartToSpace(nominal, via[i]);
    EXPECT_LT((d - d.dot(truth.chart->normal) * truth.chart->normal).norm(), 1e-9) << i;  // along the normal
  }
}

TEST(SettleTest, StartOnPathNeedsTheTaskSpaceLaw) {
  const Model nominal = Validated(PaperCatheterProto());
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), 0.008, 0.004);
  TrackingController c;
  std::string why;
  Status status;
  ASSERT_TRUE(c.Start(nominal, VectorXd::Zero(6), via, TrackingOptions(), &why, &status)) << why;
  EXPECT_FALSE(c.StartOnPath(c.plan().steps[c.plan().first_path_step].currents, &why));
  EXPECT_NE(why.find("task-space"), std::string::npos) << why;
  TrackingOptions bad;
  bad.task_space = true;
  bad.horizon = 5;
  EXPECT_FALSE(bad.IsValid(&why));
  EXPECT_NE(why.find("horizon"), std::string::npos) << why;
}

// With the plant the model and no noise the task-space loop feeds nothing back: every true
// tip on the path is the plan's, settled or not, at delay 0 and 2 (the Smith predictor's
// motions are the plan's own where the increments are).
TEST(TaskSpaceTest, AnExactPlantReproducesThePlan) {
  const v1::Model paper = PaperCatheterProto();
  const Model m = Validated(paper);
  for (const char* path : {"circle", "rectangle", "rhomboid"}) {
    const auto via = Trajectory(path, DefaultTrajectoryCenter(), 0.008, 0.004);
    for (int delay : {0, 2}) {
      for (bool settle : {false, true}) {
        TrackRunOptions o = TaskSpace(0.0, delay);
        o.settle = o.settle_oracle = settle;
        o.settle_iterations = 0;
        const TrackResult r = RunTrack(m, m, VectorXd::Zero(6), via, o);
        ASSERT_TRUE(r.is_success()) << path << ": " << r.message;
        double worst = 0.0;
        for (size_t k = r.first_path_step; k < r.steps.size(); ++k) {
          worst = std::max(worst, (r.steps[k].true_surface - r.steps[k].desired).norm());
        }
        EXPECT_LT(worst, 1e-8) << path << " delay " << delay << (settle ? " settled" : "");
      }
    }
  }
}

// The line on plants the paper names (stiffness 15 % low; the surface tilted 3
// degrees about the path's centre), frictionless, settled at via point 0, noise 0.2 mm,
// delay 1: the closed loop under 0.3 mm rms on all three paths, and under the open loop's
// (which on the softer catheter's circle is over 1 mm, and on its rectangle leaves the
// surface).
TEST(TaskSpaceTest, ClosedLoopUnderAThirdOfAMillimetreOnStiffnessAndTilt) {
  const v1::Model paper = PaperCatheterProto();
  const Model nominal = Validated(paper);
  for (int kind = 0; kind < 2; ++kind) {
    v1::Model t = paper;
    if (kind == 0) testing::ScaleStiffness(&t, 0.85);
    if (kind == 1) testing::MovePlane(&t, 0.0, 3.0 * M_PI / 180, ChartToSpace(nominal, DefaultTrajectoryCenter()));
    const Model truth = Validated(t);
    for (const char* path : {"circle", "rectangle", "rhomboid"}) {
      const auto via = Trajectory(path, DefaultTrajectoryCenter(), 0.008, 0.004);
      TrackRunOptions o = TaskSpace(2e-4, 1);
      const TrackResult closed = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
      o.controller.open_loop = true;
      const TrackResult open = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
      std::printf("%s %s: open %s rms %.3f max %.3f mm, closed %s rms %.3f max %.3f mm, largest lag %.3f mm\n",
                  kind ? "tilt 3 deg" : "stiffness -15%", path, StatusName(open.status), 1e3 * open.rms_error,
                  1e3 * open.max_error, StatusName(closed.status), 1e3 * closed.rms_error, 1e3 * closed.max_error,
                  1e3 * EndGap(closed));
      ASSERT_TRUE(closed.is_success()) << path << ": " << closed.message;
      EXPECT_LT(closed.rms_error, 0.3e-3) << path;
      EXPECT_LT(EndGap(closed), 2.0 * o.controller.plan.step) << path;  // it went round
      if (open.is_success()) {
        EXPECT_LT(1.5 * closed.rms_error, open.rms_error) << path;
      }
      if (kind == 0 && std::string(path) == "circle") {
        ASSERT_TRUE(open.is_success()) << open.message;
        EXPECT_GT(open.rms_error, 1e-3);
      }
    }
  }
}

// The plane 2 mm nearer (frictionless): the plan releases its force along the path
// (about 2 mN at via point 0 to a tenth of it), and the plant's tip lifts off with it, open
// and closed loop; hold_force presses by what the feedforward releases, and the closed
// loop goes round every path on the surface.
TEST(TaskSpaceTest, HoldForceKeepsTheTipOnANearerPlane) {
  const v1::Model paper = PaperCatheterProto();
  const Model nominal = Validated(paper);
  v1::Model t = paper;
  testing::MovePlane(&t, 0.002, 0.0, ChartToSpace(nominal, DefaultTrajectoryCenter()));
  const Model truth = Validated(t);
  for (const char* path : {"circle", "rectangle", "rhomboid"}) {
    const auto via = Trajectory(path, DefaultTrajectoryCenter(), 0.008, 0.004);
    TrackRunOptions o = TaskSpace(2e-4, 1);
    const TrackResult plain = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
    o.controller.hold_force = true;
    const TrackResult held = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
    std::printf("plane 2 mm nearer, %s: closed %s rms %.3f mm, with hold_force %s rms %.3f max %.3f mm\n", path,
                StatusName(plain.status), 1e3 * plain.rms_error, StatusName(held.status), 1e3 * held.rms_error,
                1e3 * held.max_error);
    ASSERT_TRUE(held.is_success()) << path << ": " << held.message;
    EXPECT_LT(EndGap(held), 2.0 * o.controller.plan.step) << path;
    EXPECT_LT(held.rms_error, 0.6e-3) << path;
    double worst = 0.0;
    std::string why;
    ASSERT_TRUE(testing::ReplayRun(truth, held, &worst, &why)) << why;
    EXPECT_LT(worst, 1e-6) << path;
  }
}

// Noise 0 to 0.5 mm x delay 0 to 3 on the softer catheter's circle: every run completes and
// no oscillation grows (the last third's largest error at most 1.5 x the middle third's
// plus twice the noise).
TEST(TaskSpaceTest, RobustnessGrid) {
  const v1::Model paper = PaperCatheterProto();
  const Model nominal = Validated(paper);
  v1::Model t = paper;
  testing::ScaleStiffness(&t, 0.85);
  const Model truth = Validated(t);
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), 0.008, 0.004);
  for (double noise : {0.0, 2e-4, 5e-4}) {
    std::printf("noise %.1f mm:", 1e3 * noise);
    for (int delay = 0; delay <= 3; ++delay) {
      const TrackResult r = RunTrack(nominal, truth, VectorXd::Zero(6), via, TaskSpace(noise, delay));
      ASSERT_TRUE(r.is_success()) << "noise " << noise << " delay " << delay << ": " << r.message;
      const int n = static_cast<int>(r.steps.size()) - r.first_path_step, a = r.first_path_step + n / 3,
                b = r.first_path_step + 2 * n / 3;
      double middle = 0.0, last = 0.0;
      for (int k = a; k < b; ++k) middle = std::max(middle, r.steps[k].error);
      for (int k = b; k < static_cast<int>(r.steps.size()); ++k) last = std::max(last, r.steps[k].error);
      EXPECT_LE(last, 1.5 * middle + 2.0 * noise) << "noise " << noise << " delay " << delay;
      EXPECT_LT(EndGap(r), 2.0 * PlanOptions().step) << "noise " << noise << " delay " << delay;
      std::printf(" d%d %.3f/%.3f", delay, 1e3 * r.rms_error, 1e3 * r.max_error);
    }
    std::printf(" (rms/max mm)\n");
  }
}

// The planner's set-ups of our own, each catheter 15 % softer: settled and closed, the loop
// completes and beats the open loop where that completes.
class TaskSpaceSetUpTest : public ::testing::TestWithParam<int> {};

TEST_P(TaskSpaceSetUpTest, ClosedLoopBeatsOpenLoopOnASofterCatheter) {
  const setups::Setup& s = setups::All()[GetParam()];
  const testing::LoadedSetup nominal = testing::LoadSetup(s);
  v1::Model t = nominal.proto;
  testing::ScaleStiffness(&t, 0.85);
  const Model truth = Validated(t);
  const TrackRunOptions base = testing::SetupOptions(s);
  TrackRunOptions o = TaskSpace(base.noise, 1, base.controller.plan.step);
  const auto via = testing::SetupCircle(s, o);
  const TrackResult closed = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  o.controller.open_loop = true;
  const TrackResult open = RunTrack(nominal.model, truth, setups::StartCurrents(s), via, o);
  std::printf("%s softer: open %s rms %.3f max %.3f mm, closed %s rms %.3f max %.3f mm, largest lag %.3f mm\n", s.name,
              StatusName(open.status), 1e3 * open.rms_error, 1e3 * open.max_error, StatusName(closed.status),
              1e3 * closed.rms_error, 1e3 * closed.max_error, 1e3 * EndGap(closed));
  ASSERT_TRUE(closed.is_success()) << s.name << ": " << closed.message;
  EXPECT_LT(EndGap(closed), 2.0 * o.controller.plan.step) << s.name;
  if (open.is_success()) {
    EXPECT_LT(closed.rms_error, open.rms_error) << s.name;
  }
  double worst = 0.0;
  std::string why;
  ASSERT_TRUE(testing::ReplayRun(truth, closed, &worst, &why)) << why;
  EXPECT_LT(worst, 1e-6) << s.name;
}

INSTANTIATE_TEST_SUITE_P(PlannerSetUps, TaskSpaceSetUpTest, ::testing::Range(0, 5),
                         [](const ::testing::TestParamInfo<int>& i) {
                           std::string n = setups::All()[i.param].name;
                           for (char& c : n) c = std::isalnum(static_cast<unsigned char>(c)) ? c : '_';
                           return n;
                         });

// Honesty with a settle and friction (the softer catheter with mu_s 0.3, mu_k 0.2): the
// recorded currents, the settle's included, replayed on a fresh plant give the recorded true
// tips and stick/slip flags, open and closed loop, whether the run completes or not.
TEST(TaskSpaceTest, ASettledRunWithFrictionReplays) {
  const v1::Model paper = PaperCatheterProto();
  const Model nominal = Validated(paper);
  v1::Model t = paper;
  testing::ScaleStiffness(&t, 0.85);
  t.mutable_surface()->mutable_friction()->set_static_(0.3);
  t.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  const Model truth = Validated(t);
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), 0.008, 0.004);
  for (bool open_loop : {true, false}) {
    TrackRunOptions o = TaskSpace(2e-4, 1);
    o.controller.open_loop = open_loop;
    const TrackResult r = RunTrack(nominal, truth, VectorXd::Zero(6), via, o);
    ASSERT_GT(r.steps.size(), 5u) << r.message;
    double worst = 0.0;
    int flags_differ = 0;
    std::string why;
    ASSERT_TRUE(testing::ReplayRun(truth, r, &worst, &why, &flags_differ)) << why;
    EXPECT_LT(worst, 1e-6);
    EXPECT_EQ(flags_differ, 0);
    std::printf("friction, %s: %s rms %.3f mm (%zu steps) %s\n", open_loop ? "open" : "closed", StatusName(r.status),
                1e3 * r.rms_error, r.steps.size(), r.message.c_str());
  }
}

}  // namespace
}  // namespace cathplan
