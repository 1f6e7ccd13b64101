// The sequence solver (kkt/sequence.h): Coulomb stick-slip with history, against
// independent truth: a pinned equality-constrained solve, dissipation, the frictionless
// solver, Ipopt against Newton, on several catheters and surfaces.
#include "kkt/sequence.h"

#include <gtest/gtest.h>

#include "kkt/newton.h"
#include "tests/contact_fixtures.h"
#include "tests/friction_fixtures.h"

namespace cathplan::testing {
namespace {

using Shape = PressShape;

struct Case {
  Shape shape;
  int n;
  double EI;
};

const Case kCases[] = {{Shape::kPlane, 10, 2e-5}, {Shape::kSphere, 8, 3e-5}, {Shape::kCylinder, 12, 1.5e-5}};

// The reaction of the tip held at x (q_tip(theta) = x, three equality constraints) by
// Newton on the full KKT system [H J^T; J 0]: an independent solve of the stuck step.
// Returns the force of the holder on the catheter.
Vec3 PinnedReaction(const Model& model, const VectorXd& theta0, const Vec3& x, VectorXd* theta_out) {
  const int N = model.num_dofs();
  Model m = model;
  m.surface = nullptr;  // the pin replaces the contact
  m.contacts.clear();
  m.chart.reset();
  PointForce pin;
  pin.link = model.num_joints();
  pin.distance = model.link_length.back();
  m.forces.push_back(pin);
  Data data(m);
  VectorXd theta = theta0, g(N), nu = Vec3::Zero();
  MatrixXd H(N, N), J(3, N), K(N + 3, N + 3);
  for (int it = 0; it < 50; ++it) {
    // Lagrangian U + nu^T (q - x): its theta-derivatives are those of U with a force -nu.
    m.forces.back().force = -nu;
    ForwardKinematics(m, theta, data);
    ComputeLoads(m, VectorXd(), Vec3::Zero(), data);
    Gradient(m, data, g);
    Hessian(m, data, H);
    TipJacobian(m, data, J);
    VectorXd r(N + 3);
    r.head(N) = g;
    r.tail(3) = data.tip - x;
    if (r.head(N).norm() < 1e-15 && r.tail(3).norm() < 1e-15) break;
    K.setZero();
    K.topLeftCorner(N, N) = H;
    K.topRightCorner(N, 3) = J.transpose();
    K.bottomLeftCorner(3, N) = J;
    const VectorXd d = K.fullPivLu().solve(-r);
    theta += d.head(N);
    nu += d.tail(3);
  }
  *theta_out = theta;
  return -nu;
}

class SequenceTest : public ::testing::TestWithParam<Case> {};

// Coulomb's law by construction: a growing lateral load; stuck steps hold the point with
// |f_t| <= mu_s f_n, equal to the pinned solve's reaction; the first step beyond the cone
// slides with |f_t| = mu_k f_n opposite to the motion.
TEST_P(SequenceTest, StickThenSlipUnderGrowingLoad) {
  const Case c = GetParam();
  const double mu_s = 0.3, mu_k = 0.2;
  Model model = Validated(PressedRod(c.shape, c.n, c.EI, mu_s, mu_k));
  SequenceSolver seq(model);
  const VectorXd u;
  EquilibriumResult r = seq.Start(u);
  ASSERT_TRUE(r.is_success()) << r.message;
  ASSERT_TRUE(r.contacts[0].in_contact);
  const double press = model.forces[0].force.x();
  int stuck = 0, slid = 0;
  for (int step = 1; step <= 40 && slid < 5; ++step) {
    const Vec3 x_prev = seq.state().contacts[0].point;
    const VectorXd theta_prev = seq.state().theta;
    model.forces[1].force = Vec3(0, 0.02 * step * press, 0);
    r = seq.Step(u);
    ASSERT_TRUE(r.is_success()) << ShapeName(c.shape) << " step " << step << ": " << r.message;
    const ContactState& tip = r.contacts[0];
    ASSERT_TRUE(tip.in_contact);
    const double ft = tip.tangential.norm();
    // Tangent to the surface.
    EXPECT_LT(std::abs(tip.tangential.dot(model.surface->FreeNormal(tip.position))), 1e-9 * ft + 1e-300);
    if (tip.sticking) {
      // (After a slip, static friction holds again until the load grows by
      // (mu_s - mu_k) f_n: stick-slip.)
      ++stuck;
      EXPECT_LE((tip.position - x_prev).norm(), 1e-12);
      EXPECT_LE(ft, mu_s * tip.force * (1 + 1e-9));
      // The independent pinned solve: the same reaction.
      VectorXd theta_pin;
      const Vec3 reaction = PinnedReaction(model, theta_prev, x_prev, &theta_pin);
      const Vec3 n = model.surface->FreeNormal(x_prev);
      const Vec3 f_t = reaction - n * n.dot(reaction);
      EXPECT_LE((f_t - tip.tangential).norm(), 1e-8 * ft) << "step " << step;
      EXPECT_NEAR(n.dot(reaction), tip.force, 1e-8 * tip.force);
      EXPECT_LE((theta_pin - r.theta).norm(), 1e-8 * r.theta.norm());
      // The force at the moment of slip: a frictionless equilibrium with that force applied
      // at the tip holds the tip where it is.
      Model applied = model;
      applied.friction = Friction();
      PointForce pf;
      pf.link = model.num_joints();
      pf.distance = model.link_length.back();
      pf.force = tip.tangential;
      applied.forces.push_back(pf);
      const EquilibriumResult fr = SolveWithNewton(applied, u, VectorXd::Zero(model.num_dofs()), 0.0,
                                                   EquilibriumOptions(), *new NewtonWorkspace(applied));
      ASSERT_TRUE(fr.is_success()) << fr.message;
      EXPECT_LE((fr.tip - r.tip).norm(), 1e-9);
      EXPECT_NEAR(fr.contact_force, tip.force, 1e-8 * tip.force);
    } else {
      ++slid;
      // The motion over the step in the tangent plane where the point arrived.
      const Vec3 normal = model.surface->FreeNormal(tip.position);
      Vec3 motion = tip.position - x_prev;
      ASSERT_GT(motion.norm(), 1e-9);
      motion -= normal * normal.dot(motion);
      EXPECT_NEAR(ft, mu_k * tip.force, 1e-6 * mu_k * tip.force) << "step " << step;
      EXPECT_LT(tip.tangential.normalized().dot(motion.normalized()), -1 + 1e-4);
    }
  }
  EXPECT_GT(stuck, 2);
  EXPECT_GT(slid, 0);
}

// Dissipation: over a sliding sequence, the work of the friction forces equals
// mu_k f_n times the slid distance, summed.
TEST_P(SequenceTest, SlidingDissipatesMuKFnTimesDistance) {
  const Case c = GetParam();
  Model model = Validated(PressedRod(c.shape, c.n, c.EI, 0.15, 0.1));
  SequenceSolver seq(model);
  ASSERT_TRUE(seq.Start(VectorXd()).is_success());
  const double press = model.forces[0].force.x();
  double work = 0.0, expected = 0.0;
  int slips = 0;
  for (int step = 1; step <= 30; ++step) {
    const Vec3 x_prev = seq.state().contacts[0].point;
    model.forces[1].force = Vec3(0, 0.03 * step * press, 0);
    const EquilibriumResult r = seq.Step(VectorXd());
    ASSERT_TRUE(r.is_success()) << r.message;
    if (r.contacts[0].sticking) continue;
    ++slips;
    // The work of the step's (constant) friction force over its chord; on a curved surface
    // the chord leaves the tangent plane by the angle |chord| / 2R, cos of which it loses.
    const Vec3 chord = r.contacts[0].position - x_prev;
    const double w = -r.contacts[0].tangential.dot(chord);
    const double e = 0.1 * r.contacts[0].force * chord.norm();
    const double curvature = c.shape == Shape::kPlane ? 0.0 : 1.0 / 0.02;
    EXPECT_NEAR(w, e, e * (1e-6 + 0.25 * std::pow(chord.norm() * curvature, 2))) << "step " << step;
    work += w;
    expected += e;
  }
  ASSERT_GT(slips, 3);
  if (c.shape == Shape::kPlane) {
    EXPECT_NEAR(work, expected, 1e-6 * expected);
  }
}

// Ipopt and Newton as inner backends of the same sequence reach the same states.
TEST_P(SequenceTest, IpoptAgreesWithNewton) {
  const Case c = GetParam();
  Model model = Validated(PressedRod(c.shape, c.n, c.EI, 0.3, 0.2));
  SequenceOptions ipopt_options;
  ipopt_options.backend = SequenceBackend::kIpopt;
  SequenceSolver newton(model), ipopt(model, ipopt_options);
  ASSERT_TRUE(newton.Start(VectorXd()).is_success());
  ASSERT_TRUE(ipopt.Start(VectorXd()).is_success());
  const double press = model.forces[0].force.x();
  int slips = 0;
  for (int step = 1; step <= 12; ++step) {
    model.forces[1].force = Vec3(0, 0.05 * step * press, 0);
    const EquilibriumResult a = newton.Step(VectorXd());
    const EquilibriumResult b = ipopt.Step(VectorXd());
    ASSERT_TRUE(a.is_success()) << a.message;
    ASSERT_TRUE(b.is_success()) << b.message;
    EXPECT_EQ(a.contacts[0].sticking, b.contacts[0].sticking) << "step " << step;
    // Each step's solve agrees to about 1e-9 m (tests/solver/ipopt_test.cc); a stuck point
    // carries the previous step's difference forward, so it can add up over a sequence
    // (measured up to 2.0e-8 m, the lifted Ipopt on the cylinder, n = 12).
    EXPECT_LE((a.tip - b.tip).norm(), 1e-7) << "step " << step;
    EXPECT_LE((a.contacts[0].tangential - b.contacts[0].tangential).norm(),
              1e-5 * a.contacts[0].tangential.norm() + 1e-12);
    slips += !a.contacts[0].sticking;
  }
  EXPECT_GT(slips, 0);
}

// A long slip in one step (the lateral load from 0 to several times the pressing load):
// Coulomb's law at the end of it, and the point reached is a minimum of the incremental
// potential (second differences of Phi on the contact's manifold, tests/friction_fixtures.h;
// on the curved surfaces its |P (q - x_prev)| is the solver's |delta| to second order in
// the arc, which the curvature does not see).
TEST_P(SequenceTest, LongSlipInOneStepIsAMinimumOfThePotential) {
  const Case c = GetParam();
  const double mu_k = 0.2;
  for (const double load : {0.5, 1.0}) {
    Model model = Validated(PressedRod(c.shape, c.n, c.EI, 0.3, mu_k));
    SequenceSolver seq(model);
    ASSERT_TRUE(seq.Start(VectorXd()).is_success());
    const Vec3 x_prev = seq.state().contacts[0].point;
    model.forces[1].force = Vec3(0, load * model.forces[0].force.x(), 0);
    const EquilibriumResult r = seq.Step(VectorXd());
    ASSERT_TRUE(r.is_success()) << ShapeName(c.shape) << " load " << load << ": " << r.message;
    const ContactState& tip = r.contacts[0];
    ASSERT_TRUE(tip.in_contact);
    ASSERT_FALSE(tip.sticking);
    // (Measured: 7 and 14 mm on the plane, 10 and 20 mm on the sphere and the cylinder.)
    EXPECT_GT((tip.position - x_prev).norm(), 5e-3);
    // Against the motion in the tangent plane where the point arrived.
    const Vec3 normal = model.surface->FreeNormal(tip.position);
    Vec3 motion = tip.position - x_prev;
    motion -= normal * normal.dot(motion);
    EXPECT_NEAR(tip.tangential.norm(), mu_k * tip.force, 1e-6 * mu_k * tip.force);
    EXPECT_LT(tip.tangential.normalized().dot(motion.normalized()), -1 + 1e-4);
    SlipPotential phi{model, VectorXd(), {0}, {0}, {x_prev}, {tip.tangential}, {tip.force}};
    EXPECT_GT(SmallestCurvature(phi, r.theta, 1e-4), 0.0) << ShapeName(c.shape) << " load " << load;
  }
}

INSTANTIATE_TEST_SUITE_P(Surfaces, SequenceTest, ::testing::ValuesIn(kCases),
                         [](const ::testing::TestParamInfo<Case>& p) {
                           return std::string(ShapeName(p.param.shape)) + "_n" +
                                  std::to_string(p.param.n);
                         });

// mu = 0: every step equals the frictionless solve of today, exactly.
TEST(SequenceFrictionless, MuZeroEqualsTodaysSolve) {
  for (const Case& c : kCases) {
    Model model = Validated(PressedRod(c.shape, c.n, c.EI, 0.0, 0.0));
    SequenceSolver seq(model);
    NewtonWorkspace ws(model);
    EquilibriumResult r = seq.Start(VectorXd());
    EquilibriumResult ref = SolveWithNewton(model, VectorXd(), VectorXd::Zero(model.num_dofs()),
                                            VectorXd::Zero(model.num_contacts()), EquilibriumOptions(), ws);
    ASSERT_TRUE(r.is_success());
    const double press = model.forces[0].force.x();
    for (int step = 1; step <= 6; ++step) {
      model.forces[1].force = Vec3(0, 0.1 * step * press, 0);
      const VectorXd theta_prev = ref.theta, lambda_prev = ref.lambda();
      r = seq.Step(VectorXd());
      ref = SolveWithNewton(model, VectorXd(), theta_prev, lambda_prev, EquilibriumOptions(), ws);
      ASSERT_TRUE(r.is_success());
      EXPECT_EQ(r.theta, ref.theta);
      EXPECT_EQ(r.contacts[0].force, ref.contacts[0].force);
      EXPECT_EQ(r.contacts[0].tangential, Vec3::Zero());
      EXPECT_FALSE(seq.last_stats().frictional);
    }
  }
}

// Path dependence: two load paths to the same final load leave the stuck tip in different
// places (frictionless: in the same place).
TEST(SequencePaths, TwoPathsToTheSameLoad) {
  for (const Case& c : kCases) {
    for (const double mu : {0.0, 0.4}) {
      Model model = Validated(PressedRod(c.shape, c.n, c.EI, mu, mu));
      const double press = model.forces[0].force.x();
      std::vector<Vec3> tips;
      for (int path = 0; path < 2; ++path) {
        SequenceSolver seq(model);
        model.forces[1].force.setZero();
        ASSERT_TRUE(seq.Start(VectorXd()).is_success());
        // Path 0: straight to the final load; path 1: through a large load the other way.
        const std::vector<double> loads =
            path == 0 ? std::vector<double>{0.05} : std::vector<double>{-0.15, -0.3, -0.45, -0.2, 0.0, 0.05};
        EquilibriumResult r;
        for (double l : loads) {
          model.forces[1].force = Vec3(0, l * press, 0);
          r = seq.Step(VectorXd());
          ASSERT_TRUE(r.is_success()) << r.message;
        }
        tips.push_back(r.tip);
      }
      if (mu == 0.0) {
        EXPECT_LE((tips[0] - tips[1]).norm(), 1e-9) << ShapeName(c.shape);
      } else {
        EXPECT_GT((tips[0] - tips[1]).norm(), 1e-4) << ShapeName(c.shape);
      }
    }
  }
}

// The state of an earlier answer continues a sequence as the solver's own state does.
TEST(SequenceState, StateFromResultContinuesTheSequence) {
  Model model = Validated(PressedRod(Shape::kSphere, 8, 3e-5, 0.3, 0.2));
  SequenceSolver a(model), b(model);
  ASSERT_TRUE(a.Start(VectorXd()).is_success());
  const double press = model.forces[0].force.x();
  EquilibriumResult last;
  for (int step = 1; step <= 8; ++step) {
    model.forces[1].force = Vec3(0, 0.05 * step * press, 0);
    last = a.Step(VectorXd());
    ASSERT_TRUE(last.is_success());
  }
  b.set_state(SequenceSolver::StateFromResult(last));
  model.forces[1].force = Vec3(0, 0.5 * press, 0);
  const EquilibriumResult ra = a.Step(VectorXd()), rb = b.Step(VectorXd());
  ASSERT_TRUE(ra.is_success() && rb.is_success());
  EXPECT_EQ(ra.theta, rb.theta);
}

}  // namespace
}  // namespace cathplan::testing
