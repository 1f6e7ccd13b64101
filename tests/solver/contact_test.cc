// Contact: the multiplier is the normal force that balances eq. (8); every backend reaches
// the same equilibrium; a saddle is reported as unstable.
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>

#include "kkt/newton.h"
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

// Eq. (8) at (theta, lambda), measured here from the model's gradient: the residual
// relative to the terms it balances, |K d - S^T tau + lambda a| / (|K d| + |S^T tau| +
// lambda |a|) with d = phi - rest and S^T tau the loads' torques, which means the same on
// any catheter (the contract's kkt_residual divides by max(1, |grad U|), which is 1 for
// these catheters: an absolute bound); and the multiplier that fits eq. (8) best in the
// least-squares sense, -a^T grad U / |a|^2, with the force (N) at the tip that the
// balanced terms amount to, (|K d| + |S^T tau|) / |a|, as its scale.
struct Balance {
  double relative_residual = 0.0;
  double lambda_fit = 0.0;
  double force_scale = 0.0;
};

Balance MeasureBalance(const Model& model, const VectorXd& u, const VectorXd& theta, double lambda) {
  const int N = model.num_dofs();
  Data data(model);
  ForwardKinematics(model, theta, data);
  ComputeLoads(model, u, Vec3::Zero(), data);
  VectorXd g(N), a(N), spring(N);
  Gradient(model, data, g);
  ContactGradient(model, data, a);
  for (int i = 0; i < model.num_joints(); ++i) {
    spring.segment<3>(3 * i) = model.stiffness[i].cwiseProduct(theta.segment<3>(3 * i) - model.rest[i]);
  }
  const VectorXd load = spring - g;  // S^T tau
  Balance b;
  const double scale = spring.norm() + load.norm() + lambda * a.norm();
  b.relative_residual = scale > 0.0 ? (g + lambda * a).norm() / scale : 0.0;
  if (a.squaredNorm() > 0.0) {
    b.lambda_fit = -a.dot(g) / a.squaredNorm();
    b.force_scale = (spring.norm() + load.norm()) / a.norm();
  }
  return b;
}

// Relative residuals of eq. (8) each solver reaches (MeasureBalance): Newton stops at
// kkt_residual 1e-11, absolute here, which is 1e-8 relative to terms of 1e-3 N m; Ipopt and
// NLopt (SLSQP) stop on tests of their own.
constexpr double kNewtonRelative = 1e-8, kIpoptRelative = 1e-5, kNloptRelative = 1e-4;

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
  // Relative residuals of eq. (8), measured here (MeasureBalance), per solver: Newton to
  // round-off, Ipopt and NLopt (SLSQP) to their stopping tests.
  const double kRelative[] = {kNewtonRelative, kIpoptRelative, kNloptRelative};
  int k = 0;
  for (const EquilibriumResult* r : {&newton, &ipopt, &nlopt}) {
    SCOPED_TRACE(SolverName(r->solver));
    ASSERT_EQ(r->status, Status::kOk) << r->message;
    EXPECT_EQ(r->in_contact, GetParam().contact);
    EXPECT_GE(r->contact_force, 0.0);
    EXPECT_LE(r->contact_gap, kContactTolerance);
    const Balance b = MeasureBalance(model, u, r->theta, r->contact_force);
    std::printf("  %-6s relative residual %.2e, lambda %.4e N, least-squares lambda %.4e N (scale %.2e N)\n",
                SolverName(r->solver), b.relative_residual, r->contact_force, b.lambda_fit, b.force_scale);
    if (!GetParam().contact) {
      // In free space eq. (8) holds with no contact force: the least-squares multiplier of
      // the solver's point is zero, relative to the force scale, to the same tolerance.
      EXPECT_LT(std::abs(b.lambda_fit), kRelative[k] * b.force_scale);
    }
    EXPECT_LT(b.relative_residual, kRelative[k++]);
  }
  // The contract's kkt_residual: Newton meets its tolerance, Ipopt the contract's 1e-9.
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
    // With lambda the residual is round-off relative to |grad U|; without it, all of it.
    EXPECT_LT((g + newton.contact_force * a).norm(), 1e-9 * g.norm());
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
  // A rod bent by gravity away from a plane it cannot reach: every solver finds it off the
  // plane, and eq. (8) holds there with no contact force: the least-squares multiplier of
  // the solver's point, measured here, is zero relative to the force scale.
  v1::Model proto = testing::UniformRodProto(8);
  for (auto& link : *proto.mutable_links()) link.set_mass(0.002);
  testing::SetVec(proto.mutable_gravity(), {-9.81, 0, 0});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0.02, 0, 0});
  testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
  testing::SetVec(pl->mutable_axis(), {0, 0, 1});
  const Model model = testing::Validated(proto);
  const double kRelative[] = {kNewtonRelative, kIpoptRelative, kNloptRelative};
  int k = 0;
  for (SolverKind solver : {SolverKind::kNewton, SolverKind::kIpopt, SolverKind::kNlopt}) {
    SCOPED_TRACE(SolverName(solver));
    const EquilibriumResult r = Solve(model, VectorXd(), solver);
    ASSERT_TRUE(r.is_success()) << r.message;
    EXPECT_FALSE(r.in_contact);
    EXPECT_LT(r.contact_gap, -0.01);  // m: clearly off the plane
    EXPECT_LT(r.tip.x(), -0.01);      // bent by gravity towards -x
    const Balance b = MeasureBalance(model, VectorXd(), r.theta, r.contact_force);
    EXPECT_LT(b.relative_residual, kRelative[k]);
    EXPECT_LT(std::abs(b.lambda_fit), kRelative[k] * b.force_scale);
    ++k;
  }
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
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kNewton, SolverKind::kIpopt, SolverKind::kIpoptLbfgs,
                       SolverKind::kNlopt}) {
    const EquilibriumResult r = Solve(model, VectorXd(), s);
    EXPECT_EQ(r.status, Status::kOk) << SolverName(s) << ": " << r.message;
    EXPECT_TRUE(r.stable);
    EXPECT_TRUE(r.in_contact);
    EXPECT_NEAR(r.contact_force, 0.002, 1e-9);
  }
}

