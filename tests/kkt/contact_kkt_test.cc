// Many contacts on curved surfaces through the KKT module and the solvers (contact.md):
// the three KKT backends agree, their stability proofs agree with the dense reduced
// Hessian, Newton and Ipopt reach the same equilibria with the same active contacts, the
// Jacobians match re-solved equilibria, a closed form on a sphere, and dense contacts along
// a wall are handled and reported.
#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "kkt/solve.h"
#include "model/so3.h"
#include "solver/backends.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

using testing::RelativeError;

// Ipopt to its own tolerance of 1e-14 (the default 1e-11 leaves theta ~1e-8 off here): the
// agreement of two independent solvers is then the solvers', not Ipopt's stopping rule.
EquilibriumOptions Ipopt() {
  EquilibriumOptions o;
  o.solver = SolverKind::kIpopt;
  o.tolerance = 1e-14;
  return o;
}

// The rod in the tube as its weight grows from zero to g in `steps` steps, each solve
// warm-started from the previous equilibrium (model.md: a sequence follows one branch).
EquilibriumResult LoadedInSteps(double g, int steps, const EquilibriumOptions& options) {
  EquilibriumResult eq;
  eq.theta = VectorXd::Zero(30);
  for (int s = 1; s <= steps; ++s) {
    const Model m = testing::Validated(testing::RodInTube(g * s / steps));
    const VectorXd lambda = eq.contacts.empty() ? VectorXd() : eq.lambda();
    eq = SolveEquilibrium(m, VectorXd::Zero(m.num_currents()), eq.theta, options, lambda);
    if (!eq.is_success()) return eq;
  }
  return eq;
}

// Currents that press the rod beside the sphere onto it: a moment about y bends it to +x.
VectorXd PressingCurrents(const Model& m) {
  // x coils: mu = -|mu| x in a field along +z gives a moment m x B along +y, which bends the
  // rod towards +x, onto the sphere.
  VectorXd u = VectorXd::Zero(m.num_currents());
  u[0] = -0.02;
  u[3] = -0.03;
  return u;
}

TEST(ContactSolvers, TipOnASphereNewtonAndIpoptAgree) {
  const Model m = testing::Validated(testing::RodBesideSphere());
  const VectorXd u = PressingCurrents(m);
  const VectorXd start = VectorXd::Zero(m.num_dofs());
  EquilibriumOptions newton_opts;
  newton_opts.solver = SolverKind::kNewton;
  const EquilibriumResult newton = SolveEquilibrium(m, u, start, newton_opts);
  const EquilibriumResult ipopt = SolveEquilibrium(m, u, start, Ipopt());
  ASSERT_TRUE(newton.is_success()) << newton.message;
  ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
  ASSERT_TRUE(newton.in_contact) << "the currents must press the tip on the sphere";
  EXPECT_GT(newton.contact_force, 1e-4);
  EXPECT_EQ(newton.active_contacts(), ipopt.active_contacts());
  EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_NEAR(newton.contact_force, ipopt.contact_force, 1e-7 * newton.contact_force);
}

TEST(ContactSolvers, RodSaggingInATubeNewtonAndIpoptAgreeOnEveryContact) {
  // Its free-space sag would be ~20 cm against a gap of 6 mm: loaded at once, Ipopt's first
  // steps fold the rod across the tube and it ends at a contorted saddle; loaded in steps,
  // as a sequence, both solvers follow the same branch.
  EquilibriumOptions newton_opts;
  newton_opts.solver = SolverKind::kNewton;
  const EquilibriumResult newton = LoadedInSteps(9.81, 8, newton_opts);
  const EquilibriumResult ipopt = LoadedInSteps(9.81, 8, Ipopt());
  ASSERT_TRUE(newton.is_success()) << newton.message;
  ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
  const Model m = testing::Validated(testing::RodInTube(9.81));
  const std::vector<int> active = newton.active_contacts();
  EXPECT_GE(active.size(), 3u) << "the rod should rest on the wall at several points";
  EXPECT_EQ(active, ipopt.active_contacts());
  EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-9);
  // The multipliers to 1e-7 of the largest force: an interior point's multipliers are as
  // exact as its stopping tolerance, its angles far more.
  const double largest = newton.lambda().maxCoeff();
  for (int k : active) {
    EXPECT_NEAR(newton.contacts[k].force, ipopt.contacts[k].force, 1e-7 * largest)
        << m.contacts[k].name;
  }
  // Newton from the straight rod, all at once, reaches the same equilibrium.
  const EquilibriumResult cold = SolveEquilibrium(m, VectorXd::Zero(m.num_currents()),
                                                  VectorXd::Zero(m.num_dofs()), newton_opts);
  ASSERT_TRUE(cold.is_success()) << cold.message;
  EXPECT_LT((cold.theta - newton.theta).cwiseAbs().maxCoeff(), 1e-9);
  // The wall carries part of the weight (the clamp the rest): the contact forces sum to less
  // than the weight and push against gravity (+x, across the tube).
  double carried = 0.0;
  for (int k : active) carried += newton.contacts[k].force;
  double weight = 0.0;
  for (double mass : m.link_mass) weight += mass * 9.81;
  EXPECT_GT(carried, 0.1 * weight);
  EXPECT_LT(carried, weight);
}

