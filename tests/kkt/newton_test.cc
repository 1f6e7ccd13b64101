// The Newton-KKT solver: quadratic convergence, agreement with Ipopt, and statuses.
#include <cstdio>

#include "kkt/newton.h"
#include "kkt/solve.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

Model RodWithTipLoad(int n, double load, double L = 0.1, double EI = 2e-5) {
  v1::Model proto = testing::UniformRodProto(n, L, EI);
  auto* f = proto.add_forces();
  f->set_link(n);
  f->set_distance(proto.links(n).length());
  testing::SetVec(f->mutable_force(), {load * EI / (L * L), 0, -0.3 * load * EI / (L * L)});
  return testing::Validated(proto);
}

TEST(NewtonTest, ConvergesQuadraticallyFromAWarmStart) {
  const Model model = testing::PaperCatheter();
  VectorXd u(6);
  u << -0.036, 0.133, 0.017, 0.036, -0.149, -0.050;
  NewtonWorkspace ws(model);
  EquilibriumOptions options;
  options.tolerance = 1e-16;
  const EquilibriumResult base = SolveWithNewton(model, u, VectorXd::Zero(27), 0.0, options, ws);
  ASSERT_TRUE(base.is_success()) << base.message;
  VectorXd du(6);
  du << 0.005, -0.0025, 0.0025, 0.004, 0.0025, -0.005;
  const EquilibriumResult r =
      SolveWithNewton(model, u + du, base.theta, base.contact_force, options, ws);
  ASSERT_TRUE(r.in_contact);
  const std::vector<double>& res = ws.residuals;
  for (size_t k = 0; k < res.size(); ++k) std::printf("  iteration %zu  residual %.3e\n", k, res[k]);
  // The order of convergence log(r_{k+1}/r_k) / log(r_k/r_{k-1}) -> 2 (linear: 1).
  int quadratic_steps = 0;
  // Counted once the residual is in Newton's basin (below 1e-4) and above round-off
  // (1e-16): a line-searched first step and the floor say nothing about the order.
  for (size_t k = 1; k + 1 < res.size(); ++k) {
    if (res[k - 1] > 1e-4 || res[k + 1] < 1e-16) continue;
    const double p = std::log(res[k + 1] / res[k]) / std::log(res[k] / res[k - 1]);
    std::printf("  order estimate at iteration %zu: %.2f\n", k + 1, p);
    EXPECT_GT(p, 1.5) << "iteration " << k;
    ++quadratic_steps;
  }
  EXPECT_GE(quadratic_steps, 1);
  EXPECT_LE(res.size(), 8u);
}

struct AgreementCase {
  const char* name;
  Model model;
  VectorXd u;
};

std::vector<AgreementCase> AgreementCases() {
  std::vector<AgreementCase> cases;
  const Model paper = testing::PaperCatheter();
  for (auto u : {std::vector<double>{0, 0.1, 0, 0, 0.1, 0}, {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050},
                 {0.05, -0.05, 0, 0.05, -0.05, 0.02}, {0.1, 0, 0, 0.1, 0, 0}}) {
    cases.push_back({"paper", paper, Eigen::Map<VectorXd>(u.data(), 6)});
  }
  cases.push_back({"rod100_PL2_EI_5", RodWithTipLoad(100, 5.0), VectorXd()});
  cases.push_back({"rod20_PL2_EI_10", RodWithTipLoad(20, 10.0), VectorXd()});
  return cases;
}

TEST(NewtonTest, AgreesWithIpoptAcrossProblems) {
  for (const AgreementCase& c : AgreementCases()) {
    SCOPED_TRACE(c.name);
    EquilibriumOptions options;
    options.check_stability = c.model.num_joints() <= 20;
    NewtonWorkspace ws(c.model);
    const VectorXd start = VectorXd::Zero(c.model.num_dofs());
    const EquilibriumResult newton = SolveWithNewton(c.model, c.u, start, 0.0, options, ws);
    ASSERT_TRUE(newton.is_success()) << newton.message;
    options.tolerance = 1e-14;  // Ipopt as tight as it goes, for a 1e-9 comparison
    const EquilibriumResult ipopt = SolveWithIpopt(c.model, c.u, start, options);
    ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
    EXPECT_EQ(newton.in_contact, ipopt.in_contact);
    EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-9)
        << "newton residual " << newton.kkt_residual << " ipopt " << ipopt.kkt_residual;
  }
}

