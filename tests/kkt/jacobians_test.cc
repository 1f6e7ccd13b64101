// The quasistatic Jacobians (eq. 7, 10 with the contact) against central differences of
// re-solved equilibria, for both KKT backends, in free space and in contact.
#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "kkt/solve.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

using testing::RelativeError;

struct Case {
  const char* name;
  std::vector<double> u;
  bool contact;
  KktBackend backend;
};

class JacobiansTest : public ::testing::TestWithParam<Case> {
 protected:
  void SetUp() override {
    model_ = testing::PaperCatheter();
    u_ = Eigen::Map<const VectorXd>(GetParam().u.data(), GetParam().u.size());
    options_.tolerance = 1e-15;  // re-solves as tight as round-off allows
    eq_ = Resolve(u_, VectorXd::Zero(model_.num_dofs()), 0.0);
    ASSERT_TRUE(eq_.is_success()) << eq_.message;
    ASSERT_EQ(eq_.in_contact, GetParam().contact);
  }

  // Warm-started from the base equilibrium, so every re-solve follows its branch.
  EquilibriumResult Resolve(const VectorXd& u, const VectorXd& start, double lambda) {
    NewtonWorkspace ws(model_, GetParam().backend);
    EquilibriumOptions o = options_;
    return SolveWithNewton(model_, u, start, lambda, o, ws);
  }

  Model model_;
  VectorXd u_;
  EquilibriumOptions options_;
  EquilibriumResult eq_;
};

TEST_P(JacobiansTest, MatchDifferencesOfReSolvedEquilibria) {
  Data data(model_);
  KktSystem kkt(model_, GetParam().backend);
  Jacobians J;
  std::string why;
  ASSERT_TRUE(ComputeJacobians(model_, u_, eq_, data, kkt, &J, &why)) << why;
  EXPECT_EQ(J.contact_active, GetParam().contact);

  const int N = model_.num_dofs(), M = model_.num_currents();
  MatrixXd fd_theta(N, M), fd_tip(3, M), fd_surface(2, M);
  VectorXd fd_lambda(M), fd_lambda_fit(M);
  // The multiplier that fits eq. (8) best at a re-solved equilibrium, -a^T grad U / |a|^2:
  // measured from the gradient, not the multiplier the solver reports (0 in free space by
  // construction).
  auto lambda_fit = [&](const EquilibriumResult& r, const VectorXd& u) {
    Data d(model_);
    ForwardKinematics(model_, r.theta, d);
    ComputeLoads(model_, u, Vec3::Zero(), d);
    VectorXd g(N), a(N);
    Gradient(model_, d, g);
    ContactGradient(model_, d, a);
    return -a.dot(g) / a.squaredNorm();
  };
  const double du = 1e-5;  // A; truncation ~du^2, round-off ~1e-16 / du
  for (int k = 0; k < M; ++k) {
    VectorXd up = u_, um = u_;
    up[k] += du;
    um[k] -= du;
    const EquilibriumResult p = Resolve(up, eq_.theta, eq_.contact_force);
    const EquilibriumResult m = Resolve(um, eq_.theta, eq_.contact_force);
    ASSERT_TRUE(p.is_success() && m.is_success()) << p.message << m.message;
    ASSERT_EQ(p.in_contact, eq_.in_contact);
    fd_theta.col(k) = (p.theta - m.theta) / (2 * du);
    fd_tip.col(k) = (p.tip - m.tip) / (2 * du);
    fd_surface.col(k) = (p.surface_coords - m.surface_coords) / (2 * du);
    fd_lambda[k] = (p.contact_force - m.contact_force) / (2 * du);
    fd_lambda_fit[k] = (lambda_fit(p, up) - lambda_fit(m, um)) / (2 * du);
  }
  EXPECT_LT(RelativeError(J.dtheta_du, fd_theta), 1e-6);
  EXPECT_LT(RelativeError(J.J_tip_u, fd_tip), 1e-6);
  EXPECT_LT(RelativeError(J.J_surface_u, fd_surface), 1e-6);
  if (GetParam().contact) {
    EXPECT_LT(RelativeError(J.dlambda_du, fd_lambda), 1e-6);
    // The tip stays on the plane: no normal motion, to round-off.
    const double normal = (model_.chart->normal.transpose() * J.J_tip_u).cwiseAbs().maxCoeff();
    EXPECT_LT(normal, 1e-12 * J.J_tip_u.cwiseAbs().maxCoeff());
    EXPECT_LT(RelativeError(J.dlambda_du, fd_lambda_fit), 1e-6);
  } else {
    // Off the plane no force arises as the currents change: dlambda/du is zero, relative to
    // the scale it would have in contact, |d(grad U)/du| / |a| (N/A).
    ForwardKinematics(model_, eq_.theta, data);
    MatrixXd df_du(N, M);
    ActuationMatrix(model_, data, df_du);
    VectorXd a(N);
    ContactGradient(model_, data, a);
    const double scale = df_du.cwiseAbs().maxCoeff() / a.norm();
    EXPECT_LT(fd_lambda_fit.cwiseAbs().maxCoeff(), 1e-6 * scale);
    EXPECT_LT((J.dlambda_du - fd_lambda_fit).cwiseAbs().maxCoeff(), 1e-6 * scale);
  }
}