TEST(ContactTest, ColumnPressedOntoThePlaneBeyondItsBucklingLoadIsReportedUnstable) {
  const Model model = PressedColumn(1.5);
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kNewton, SolverKind::kIpopt, SolverKind::kIpoptLbfgs,
                       SolverKind::kNlopt}) {
    const EquilibriumResult r = Solve(model, VectorXd(), s);
    EXPECT_EQ(r.status, Status::kUnstable) << SolverName(s) << ": " << r.message;
    EXPECT_FALSE(r.stable);
    EXPECT_FALSE(r.is_success());
    EXPECT_FALSE(r.message.empty());
  }
}

// The column of PressedColumn made five times stiffer in bending about x (the tip moving
// along the plane) than about y (the tip moving into it), compressed to 1.5 times its soft
// Euler load: its first buckling mode pushes the tip into the plane, which holds it.
Model PressedAnisotropicColumn() {
  const double L = 0.1, EI = 2e-5, n = 12;
  const double euler = M_PI * M_PI * EI / (4 * L * L);
  v1::Model proto = testing::UniformRodProto(12, L, EI);
  for (auto& joint : *proto.mutable_joints()) joint.mutable_stiffness()->Set(0, 5 * EI / (L / n));
  auto* f = proto.add_forces();
  f->set_link(12);
  f->set_distance(proto.links(12).length());
  testing::SetVec(f->mutable_force(), {0.002, 0, -1.5 * euler});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0, 0, 0});
  testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
  testing::SetVec(pl->mutable_axis(), {0, 0, 1});
  return testing::Validated(proto);
}