TEST(NewtonTest, AContactWithAVanishingGradientStaysOutOfTheActiveSet) {
  // A straight rod starting with its tip on a perpendicular plane: grad h = 0 there, so
  // the contact row of the KKT matrix vanishes; a lateral load keeps it from being a
  // solution already. Newton says so; the default solver falls back to Ipopt.
  v1::Model proto = testing::UniformRodProto(5, 0.1);
  auto* f = proto.add_forces();
  f->set_link(3);
  f->set_distance(0.5 * proto.links(3).length());
  testing::SetVec(f->mutable_force(), {0.001, 0, 0});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0, 0, 0.1});
  testing::SetVec(pl->mutable_normal(), {0, 0, -1});
  testing::SetVec(pl->mutable_axis(), {1, 0, 0});
  const Model model = testing::Validated(proto);
  // Newton does not put a contact with a vanishing gradient into its active set (its row
  // would make the KKT matrix singular): it solves the problem from there, and agrees with
  // Ipopt.
  NewtonWorkspace ws(model);
  const EquilibriumResult r = SolveWithNewton(model, VectorXd(), VectorXd::Zero(15), 0.0, {}, ws);
  ASSERT_TRUE(r.is_success()) << r.message;
  EquilibriumOptions ipopt_options;
  ipopt_options.solver = SolverKind::kIpopt;
  const EquilibriumResult ipopt = SolveEquilibrium(model, VectorXd(), VectorXd::Zero(15), ipopt_options);
  ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
  EXPECT_LT((r.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_NEAR(r.contact_force, ipopt.contact_force, 1e-6 * std::max(1e-9, ipopt.contact_force));
  KktSystem kkt(model, KktBackend::kDense);
  Data data(model);
  ForwardKinematics(model, VectorXd::Zero(15), data);
  ComputeLoads(model, VectorXd(), Vec3::Zero(), data);
  EXPECT_FALSE(kkt.Factorize(model, data, /*active=*/true));
  KktSystem sparse(model, KktBackend::kSparse);
  EXPECT_FALSE(sparse.Factorize(model, data, /*active=*/true));
}

TEST(NewtonTest, ReleasesTheContactWhenThePlanePulls) {
  // Warm-started from an equilibrium in contact (on the plane, with its force), at
  // currents or loads whose equilibrium is off the plane: Newton starts with the contact
  // active, must let it go when the multiplier turns negative, and reach the free
  // equilibrium that Ipopt finds from the same start. On the paper's catheter and on a
  // rod of our own pushed onto a plane and then pulled off it.
  struct Release {
    const char* name;
    Model pressed, pulled;
    VectorXd u_pressed, u_pulled;
  };
  auto rod = [](double lateral) {
    v1::Model proto = testing::UniformRodProto(6);
    auto* f = proto.add_forces();
    f->set_link(6);
    f->set_distance(proto.links(6).length());
    testing::SetVec(f->mutable_force(), {lateral, 0, 0});
    auto* pl = proto.mutable_surface()->mutable_plane();
    testing::SetVec(pl->mutable_point(), {0.004, 0, 0});
    testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
    testing::SetVec(pl->mutable_axis(), {0, 0, 1});
    return testing::Validated(proto);
  };
  const Model paper = testing::PaperCatheter();
  VectorXd u_contact(6), u_free(6);
  u_contact << 0.05, -0.05, 0, 0.05, -0.05, 0.02;
  u_free << 0, 0.1, 0, 0, 0.1, 0;
  const std::vector<Release> cases = {{"paper", paper, paper, u_contact, u_free},
                                      {"rod", rod(0.004), rod(-0.004), VectorXd(), VectorXd()}};
  for (const Release& c : cases) {
    SCOPED_TRACE(c.name);
    NewtonWorkspace ws(c.pressed);
    const VectorXd straight = VectorXd::Zero(c.pressed.num_dofs());
    const EquilibriumResult on = SolveWithNewton(c.pressed, c.u_pressed, straight, 0.0, {}, ws);
    ASSERT_TRUE(on.is_success()) << on.message;
    ASSERT_TRUE(on.in_contact);
    ASSERT_GT(on.contact_force, 0.0);
    const EquilibriumResult off = SolveWithNewton(c.pulled, c.u_pulled, on.theta, on.contact_force, {}, ws);
    ASSERT_TRUE(off.is_success()) << off.message;
    EXPECT_FALSE(off.in_contact);
    EXPECT_LT(off.contact_gap, -1e-4);
    EquilibriumOptions tight;
    tight.tolerance = 1e-14;
    const EquilibriumResult ipopt = SolveWithIpopt(c.pulled, c.u_pulled, on.theta, tight);
    ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
    EXPECT_FALSE(ipopt.in_contact);
    EXPECT_LT((off.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-9);
  }
}

TEST(NewtonTest, LeavesASaddleInContactForTheBuckledMinimum) {
  // A column pressed sideways onto a plane and compressed beyond its Euler load, started
  // slightly bent along the plane: the Hessian of the Lagrangian is indefinite on the
  // tangent space there, so Newton must take its shifted (Levenberg) steps in contact, and
  // it must reach the buckled minimum that Ipopt reaches from the same start: tip still
  // on the plane with the same force, bent along it, stable.
  const double L = 0.1, EI = 2e-5;
  v1::Model proto = testing::UniformRodProto(12, L, EI);
  auto* f = proto.add_forces();
  f->set_link(12);
  f->set_distance(proto.links(12).length());
  testing::SetVec(f->mutable_force(), {0.002, 0, -1.5 * M_PI * M_PI * EI / (4 * L * L)});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0, 0, 0});
  testing::SetVec(pl->mutable_normal(), {-1, 0, 0});
  testing::SetVec(pl->mutable_axis(), {0, 0, 1});
  const Model model = testing::Validated(proto);
  VectorXd start = VectorXd::Zero(model.num_dofs());
  for (int i = 0; i < model.num_joints(); ++i) start[3 * i] = 0.01;  // about x: the tip moves along the plane
  NewtonWorkspace ws(model);
  const EquilibriumResult newton = SolveWithNewton(model, VectorXd(), start, 0.002, {}, ws);
  ASSERT_TRUE(newton.is_success()) << newton.message;
  EquilibriumOptions tight;
  tight.tolerance = 1e-14;
  const EquilibriumResult ipopt = SolveWithIpopt(model, VectorXd(), start, tight);
  ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
  EXPECT_TRUE(newton.in_contact);
  EXPECT_TRUE(newton.stable);
  EXPECT_GT(std::abs(newton.tip.y()), 0.01);  // m: buckled along the plane
  EXPECT_NEAR(newton.contact_force, 0.002, 1e-9);
  EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-7);
  // Measured: 8 iterations with the tip-only contact of before, 9 with the contact layer's
  // (one polishing step that round-off rejects); a shifted step with the wrong multiplier
  // took twice as many.
  EXPECT_LE(newton.iterations, 12);
  std::printf("  %d Newton iterations; tip (%.4f, %.4f, %.4f) m\n", newton.iterations, newton.tip.x(),
              newton.tip.y(), newton.tip.z());
}

TEST(NewtonTest, DefaultSolverSaysWhichBackendAnswered) {
  const Model model = testing::PaperCatheter();
  const EquilibriumResult r = SolveEquilibrium(model, VectorXd::Zero(6), VectorXd::Zero(27), {});
  ASSERT_TRUE(r.is_success());
  EXPECT_EQ(r.solver, SolverKind::kNewton);
}

}  // namespace
}  // namespace cathplan
