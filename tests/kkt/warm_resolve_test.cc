// The sequence solver's warm re-solve (kkt/sequence.cc: Newton with the prediction's
// active set and chord steps on one factorisation) against independent truth: the full
// Newton solve (kkt/newton.h) from the same guess, and the Jacobians it keeps against
// ComputeJacobians from a fresh factorisation, on the bundled catheter and the planner's
// set-ups of our own (tests/planner/setups), in contact, in free space, and where the
// contact must leave (the fallback).
#include <gtest/gtest.h>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "kkt/sequence.h"
#include "planner/planner.h"
#include "tests/planner/setups/setups.h"

namespace cathplan {
namespace {

struct Case {
  std::string name;
  Model model;
  VectorXd u;
};

std::vector<Case> Cases() {
  std::vector<Case> out;
  {
    v1::Model proto;
    Case c{"bundled", Model(), (VectorXd(6) << -0.036, 0.133, 0.017, 0.036, -0.149, -0.050).finished()};
    std::string error;
    EXPECT_TRUE(ParseModelJson(BundledModelJson("paper-catheter"), &proto, &c.model, &error)) << error;
    out.push_back(std::move(c));
  }
  for (const setups::Setup& s : setups::All()) {
    Case c{s.name, Model(), setups::StartCurrents(s)};
    std::string error;
    EXPECT_TRUE(setups::Load(s, &c.model, &error)) << error;
    out.push_back(std::move(c));
  }
  return out;
}

// The relative difference of two matrices.
double Rel(const MatrixXd& a, const MatrixXd& b) {
  return (a - b).norm() / std::max(1e-300, b.norm());
}

// Steps of the update along the surface of size `scale` (m) from the case's equilibrium: the
// warm re-solve's answer is Newton's from the same guess, and the Jacobians kept at it are
// the fresh ones.
int CheckSteps(const Case& c, double scale, bool expect_contact) {
  int checked = 0;
  SequenceSolver seq(c.model);
  EquilibriumResult eq = seq.Start(c.u);
  EXPECT_TRUE(eq.is_success()) << c.name << ": " << eq.message;
  EXPECT_EQ(eq.in_contact, expect_contact) << c.name;
  if (!eq.is_success() || eq.in_contact != expect_contact) return 0;
  VectorXd u = c.u;
  for (int step = 0; step < 6; ++step) {
    Jacobians J;
    std::string why;
    EXPECT_TRUE(seq.ComputeJacobians(u, eq, &J, &why)) << why;
    Data data(c.model);
    KktSystem kkt(c.model);
    Jacobians fresh;
    if (!ComputeJacobians(c.model, u, eq, data, kkt, &fresh, &why)) {
      ADD_FAILURE() << why;
      return checked;
    }
    EXPECT_LT(Rel(J.dtheta_du, fresh.dtheta_du), 1e-12) << c.name << " step " << step;
    EXPECT_LT(Rel(J.J_surface_u, fresh.J_surface_u), 1e-12) << c.name << " step " << step;
    EXPECT_LE((J.dlambda_du - fresh.dlambda_du).norm(), 1e-12 * std::max(1.0, fresh.dlambda_du.norm()));
    // A step of the tip along one of the chart's directions (least norm); in free space
    // along the world's x or y.
    const MatrixXd A = expect_contact ? J.J_surface_u : MatrixXd(J.J_tip_u.topRows(2));
    const Eigen::Vector2d dy = scale * (step % 2 == 0 ? Eigen::Vector2d(1, 0) : Eigen::Vector2d(0, 1));
    const VectorXd du = A.transpose() * (A * A.transpose()).ldlt().solve(dy);
    StepGuess guess;
    guess.theta = eq.theta + J.dtheta_du * du;
    guess.lambda = eq.lambda();
    for (size_t k = 0; k < J.active.size(); ++k) {
      guess.lambda[J.active[k]] = std::max(0.0, guess.lambda[J.active[k]] + J.dlambdas_du.row(k).dot(du));
    }
    NewtonWorkspace ws(c.model);
    const EquilibriumResult truth = SolveWithNewton(c.model, u + du, guess.theta, guess.lambda, {}, ws);
    // (Where Newton fails from the guess the step has left the branch: the sequence then
    // falls back further, to Newton from the last point and to Ipopt.)
    if (!truth.is_success()) return checked;
    const EquilibriumResult next = seq.Step(u + du, &guess);
    EXPECT_EQ(next.status, truth.status) << c.name << " step " << step << ": " << next.message;
    if (next.status != truth.status) return checked;
    EXPECT_EQ(next.in_contact, truth.in_contact) << c.name << " step " << step;
    EXPECT_LT((next.theta - truth.theta).norm(), 1e-9) << c.name << " step " << step;
    EXPECT_LT((next.tip - truth.tip).norm(), 1e-10) << c.name << " step " << step;
    EXPECT_NEAR(next.contact_force, truth.contact_force, 1e-9 * std::max(1e-3, truth.contact_force));
    EXPECT_LE(next.kkt_residual, 1e-11);
    u += du;
    eq = next;
    ++checked;
  }
  return checked;
}

TEST(WarmResolveTest, MatchesNewtonAndFreshJacobiansInContact) {
  for (const Case& c : Cases()) {
    EXPECT_GE(CheckSteps(c, 5e-4, /*expect_contact=*/true), 3) << c.name << ": too few steps on the branch";
  }
}

TEST(WarmResolveTest, MatchesNewtonInFreeSpace) {
  // The bundled catheter at rest currents hangs free above its floor.
  const Case c = Cases().front();
  Case free{c.name + "-free", c.model, VectorXd::Zero(6)};
  EXPECT_GE(CheckSteps(free, 5e-4, /*expect_contact=*/false), 3);
}

TEST(WarmResolveTest, AContactThatLeavesFallsBackToNewton) {
  // Steps straight off the surface (along its free normal), far enough for the tip to lift:
  // the guess's active set is wrong and the answer must still be Newton's.
  int lifted = 0;
  for (const Case& c : Cases()) {
    SequenceSolver seq(c.model);
    EquilibriumResult eq = seq.Start(c.u);
    ASSERT_TRUE(eq.is_success() && eq.in_contact) << c.name;
    Jacobians J;
    std::string why;
    ASSERT_TRUE(seq.ComputeJacobians(c.u, eq, &J, &why)) << why;
    // The currents that undo twice the force, to first order.
    const VectorXd du = -(2.0 * eq.contact_force / J.dlambda_du.squaredNorm()) * J.dlambda_du;
    StepGuess guess;
    guess.theta = eq.theta + J.dtheta_du * du;
    guess.lambda = eq.lambda();
    guess.lambda[0] = std::max(0.0, guess.lambda[0] + J.dlambda_du.dot(du));
    if (!(guess.lambda[0] > 0.0)) guess.lambda[0] = eq.contact_force;  // still pressed: the wrong set
    NewtonWorkspace ws(c.model);
    const EquilibriumResult truth = SolveWithNewton(c.model, c.u + du, guess.theta, guess.lambda, {}, ws);
    if (!truth.is_success()) continue;
    const EquilibriumResult next = seq.Step(c.u + du, &guess);
    ASSERT_EQ(next.status, truth.status) << c.name << ": " << next.message;
    EXPECT_EQ(next.in_contact, truth.in_contact) << c.name;
    EXPECT_LT((next.tip - truth.tip).norm(), 1e-9) << c.name;
    lifted += truth.is_success() && !truth.in_contact;
  }
  EXPECT_GE(lifted, 3) << "too few set-ups where the tip lifts off: the fallback is not exercised";
}

}  // namespace
}  // namespace cathplan