TEST(ContactTest, ColumnBucklingTowardsThePlaneIsHeldStableByIt) {
  // The Hessian of the Lagrangian has a negative eigenvalue (the column would buckle), but
  // only along motions that the plane forbids: restricted to the tangent space it is
  // positive definite, so the straight column pressed on the plane is a stable
  // equilibrium. Every solver, and Newton on every KKT backend, must say OK and stable.
  const Model model = PressedAnisotropicColumn();
  const int N = model.num_dofs();
  // The set-up is what it claims, by eigenvalues computed here: H_L has one negative
  // eigenvalue, the reduced Hessian (on a basis of a's complement from an SVD) none.
  {
    Data data(model);
    ForwardKinematics(model, VectorXd::Zero(N), data);
    ComputeLoads(model, VectorXd(), 0.002 * model.chart->normal, data);
    MatrixXd H(N, N);
    Hessian(model, data, H);
    VectorXd a(N);
    ContactGradient(model, data, a);
    const Eigen::VectorXd eig = Eigen::SelfAdjointEigenSolver<MatrixXd>(H).eigenvalues();
    EXPECT_LT(eig[0], 0.0);
    EXPECT_GT(eig[1], 0.0);
    const Eigen::JacobiSVD<MatrixXd> svd(a.transpose(), Eigen::ComputeFullV);
    const MatrixXd Z = svd.matrixV().rightCols(N - 1);
    EXPECT_GT(Eigen::SelfAdjointEigenSolver<MatrixXd>(Z.transpose() * H * Z).eigenvalues()[0], 0.0);
    // The proofs of stability from the factorisations (which spare the dense check): the
    // dense one by Finsler's lemma, the structured one by In(KKT) = In(H) + In(-a^T H^-1 a)
    // with H's one negative eigenvalue.
    for (KktBackend backend : {KktBackend::kDense, KktBackend::kStructured}) {
      KktSystem kkt(model, backend);
      ASSERT_TRUE(kkt.Factorize(model, data, /*active=*/true)) << KktBackendName(backend);
      EXPECT_TRUE(kkt.known_positive_definite()) << KktBackendName(backend);
      KktSystem prover(model, backend);
      EXPECT_TRUE(prover.ProveStable(model, data, /*active=*/true)) << KktBackendName(backend);
      KktSystem free(model, backend);
      EXPECT_FALSE(free.ProveStable(model, data, /*active=*/false)) << KktBackendName(backend);
    }
  }
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kIpopt, SolverKind::kIpoptLbfgs, SolverKind::kNlopt}) {
    const EquilibriumResult r = Solve(model, VectorXd(), s);
    EXPECT_EQ(r.status, Status::kOk) << SolverName(s) << ": " << r.message;
    EXPECT_TRUE(r.stable) << SolverName(s);
    EXPECT_TRUE(r.in_contact) << SolverName(s);
    EXPECT_NEAR(r.contact_force, 0.002, 1e-6) << SolverName(s);
  }
  for (KktBackend backend : {KktBackend::kDense, KktBackend::kStructured, KktBackend::kSparse}) {
    NewtonWorkspace ws(model, backend);
    const EquilibriumResult r = SolveWithNewton(model, VectorXd(), VectorXd::Zero(N), 0.0, {}, ws);
    EXPECT_EQ(r.status, Status::kOk) << KktBackendName(backend) << ": " << r.message;
    EXPECT_TRUE(r.stable) << KktBackendName(backend);
    EXPECT_NEAR(r.contact_force, 0.002, 1e-9) << KktBackendName(backend);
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
  // finite numbers come back within the iteration limits (NLopt counts evaluations, up to
  // 20 per iteration); an OK is a true equilibrium: eq. (8) holds to the solver's relative
  // tolerance, measured here, the tip and energy are those of its theta, and it lies on
  // the free side of the plane.
  const Model model = testing::PaperCatheter();
  VectorXd u = VectorXd::Constant(6, 50.0);
  for (SolverKind s : {SolverKind::kDefault, SolverKind::kIpopt, SolverKind::kNlopt}) {
    SCOPED_TRACE(SolverName(s));
    EquilibriumOptions options;
    options.solver = s;
    options.max_iterations = 50;
    options.max_seconds = 2.0;
    const EquilibriumResult r = SolveEquilibrium(model, u, VectorXd::Zero(27), options);
    ASSERT_TRUE(r.theta.allFinite());
    EXPECT_LE(r.iterations, (s == SolverKind::kNlopt ? 20 : 1) * options.max_iterations);
    if (!r.is_success()) {
      EXPECT_TRUE(r.status == Status::kNotConverged || r.status == Status::kUnstable) << StatusName(r.status);
      EXPECT_FALSE(r.message.empty());
      continue;
    }
    const Balance b = MeasureBalance(model, u, r.theta, r.contact_force);
    EXPECT_LT(b.relative_residual, r.solver == SolverKind::kNewton  ? kNewtonRelative
                                   : r.solver == SolverKind::kNlopt ? kNloptRelative
                                                                    : kIpoptRelative);
    Data data(model);
    ForwardKinematics(model, r.theta, data);
    EXPECT_LT((data.tip - r.tip).norm(), 1e-12);
    EXPECT_NEAR(Energy(model, u, data), r.energy, 1e-12 * std::abs(r.energy));
    EXPECT_LE(ContactFunction(model, data), kContactTolerance);
  }
}

}  // namespace
}  // namespace cathplan
