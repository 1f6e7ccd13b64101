// Contact: the multiplier is the normal force that balances eq. (8); every backend reaches
// the same equilibrium; a saddle is reported as unstable.
#include "kkt/solve.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

struct Case {
  const char* name;
  std::vector<double> u;
  bool contact;
};

class PaperCatheterContactTest : public ::testing::TestWithParam<Case> {};

EquilibriumResult Solve(const Model& model, const VectorXd& u, SolverKind solver) {
  EquilibriumOptions options;
  options.solver = solver;
  return SolveEquilibrium(model, u, VectorXd::Zero(model.num_dofs()), options);
}

TEST_P(PaperCatheterContactTest, EveryBackendBalancesTheGradientWithTheContactForce) {
  const Model model = testing::PaperCatheter();
  const VectorXd u = Eigen::Map<const VectorXd>(GetParam().u.data(), GetParam().u.size());
  const EquilibriumResult newton = Solve(model, u, SolverKind::kNewton);
  const EquilibriumResult ipopt = Solve(model, u, SolverKind::kIpopt);
  const EquilibriumResult nlopt = Solve(model, u, SolverKind::kNlopt);
  for (const EquilibriumResult* r : {&newton, &ipopt, &nlopt}) {
    SCOPED_TRACE(SolverName(r->solver));
    ASSERT_EQ(r->status, Status::kOk) << r->message;
    EXPECT_EQ(r->in_contact, GetParam().contact);
    EXPECT_GE(r->contact_force, 0.0);
    if (!GetParam().contact) {
      EXPECT_EQ(r->contact_force, 0.0);
    }
    EXPECT_LE(r->contact_gap, kContactTolerance);
  }
  // Newton meets its tolerance on eq. (8), Ipopt the contract's 1e-9; SLSQP stops near it.
  EXPECT_LE(newton.kkt_residual, EquilibriumOptions().tolerance);
  EXPECT_LT(ipopt.kkt_residual, 1e-9);
  EXPECT_LT(nlopt.kkt_residual, 1e-8);
  // The same equilibrium.
  EXPECT_LT((ipopt.theta - newton.theta).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_LT((nlopt.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-6);
  if (GetParam().contact) {
    EXPECT_GT(newton.contact_force, 0.0);
    EXPECT_NEAR(ipopt.contact_force, newton.contact_force, 1e-5 * newton.contact_force);
  }
  // lambda is the normal force: with it the residual of eq. (8) is tiny, without it not.
  if (GetParam().contact) {
    Data data(model);
    ForwardKinematics(model, newton.theta, data);
    ComputeLoads(model, u, Vec3::Zero(), data);
    VectorXd g(model.num_dofs()), a(model.num_dofs());
    Gradient(model, data, g);
    ContactGradient(model, data, a);
    const double lambda_fit = -a.dot(g) / a.squaredNorm();
    EXPECT_NEAR(lambda_fit, newton.contact_force, 1e-9 * newton.contact_force);
    EXPECT_GT(g.norm(), 1e3 * (g + newton.contact_force * a).norm());
  }
}

INSTANTIATE_TEST_SUITE_P(
    Currents, PaperCatheterContactTest,
    ::testing::Values(Case{"free_zero", {0, 0, 0, 0, 0, 0}, false},
                      Case{"free_bent", {0, 0.1, 0, 0, 0.1, 0}, false},
                      Case{"contact_c1", {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050}, true},
                      Case{"contact_mixed", {0.05, -0.05, 0, 0.05, -0.05, 0.02}, true},
                      Case{"free_x", {0.1, 0, 0, 0.1, 0, 0}, false}),
    [](const ::testing::TestParamInfo<Case>& param) { return param.param.name; });

TEST(ContactTest, FreeSpaceModelHasNoContactForce) {
  const Model model = testing::Validated(testing::UniformRodProto(8));
  const EquilibriumResult r = Solve(model, VectorXd(), SolverKind::kIpopt);
  ASSERT_TRUE(r.is_success()) << r.message;
  EXPECT_FALSE(r.in_contact);
  EXPECT_EQ(r.contact_force, 0.0);
}

// A uniform rod along z pressed sideways onto the plane x = 0 (normal -x) by a lateral
// tip force, and compressed along its axis by a dead tip load P. The straight rod is a
// stationary point with lambda = the lateral force (the constraint gradient is not zero:
// bending about y moves the tip into the plane). Below the Euler load of the clamped-free
// column (pi^2 EI / 4 L^2) the tangent space is stable; beyond it, bending about x is not.
Model PressedColumn(double P_over_Euler) {
  const double L = 0.1, EI = 2e-5;
  const double euler = M_PI * M_PI * EI / (4 * L * L);
  v1::Model proto = testing::UniformRodProto(12, L, EI);
  auto* f = proto.add_forces();
  f->set_link(12);
  f->set_distance(proto.links(12).length());
  testing::SetVec(f->mutable_force(), {0.002, 0, -P_over_Euler * euler});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0, 0, 0});
  testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
  testing::SetVec(pl->mutable_axis(), {0, 0, 1});
  return testing::Validated(proto);
}

TEST(ContactTest, ColumnPressedOntoThePlaneBelowItsBucklingLoadIsStable) {
  const Model model = PressedColumn(0.8);
  for (SolverKind s : {SolverKind::kNewton, SolverKind::kIpopt}) {
    const EquilibriumResult r = Solve(model, VectorXd(), s);
    EXPECT_EQ(r.status, Status::kOk) << SolverName(s) << ": " << r.message;
    EXPECT_TRUE(r.stable);
    EXPECT_TRUE(r.in_contact);
    EXPECT_NEAR(r.contact_force, 0.002, 1e-9);
  }
}

TEST(ContactTest, ColumnPressedOntoThePlaneBeyondItsBucklingLoadIsReportedUnstable) {
  const Model model = PressedColumn(1.5);
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kNewton, SolverKind::kIpopt}) {
    const EquilibriumResult r = Solve(model, VectorXd(), s);
    EXPECT_EQ(r.status, Status::kUnstable) << SolverName(s) << ": " << r.message;
    EXPECT_FALSE(r.stable);
    EXPECT_FALSE(r.is_success());
    EXPECT_FALSE(r.message.empty());
  }
}

TEST(ContactTest, BadRequestsAreStatusesNamingTheField) {
  const Model model = testing::PaperCatheter();
  EquilibriumResult r = SolveEquilibrium(model, VectorXd::Zero(2), VectorXd::Zero(27), {});
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("currents"), std::string::npos);
  VectorXd start = VectorXd::Zero(27);
  start[4] = std::nan("");
  r = SolveEquilibrium(model, VectorXd::Zero(6), start, {});
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("start_theta[4]"), std::string::npos);
}

TEST(ContactTest, HardProblemsEndInBoundedTimeWithAStatus) {
  // Enormous currents: a hard, violently bent problem. Whatever the outcome, a status and
  // finite numbers come back within the iteration limits.
  const Model model = testing::PaperCatheter();
  VectorXd u = VectorXd::Constant(6, 50.0);
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kIpopt, SolverKind::kNlopt}) {
    EquilibriumOptions options;
    options.solver = s;
    options.max_iterations = 50;
    options.max_seconds = 2.0;
    const EquilibriumResult r = SolveEquilibrium(model, u, VectorXd::Zero(27), options);
    EXPECT_TRUE(r.theta.allFinite());
    if (!r.is_success()) {
      EXPECT_FALSE(r.message.empty());
    }
  }
}

}  // namespace
}  // namespace cathplan