// The three KKT backends solve the same bordered system: many active contacts, the
// curvature term, random right-hand sides; and their stability verdicts agree with the
// dense reduced Hessian.
TEST(ContactKkt, BackendsAgreeWithManyContactsOnACurvedSurface) {
  const Model m = testing::Validated(testing::RodInTube(9.81, 1));
  std::mt19937 rng(2);
  Data data(m);
  int stable = 0, unstable = 0;
  for (int trial = 0; trial < 12; ++trial) {
    const VectorXd theta = testing::RandomVector(m.num_dofs(), 0.3, rng);
    ForwardKinematics(m, theta, data);
    // Any contacts with positive multipliers: the algebra does not need them on the wall.
    std::vector<int> all;
    for (int k = 0; k < m.num_contacts(); ++k) all.push_back(k);
    std::vector<int> active = IndependentContacts(m, data, all);
    active.resize(std::min<size_t>(active.size(), 2 + trial % 5));
    VectorXd lambda = VectorXd::Zero(m.num_contacts());
    for (int k : active) lambda[k] = std::pow(10.0, -3.0 + trial % 4) * (1.0 + 0.3 * k);
    ComputeLagrangianLoads(m, VectorXd::Constant(m.num_currents(), 0.05), lambda, data);
    KktSystem dense(m, KktBackend::kDense), structured(m, KktBackend::kStructured),
        sparse(m, KktBackend::kSparse);
    const bool ok_d = dense.Factorize(m, data, active);
    const bool ok_s = structured.Factorize(m, data, active);
    const bool ok_u = sparse.Factorize(m, data, active);
    ASSERT_EQ(ok_d, ok_s) << "trial " << trial;
    ASSERT_EQ(ok_d, ok_u) << "trial " << trial;
    if (!ok_d) continue;
    const MatrixXd rhs = MatrixXd::Random(m.num_dofs() + active.size(), 3);
    MatrixXd xd, xs, xu;
    dense.Solve(rhs, &xd);
    structured.Solve(rhs, &xs);
    sparse.Solve(rhs, &xu);
    EXPECT_LT(RelativeError(xs, xd), 1e-8) << "trial " << trial;
    EXPECT_LT(RelativeError(xu, xd), 1e-8) << "trial " << trial;
    const double min_eig = ReducedHessianMinEigenvalue(m, data, active);
    if (std::abs(min_eig) < 1e-9) continue;
    EXPECT_EQ(structured.known_positive_definite(), min_eig > 0.0) << "trial " << trial;
    EXPECT_EQ(dense.known_positive_definite(), min_eig > 0.0) << "trial " << trial;
    (min_eig > 0.0 ? stable : unstable) += 1;
  }
  EXPECT_GT(stable + unstable, 6);
}