TEST_P(JacobiansTest, FirstOrderPredictionErrorFallsFourFoldWhenTheStepHalves) {
  Data data(model_);
  KktSystem kkt(model_, GetParam().backend);
  Jacobians J;
  std::string why;
  ASSERT_TRUE(ComputeJacobians(model_, u_, eq_, data, kkt, &J, &why)) << why;
  VectorXd direction(model_.num_currents());
  direction << 0.3, -0.2, 0.1, 0.2, 0.25, -0.1;
  std::vector<double> errors;
  for (double scale : {4e-3, 2e-3, 1e-3, 5e-4}) {
    const VectorXd du = scale * direction;
    const EquilibriumResult r = Resolve(u_ + du, eq_.theta, eq_.contact_force);
    ASSERT_TRUE(r.is_success()) << r.message;
    errors.push_back((r.tip - eq_.tip - J.J_tip_u * du).norm());
  }
  for (size_t i = 1; i < errors.size(); ++i) {
    const double ratio = errors[i - 1] / errors[i];
    std::printf("  prediction error %.3e -> %.3e, ratio %.3f\n", errors[i - 1], errors[i], ratio);
    EXPECT_GT(ratio, 3.5);
    EXPECT_LT(ratio, 4.5);
  }
}

INSTANTIATE_TEST_SUITE_P(
    PaperCatheter, JacobiansTest,
    ::testing::Values(Case{"free_dense", {0.05, 0.02, 0, 0.05, 0.02, 0}, false, KktBackend::kDense},
                      Case{"free_sparse", {0.05, 0.02, 0, 0.05, 0.02, 0}, false, KktBackend::kSparse},
                      Case{"contact_dense", {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050}, true, KktBackend::kDense},
                      Case{"contact_sparse", {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050}, true, KktBackend::kSparse},
                      Case{"contact_structured", {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050}, true,
                           KktBackend::kStructured},
                      Case{"free_structured", {0.05, 0.02, 0, 0.05, 0.02, 0}, false, KktBackend::kStructured},
                      Case{"contact_mixed", {0.05, -0.05, 0, 0.05, -0.05, 0.02}, true,
                           KktBackend::kDense}),
    [](const ::testing::TestParamInfo<Case>& param) { return param.param.name; });

TEST(KktSystemTest, EveryBackendSolvesTheSameSystem) {
  // A large-deflection rod with a plane, both backends at the same point, free and active.
  const Model model = testing::Validated(testing::RichProto(12));
  Data data(model);
  std::mt19937 rng(7);
  ForwardKinematics(model, testing::RandomVector(model.num_dofs(), 0.4, rng), data);
  ComputeLoads(model, testing::RandomVector(model.num_currents(), 0.2, rng),
               0.003 * model.chart->normal, data);
  for (bool active : {false, true}) {
    KktSystem dense(model, KktBackend::kDense), sparse(model, KktBackend::kSparse),
        structured(model, KktBackend::kStructured);
    ASSERT_TRUE(dense.Factorize(model, data, active));
    ASSERT_TRUE(sparse.Factorize(model, data, active));
    ASSERT_TRUE(structured.Factorize(model, data, active));
    const VectorXd rhs = testing::RandomVector(model.num_dofs() + active, 1.0, rng);
    VectorXd xd, xs, xt;
    dense.Solve(rhs, &xd);
    sparse.Solve(rhs, &xs);
    structured.Solve(rhs, &xt);
    EXPECT_LT(RelativeError(xs, xd), 1e-9) << "active " << active;
    EXPECT_LT(RelativeError(xt, xd), 1e-9) << "active " << active;
    // A second solve with the same factorisation (the planner's pattern).
    const VectorXd rhs2 = testing::RandomVector(model.num_dofs() + active, 1.0, rng);
    dense.Solve(rhs2, &xd);
    structured.Solve(rhs2, &xt);
    EXPECT_LT(RelativeError(xt, xd), 1e-9) << "active " << active;
    // And it is the KKT solution: check the residual with the dense Hessian.
    MatrixXd H(model.num_dofs(), model.num_dofs());
    Hessian(model, data, H);
    VectorXd a(model.num_dofs());
    ContactGradient(model, data, a);
    VectorXd r = H * xs.head(model.num_dofs()) - rhs.head(model.num_dofs());
    if (active) r += a * xs[model.num_dofs()];
    EXPECT_LT(r.norm(), 1e-9 * rhs.norm() * H.norm());
    EXPECT_LT(sparse.nonzeros(), 200L * model.num_joints());
  }
}

}  // namespace
}  // namespace cathplan

