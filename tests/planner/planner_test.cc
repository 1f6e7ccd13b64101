// The actuation update of eq. (12) and Algorithm 1's guarantees: bounded, limited, named.
#include "kkt/solve.h"
#include "planner/planner.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

struct ContactPoint {
  Model model = testing::PaperCatheter();
  VectorXd u = (VectorXd(6) << 0.05, -0.05, 0, 0.05, -0.05, 0.02).finished();
  EquilibriumResult eq;
  Jacobians J;
  ContactPoint() {
    eq = SolveEquilibrium(model, u, VectorXd::Zero(27), {});
    Data data(model);
    KktSystem kkt(model);
    std::string why;
    EXPECT_TRUE(eq.in_contact);
    EXPECT_TRUE(ComputeJacobians(model, u, eq, data, kkt, &J, &why)) << why;
  }
};

TEST(ActuationUpdateTest, MeetsTheSurfaceMotionAndIsTheMinimiser) {
  ContactPoint c;
  PlanOptions options;
  options.gamma = 0.5;
  const Eigen::Vector2d dy(0.001, -0.0005);
  VectorXd du;
  double dv = 0.0;
  std::string why;
  ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
  EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-12 * dy.norm());
  // Optimality: any feasible perturbation (in the null space of A) raises the objective.
  const MatrixXd& Jq = c.J.dtheta_du;
  const MatrixXd Jk = c.J.J_tip_theta;
  const MatrixXd P = MatrixXd::Identity(27, 27) - Jk.transpose() * (Jk * Jk.transpose()).inverse() * Jk;
  auto objective = [&](const VectorXd& x) {
    return 0.5 * (x.squaredNorm() + options.gamma * (P * Jq * x).squaredNorm());
  };
  Eigen::FullPivLU<MatrixXd> lu(c.J.J_surface_u);
  const MatrixXd null = lu.kernel();
  ASSERT_EQ(null.cols(), 4);
  for (int k = 0; k < null.cols(); ++k) {
    for (double eps : {1e-4, -1e-4}) {
      EXPECT_GT(objective(du + eps * null.col(k)), objective(du));
    }
  }
  EXPECT_NEAR(dv, (P * Jq * du).norm(), 1e-12 + 1e-9 * dv);
}

TEST(ActuationUpdateTest, GammaDampsInternalMotion) {
  ContactPoint c;
  const Eigen::Vector2d dy(0.001, 0.001);
  double previous = std::numeric_limits<double>::infinity();
  for (double gamma : {0.0, 0.1, 1.0, 10.0, 100.0}) {
    PlanOptions options;
    options.gamma = gamma;
    VectorXd du;
    double dv = 0.0;
    std::string why;
    ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
    std::printf("  gamma %6.1f  |dv| = %.4e rad  |du| = %.4e A\n", gamma, dv, du.norm());
    EXPECT_LT(dv, previous);
    previous = dv;
  }
}

TEST(ActuationUpdateTest, CurrentLimitIsNeverExceeded) {
  ContactPoint c;
  PlanOptions options;
  options.max_current = 0.055;
  const Eigen::Vector2d dy(0.0005, 0.0002);
  VectorXd du;
  double dv = 0.0;
  std::string why;
  if (ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) {
    EXPECT_LE((c.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
    EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-10);
  } else {
    EXPECT_NE(why.find("current limit"), std::string::npos) << why;
  }
}

TEST(PlannerTest, ViaPointOffTheWorkspaceEndsUnreachableInBoundedTimeNamingIt) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  options.max_steps = 400;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), {Eigen::Vector2d(0.5, 0.5)}, options);
  EXPECT_EQ(plan.status, Status::kUnreachable) << plan.message;
  EXPECT_NE(plan.message.find("via point 0"), std::string::npos) << plan.message;
  EXPECT_LE(static_cast<int>(plan.steps.size()), options.max_steps + 1);
}

TEST(PlannerTest, EveryStepStaysWithinTheCurrentLimit) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  options.max_current = 0.08;
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_GT(plan.steps.size(), 3u) << plan.message;
  for (const PlanStep& s : plan.steps) {
    EXPECT_LE(s.currents.cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
  }
  if (!plan.is_success()) {
    EXPECT_FALSE(plan.message.empty());
  }
}

TEST(PlannerTest, ReplayedStepsReproduceThePlannedTip) {
  // Every step's currents, re-solved with Ipopt from the previous step's equilibrium,
  // give the step's tip: the plan is a sequence of true equilibria on one branch.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  ASSERT_GT(plan.steps.size(), 5u) << plan.message;
  EquilibriumOptions options;
  options.solver = SolverKind::kIpopt;
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    const PlanStep& prev = plan.steps[s - 1];
    const EquilibriumResult r =
        SolveEquilibrium(model, plan.steps[s].currents, prev.theta, options, prev.contact_force);
    ASSERT_TRUE(r.is_success()) << "step " << s << ": " << r.message;
    EXPECT_LT((r.tip - plan.steps[s].tip).norm(), 1e-6) << "step " << s;
  }
}

TEST(PlannerTest, BadRequestsNameTheField) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  EXPECT_EQ(PlanPath(model, VectorXd::Zero(6), {}, options).status, Status::kInvalidRequest);
  options.alpha = 1.5;
  const PlanResult r = PlanPath(model, VectorXd::Zero(6), {Eigen::Vector2d(0, 0)}, options);
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("alpha"), std::string::npos);
  EXPECT_EQ(PlanPath(model, VectorXd::Zero(5), {Eigen::Vector2d(0, 0)}, {}).status,
            Status::kInvalidRequest);
}

}  // namespace
}  // namespace cathplan

namespace cathplan {
namespace {

class PaperTrajectoryTest : public ::testing::TestWithParam<const char*> {};

TEST_P(PaperTrajectoryTest, CompletesWithinThePathErrorBounds) {
  // sigma = 2 mm, alpha = 0.5 (the paper's), the default trajectory of the bundled catheter.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory(GetParam(), DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanOptions options;
  options.step = 0.002;
  options.alpha = 0.5;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  std::printf("  %s: %zu steps, rms %.3f mm, max %.3f mm\n", GetParam(), plan.steps.size(),
              1e3 * plan.rms_error, 1e3 * plan.max_error);
  EXPECT_LT(plan.rms_error, 0.3e-3);
  EXPECT_LT(plan.max_error, 1e-3);
  // Independent of the plan's own bookkeeping: every path step is in contact, near the
  // polyline, and the closed path ends where it began.
  ASSERT_GE(plan.first_path_step, 0);
  for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
    EXPECT_TRUE(plan.steps[s].in_contact) << "step " << s;
    EXPECT_LT(DistanceToPolyline(via, plan.steps[s].surface), 1e-3) << "step " << s;
  }
  EXPECT_LT((plan.steps.back().surface - via.front()).norm(), options.alpha * options.step + 1e-12);
}

INSTANTIATE_TEST_SUITE_P(Paper, PaperTrajectoryTest,
                         ::testing::Values("circle", "rectangle", "rhomboid"));

}  // namespace
}  // namespace cathplan