// J_q and every dlambda_k/du against central differences of re-solved equilibria.
void ExpectJacobiansMatchReSolves(const Model& m, const VectorXd& u, int min_contacts) {
  const VectorXd start = VectorXd::Zero(m.num_dofs());
  const EquilibriumResult eq = SolveEquilibrium(m, u, start, {});
  ASSERT_TRUE(eq.is_success()) << eq.message;
  ASSERT_GE(static_cast<int>(eq.active_contacts().size()), min_contacts);
  for (KktBackend backend : {KktBackend::kDense, KktBackend::kStructured, KktBackend::kSparse}) {
    SCOPED_TRACE(KktBackendName(backend));
    Data data(m);
    KktSystem kkt(m, backend);
    Jacobians J;
    std::string why;
    ASSERT_TRUE(ComputeJacobians(m, u, eq, data, kkt, &J, &why)) << why;
    constexpr double kStep = 2e-6;  // A: the truncation error ~ kStep^2, round-off ~ 1e-15 / kStep
    MatrixXd fd_theta(m.num_dofs(), u.size()), fd_tip(3, u.size()), fd_surface(2, u.size());
    MatrixXd fd_lambda(J.active.size(), u.size());
    for (int c = 0; c < u.size(); ++c) {
      VectorXd up = u, um = u;
      up[c] += kStep;
      um[c] -= kStep;
      const EquilibriumResult p = SolveEquilibrium(m, up, eq.theta, {}, eq.lambda());
      const EquilibriumResult q = SolveEquilibrium(m, um, eq.theta, {}, eq.lambda());
      ASSERT_TRUE(p.is_success() && q.is_success());
      ASSERT_EQ(p.active_contacts(), eq.active_contacts()) << "the step changed the contacts";
      ASSERT_EQ(q.active_contacts(), eq.active_contacts()) << "the step changed the contacts";
      fd_theta.col(c) = (p.theta - q.theta) / (2 * kStep);
      fd_tip.col(c) = (p.tip - q.tip) / (2 * kStep);
      fd_surface.col(c) = (p.surface_coords - q.surface_coords) / (2 * kStep);
      for (size_t r = 0; r < J.active.size(); ++r) {
        const int k = J.active[r];
        fd_lambda(r, c) = (p.contacts[k].force - q.contacts[k].force) / (2 * kStep);
      }
    }
    EXPECT_LT(RelativeError(J.dtheta_du, fd_theta), 1e-6);
    EXPECT_LT(RelativeError(J.J_tip_u, fd_tip), 1e-6);
    if (m.chart) {
      EXPECT_LT(RelativeError(J.J_surface_u, fd_surface), 1e-6);
    }
    if (!J.active.empty()) {
      EXPECT_LT(RelativeError(J.dlambdas_du, fd_lambda), 1e-6);
    }
    // The active contacts stay on the surface to first order.
    for (size_t r = 0; r < J.active.size(); ++r) {
      VectorXd a(m.num_dofs());
      ForwardKinematics(m, eq.theta, data);
      ContactGradient(m, data, J.active[r], a);
      EXPECT_LT((a.transpose() * J.dtheta_du).cwiseAbs().maxCoeff(),
                1e-9 * a.norm() * J.dtheta_du.cwiseAbs().maxCoeff());
    }
  }
}

TEST(ContactJacobians, TipOnASphereMatchReSolvedEquilibria) {
  const Model m = testing::Validated(testing::RodBesideSphere());
  ExpectJacobiansMatchReSolves(m, PressingCurrents(m), 1);
}

TEST(ContactJacobians, RodInATubeMatchReSolvedEquilibria) {
  const Model m = testing::Validated(testing::RodInTube(9.81));
  VectorXd u = VectorXd::Zero(m.num_currents());
  u[0] = 0.01;
  ExpectJacobiansMatchReSolves(m, u, 2);
}

// The same on every shape, inside and out, tip and body contacts, the mesh too: the
// catheters of tests/contact_fixtures.h (all but the one whose forces are not unique).
class ContactJacobiansOnEveryShape : public ::testing::TestWithParam<int> {};

// The indices of the cases whose contact forces are unique (independent constraint rows):
// only there does the implicit-function theorem give one Jacobian to compare against.
std::vector<int> CasesWithUniqueForces() {
  std::vector<int> indices;
  const std::vector<testing::CatheterCase> cases = testing::CatheterCases();
  for (int i = 0; i < static_cast<int>(cases.size()); ++i)
    if (!cases[i].dependent_contacts) indices.push_back(i);
  return indices;
}

TEST_P(ContactJacobiansOnEveryShape, MatchReSolvedEquilibria) {
  const testing::CatheterCase c = testing::CatheterCases()[GetParam()];
  ASSERT_FALSE(c.dependent_contacts) << c.name << ": its forces are not unique";
  const VectorXd u = Eigen::Map<const VectorXd>(c.u.data(), c.u.size());
  v1::Model proto = c.proto;
  if (proto.has_surface()) {
    // A chart at the equilibrium's tip (on the surface where it touches), so that dy/du is
    // checked too; its axis the coordinate axis farthest from the normal there.
    const Model plain = testing::Validated(proto);
    const EquilibriumResult eq = SolveEquilibrium(plain, u, VectorXd::Zero(plain.num_dofs()), {});
    ASSERT_TRUE(eq.is_success()) << eq.message;
    const Vec3 normal = plain.surface->Evaluate(eq.tip).grad.normalized();
    Eigen::Index axis = 0;
    normal.cwiseAbs().minCoeff(&axis);
    testing::SetChart(&proto, eq.tip, Vec3::Unit(axis));
  }
  const Model m = testing::Validated(proto);
  if (proto.has_surface()) {
    ASSERT_TRUE(m.chart.has_value());
  }
  ExpectJacobiansMatchReSolves(m, u, c.min_active);
}

INSTANTIATE_TEST_SUITE_P(Catheters, ContactJacobiansOnEveryShape, ::testing::ValuesIn(CasesWithUniqueForces()),
                         [](const ::testing::TestParamInfo<int>& p) {
                           return testing::CatheterCases()[p.param].name;
                         });