namespace cathplan {
namespace {

TEST(KktSystemTest, EveryBackendSolvesTheSameSystemAtStableContacts) {
  // At stable equilibria in contact the dense backend takes its Cholesky path (H_L, or
  // H_L + rho a a^T), which the random points above, mostly indefinite, rarely reach: every
  // backend, through both Solve()s, must give the solution of [H_L a; a^T 0] x = r, with a
  // non-zero constraint row r_N, by the residual of that system itself.
  const Model paper = testing::PaperCatheter();
  // A rod of our own bent onto a plane by a lateral tip force.
  v1::Model proto = testing::UniformRodProto(10);
  auto* f = proto.add_forces();
  f->set_link(10);
  f->set_distance(proto.links(10).length());
  testing::SetVec(f->mutable_force(), {0.004, 0.001, 0});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0.01, 0, 0});
  testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
  testing::SetVec(pl->mutable_axis(), {0, 0, 1});
  const Model rod = testing::Validated(proto);
  std::mt19937 rng(5);
  struct Point { const Model* model; VectorXd u; };
  VectorXd u1(6), u2(6);
  u1 << 0.05, -0.05, 0, 0.05, -0.05, 0.02;
  u2 << -0.036, 0.133, 0.017, 0.036, -0.149, -0.050;
  int checked = 0;
  for (const Point& p : {Point{&paper, u1}, Point{&paper, u2}, Point{&rod, VectorXd()}}) {
    const Model& model = *p.model;
    const int N = model.num_dofs();
    const EquilibriumResult eq = SolveEquilibrium(model, p.u, VectorXd::Zero(N), {});
    ASSERT_TRUE(eq.is_success() && eq.in_contact) << eq.message;
    Data data(model);
    ForwardKinematics(model, eq.theta, data);
    ComputeLoads(model, p.u, eq.contact_force * model.chart->normal, data);
    MatrixXd K = MatrixXd::Zero(N + 1, N + 1);
    Hessian(model, data, K.topLeftCorner(N, N));
    VectorXd a(N);
    ContactGradient(model, data, a);
    K.topRightCorner(N, 1) = a;
    K.bottomLeftCorner(1, N) = a.transpose();
    MatrixXd R(N + 1, 3);
    for (int c = 0; c < 3; ++c) R.col(c) = testing::RandomVector(N + 1, 1.0, rng);
    for (KktBackend backend : {KktBackend::kDense, KktBackend::kStructured, KktBackend::kSparse}) {
      SCOPED_TRACE(KktBackendName(backend));
      KktSystem kkt(model, backend);
      ASSERT_TRUE(kkt.Factorize(model, data, /*active=*/true));
      if (backend != KktBackend::kSparse) {
        EXPECT_TRUE(kkt.known_positive_definite());
      }
      MatrixXd X;
      kkt.Solve(R, &X);
      EXPECT_LT((K * X - R).norm(), 1e-10 * K.norm() * X.norm());
      VectorXd x;
      kkt.Solve(VectorXd(R.col(1)), &x);
      EXPECT_LT((K * x - R.col(1)).norm(), 1e-10 * K.norm() * x.norm());
      ++checked;
    }
  }
  EXPECT_EQ(checked, 9);
}

TEST(KktSystemTest, StructuredInertiaDecidesStabilityLikeTheEigenvalues) {
  // Random configurations and loads, many of them indefinite: the O(n) block LDL^T's
  // verdict equals the dense eigenvalue check's, free and with the contact row.
  // RichProto with gravity and the point force scaled down, so that gentle currents give
  // stable points and strong ones unstable.
  v1::Model proto = testing::RichProto(10);
  for (auto& link : *proto.mutable_links()) link.set_mass(0.01 * link.mass());
  for (double& f : *proto.mutable_forces(0)->mutable_force()) f *= 0.01;
  const Model model = testing::Validated(proto);
  Data data(model);
  std::mt19937 rng(11);
  int agree = 0, stable = 0, unstable = 0;
  for (int trial = 0; trial < 60; ++trial) {
    // Load scales from gentle (stable) to strong (unstable).
    const double scale = std::pow(10.0, -3.0 + 2.5 * (trial % 10) / 9.0);
    ForwardKinematics(model, testing::RandomVector(model.num_dofs(), 0.8, rng), data);
    const double load = std::uniform_real_distribution<double>(-1.0, 1.0)(rng) * 10 * scale;
    ComputeLoads(model, testing::RandomVector(model.num_currents(), scale, rng),
                 load * model.chart->normal, data);
    for (bool active : {false, true}) {
      KktSystem structured(model, KktBackend::kStructured);
      if (!structured.Factorize(model, data, active)) continue;
      const double min_eig =
          ReducedHessianMinEigenvalue(model, data, active ? std::vector<int>{0} : std::vector<int>{});
      if (std::abs(min_eig) < 1e-9) continue;  // too close to call in floating point
      EXPECT_EQ(structured.known_positive_definite(), min_eig > 0.0)
          << "trial " << trial << " active " << active << " min eigenvalue " << min_eig;
      KktSystem prover(model, KktBackend::kStructured);
      EXPECT_EQ(prover.ProveStable(model, data, active), min_eig > 0.0) << "trial " << trial;
      ++agree;
      (min_eig > 0.0 ? stable : unstable) += 1;
    }
  }
  std::printf("  %d verdicts compared: %d stable, %d unstable\n", agree, stable, unstable);
  EXPECT_GT(stable, 5);
  EXPECT_GT(unstable, 5);
}

}  // namespace
}  // namespace cathplan