// A single link on a torsional spring (a joint at the base), pushed sideways by a dead tip
// force F = -F y onto a sphere beside it (outside free), everything in the y-z plane. The
// tip t = L (0, -sin phi, cos phi) runs on a circle; it meets the sphere (centre
// (0, -d, z_c), radius r) where d sin(phi) + z_c cos(phi) = K = (L^2 + d^2 + z_c^2 - r^2) / 2L,
// and the moment balance about x, k phi = F L cos(phi) + lambda L (z_c sin(phi) - d cos(phi)) / r,
// gives the contact force.
TEST(ContactClosedForm, SingleLinkRestingOnASphere) {
  const double L = 0.05, k = 0.01, F = 0.05, d = 0.03, zc = 0.05, r = 0.02;
  v1::Model proto;
  proto.set_name("link-on-sphere");
  testing::IdentityBase(&proto);
  proto.add_links()->set_length(0.0);
  proto.add_links()->set_length(L);
  testing::SetVec(proto.add_joints()->mutable_stiffness(), {k, k, k});
  auto* f = proto.add_forces();
  f->set_link(1);
  f->set_distance(L);
  testing::SetVec(f->mutable_force(), {0, -F, 0});
  testing::SetSphere(&proto, Vec3(0, -d, zc), r, false);
  const Model m = testing::Validated(proto);

  const double K = (L * L + d * d + zc * zc - r * r) / (2 * L);
  const double phi = std::atan2(d, zc) - std::acos(K / std::hypot(d, zc));
  const double lambda = (k * phi - F * L * std::cos(phi)) * r / (L * (zc * std::sin(phi) - d * std::cos(phi)));
  ASSERT_GT(lambda, 0.0);
  ASSERT_LT(phi, 0.24) << "the free equilibrium must lie past the sphere";

  for (SolverKind solver : {SolverKind::kNewton, SolverKind::kIpopt, SolverKind::kDefault}) {
    SCOPED_TRACE(SolverName(solver));
    EquilibriumOptions o;
    o.solver = solver;
    const EquilibriumResult eq = SolveEquilibrium(m, VectorXd(), VectorXd::Zero(3), o);
    ASSERT_TRUE(eq.is_success()) << eq.message;
    ASSERT_TRUE(eq.in_contact);
    EXPECT_NEAR(eq.theta[0], phi, 1e-9);
    EXPECT_NEAR(eq.theta[1], 0.0, 1e-9);
    EXPECT_NEAR(eq.theta[2], 0.0, 1e-9);
    EXPECT_NEAR(eq.contact_force, lambda, 1e-9 * lambda * (solver == SolverKind::kIpopt ? 100 : 1));
  }
}

// A heavy rod lying along a wall with a contact at every joint and one inside every link:
// the midpoint of a link lying flat between two joints on the wall is dependent on them.
// The solvers converge, agree, and the result names the degenerate contacts.
TEST(ContactDense, RodLyingAlongAWallReportsDependentContacts) {
  const Model m = testing::Validated(testing::RodAlongWall(1));
  const VectorXd u = VectorXd::Zero(m.num_currents());
  EquilibriumOptions newton_opts;
  newton_opts.solver = SolverKind::kNewton;
  const EquilibriumResult newton = SolveEquilibrium(m, u, VectorXd::Zero(m.num_dofs()), newton_opts);
  ASSERT_TRUE(newton.is_success()) << newton.message;
  int touching = 0, dependent = 0;
  for (const ContactState& c : newton.contacts) {
    touching += c.in_contact;
    dependent += c.in_contact && c.degenerate;
  }
  EXPECT_GE(touching, 6) << "the rod should lie along the wall";
  EXPECT_GE(dependent, 1) << newton.message;
  EXPECT_NE(newton.message.find("degenerate contacts"), std::string::npos);
  // Newton prunes the dependent ones from its active set: they carry no force of their own,
  // and the ones that do carry it are independent.
  std::vector<int> carrying;
  for (int k = 0; k < m.num_contacts(); ++k) {
    if (newton.contacts[k].degenerate && newton.contacts[k].in_contact) {
      EXPECT_EQ(newton.contacts[k].force, 0.0) << m.contacts[k].name;
    }
    if (newton.contacts[k].force > 0.0) carrying.push_back(k);
  }
  Data data(m);
  ForwardKinematics(m, newton.theta, data);
  EXPECT_EQ(IndependentContacts(m, data, carrying), carrying);
  // Ipopt reaches the same shape. The forces of dependent contacts are not unique (the rod
  // is statically indeterminate on the wall), which slows Ipopt's interior point (no
  // constraint qualification): its shape agrees to 1e-6 rad, and the total force, not each.
  const EquilibriumResult ipopt = SolveEquilibrium(m, u, VectorXd::Zero(m.num_dofs()), Ipopt());
  ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
  EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-6);
  EXPECT_NEAR(newton.lambda().sum(), ipopt.lambda().sum(), 1e-4 * newton.lambda().sum());
}

}  // namespace
}  // namespace cathplan
